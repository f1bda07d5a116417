//! Continuous piecewise-linear least squares with fixed knots.
//!
//! The curve is written in the hat-function basis: its value at each knot is an unknown and
//! between two knots it interpolates linearly (beyond the outer knots the outer piece extends).
//! Each point touches only the two knots around it, so the normal equations are tridiagonal and
//! symmetric positive definite; a tridiagonal Cholesky factorisation solves them in O(n), which
//! is what lets the breakpoint search refit hundreds of times per session. The hat basis is well
//! conditioned (it is the degree-1 B-spline basis), so forming normal equations costs no
//! meaningful precision here, unlike for the stage-1 design.

use super::Point;

/// The curve's values at the knots that best fit the points, and the weighted residual sum of
/// squares of that curve; `None` when some knot value is not determined by the points (no point
/// near it). The points must be sorted by `x`.
pub fn fit(points: &[Point], knots: &[f64]) -> Option<(Vec<f64>, f64)> {
    let n = knots.len();
    if n < 2 {
        return None;
    }
    let last = n - 2;
    let inverse_width: Vec<f64> = knots.windows(2).map(|w| 1.0 / (w[1] - w[0])).collect();
    let mut diagonal = vec![0.0; n];
    let mut off = vec![0.0; n - 1];
    let mut rhs = vec![0.0; n];
    let mut weighted_squares = 0.0;
    // Sorted points walk the intervals in order instead of searching for each.
    let mut j = 0;
    for p in points {
        while j < last && knots[j + 1] < p.x {
            j += 1;
        }
        let t = (p.x - knots[j]) * inverse_width[j];
        let (a, c, w) = (1.0 - t, t, p.weight());
        diagonal[j] += w * a * a;
        diagonal[j + 1] += w * c * c;
        off[j] += w * a * c;
        rhs[j] += w * a * p.error;
        rhs[j + 1] += w * c * p.error;
        weighted_squares += w * p.error * p.error;
    }
    let values = solve_tridiagonal(diagonal, off, rhs.clone())?;
    // At the least-squares solution G y = r, so the residual sum is sum(w e^2) - y.r.
    let explained: f64 = values.iter().zip(&rhs).map(|(y, r)| y * r).sum();
    Some((values, (weighted_squares - explained).max(0.0)))
}

/// Solves the symmetric tridiagonal system by LDL^T, refusing pivots that are not clearly
/// positive (a knot with no data about it).
fn solve_tridiagonal(mut d: Vec<f64>, off: Vec<f64>, mut rhs: Vec<f64>) -> Option<Vec<f64>> {
    let n = d.len();
    let scale = d.iter().cloned().fold(0.0, f64::max);
    let tolerance = 1e-12 * scale;
    let mut l = vec![0.0; n.saturating_sub(1)];
    for i in 0..n {
        if i > 0 {
            d[i] -= l[i - 1] * off[i - 1];
            rhs[i] -= l[i - 1] * rhs[i - 1];
        }
        if !(d[i] > tolerance) {
            return None;
        }
        if i + 1 < n {
            l[i] = off[i] / d[i];
        }
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        x[i] = rhs[i] / d[i] - if i + 1 < n { l[i] * x[i + 1] } else { 0.0 };
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Where `x` falls among the knots: the interval index and the position within it (below 0 or
    /// above 1 outside the knots, which extends the outer pieces).
    fn locate(knots: &[f64], x: f64) -> (usize, f64) {
        let last = knots.len() - 2;
        let j = knots[1..=last].partition_point(|&k| k < x);
        (j, (x - knots[j]) / (knots[j + 1] - knots[j]))
    }

    fn point(x: f64, error: f64) -> Point {
        Point {
            x,
            error,
            variance: 1e-4,
            rate_dps: x - error,
        }
    }

    #[test]
    fn a_curve_made_of_lines_between_the_knots_is_recovered_exactly() {
        let knots = [-300.0, -100.0, 50.0, 300.0];
        let values = [-0.4, 0.1, 0.05, 0.3];
        let curve = |x: f64| {
            let (j, t) = locate(&knots, x);
            values[j] * (1.0 - t) + values[j + 1] * t
        };
        let points: Vec<Point> = (-31..=31)
            .map(|i| i as f64 * 10.0)
            .map(|x| point(x, curve(x)))
            .collect();
        let (fitted, chi2) = fit(&points, &knots).unwrap();
        // sum(w e^2) is about 1e5 here, so cancellation leaves some 1e-11 of a perfect fit.
        assert!(chi2 < 1e-9, "{chi2}");
        for (f, v) in fitted.iter().zip(values) {
            assert!((f - v).abs() < 1e-12, "{f} vs {v}");
        }
    }

    #[test]
    fn the_fit_matches_a_dense_least_squares_solve() {
        let knots = [0.0, 40.0, 70.0, 100.0];
        let points: Vec<Point> = (0..=10)
            .map(|i| point(i as f64 * 10.0, ((i * 13 % 7) as f64) * 0.01))
            .collect();
        let (fitted, chi2) = fit(&points, &knots).unwrap();
        let design = nalgebra::DMatrix::from_fn(points.len(), knots.len(), |r, c| {
            let (j, t) = locate(&knots, points[r].x);
            if c == j {
                1.0 - t
            } else if c == j + 1 {
                t
            } else {
                0.0
            }
        });
        let y = nalgebra::DVector::from_iterator(points.len(), points.iter().map(|p| p.error));
        let dense = design.clone().svd(true, true).solve(&y, 0.0).unwrap();
        for (f, d) in fitted.iter().zip(dense.iter()) {
            assert!((f - d).abs() < 1e-12, "{f} vs {d}");
        }
        let residuals = &y - &design * &dense;
        let direct = residuals.norm_squared() / 1e-4;
        assert!((chi2 - direct).abs() < 1e-9 * direct, "{chi2} vs {direct}");
    }

    #[test]
    fn a_knot_with_no_points_around_it_is_refused() {
        let points = [point(0.0, 0.0), point(1.0, 0.0)];
        assert!(fit(&points, &[0.0, 1.0, 50.0, 100.0]).is_none());
    }
}
