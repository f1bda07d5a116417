//! Weighted straight-line fits over runs of consecutive points, each in O(1) from prefix sums.

use super::Point;

/// Prefix sums of the weighted moments of the points, with x and y shifted by their means so that
/// the differences of large sums keep their precision.
pub struct LineCosts {
    /// `sums[i]` holds the moments of points `0..i`: w, wx, wy, wxx, wxy, wyy.
    sums: Vec<[f64; 6]>,
    x_shift: f64,
    y_shift: f64,
}

/// The weighted least-squares line through a run of points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LineFit {
    pub k: f64,
    pub b: f64,
    /// Weighted residual sum of squares (chi-square with weights `1/variance`).
    pub chi2: f64,
}

impl LineCosts {
    pub fn new(points: &[Point]) -> Self {
        let n = points.len().max(1) as f64;
        let x_shift = points.iter().map(|p| p.x).sum::<f64>() / n;
        let y_shift = points.iter().map(|p| p.error).sum::<f64>() / n;
        let mut sums = Vec::with_capacity(points.len() + 1);
        let mut acc = [0.0; 6];
        sums.push(acc);
        for p in points {
            let (w, x, y) = (p.weight(), p.x - x_shift, p.error - y_shift);
            acc[0] += w;
            acc[1] += w * x;
            acc[2] += w * y;
            acc[3] += w * x * x;
            acc[4] += w * x * y;
            acc[5] += w * y * y;
            sums.push(acc);
        }
        LineCosts {
            sums,
            x_shift,
            y_shift,
        }
    }

    /// The line through points `first..=last`; `None` when they do not determine one.
    pub fn fit(&self, first: usize, last: usize) -> Option<LineFit> {
        let (hi, lo) = (&self.sums[last + 1], &self.sums[first]);
        let [sw, sx, sy, sxx, sxy, syy] = std::array::from_fn(|i| hi[i] - lo[i]);
        if !(sw > 0.0) {
            return None;
        }
        let (mx, my) = (sx / sw, sy / sw);
        let cxx = sxx - sx * mx;
        let cxy = sxy - sx * my;
        let cyy = syy - sy * my;
        if !(cxx > 1e-12 * sxx.abs().max(f64::MIN_POSITIVE)) {
            return None;
        }
        let k = cxy / cxx;
        let chi2 = (cyy - cxy * k).max(0.0);
        // Back from shifted coordinates: y - ys = k (x - xs) + (my - k mx).
        let b = my - k * mx + self.y_shift - k * self.x_shift;
        Some(LineFit { k, b, chi2 })
    }

    /// Chi-square of the line through points `first..=last`, infinite when there is none.
    pub fn cost(&self, first: usize, last: usize) -> f64 {
        self.fit(first, last).map_or(f64::INFINITY, |f| f.chi2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(x: f64, error: f64, variance: f64) -> Point {
        Point {
            x,
            error,
            variance,
            rate_dps: x - error,
        }
    }

    #[test]
    fn a_run_on_a_line_costs_nothing_and_gives_the_line_back() {
        let points: Vec<Point> = (0..10)
            .map(|i| {
                point(
                    100.0 + i as f64 * 10.0,
                    0.002 * (100.0 + i as f64 * 10.0) - 0.3,
                    1e-5,
                )
            })
            .collect();
        let costs = LineCosts::new(&points);
        let fit = costs.fit(2, 7).unwrap();
        assert!((fit.k - 0.002).abs() < 1e-12);
        assert!((fit.b + 0.3).abs() < 1e-10);
        assert!(fit.chi2 < 1e-12);
    }

    #[test]
    fn chi2_matches_a_direct_weighted_fit() {
        let points: Vec<Point> = (0..7)
            .map(|i| {
                let x = -60.0 + 20.0 * i as f64;
                point(
                    x,
                    0.01 * ((i * 7 % 5) as f64 - 2.0),
                    1e-4 * (1 + i % 3) as f64,
                )
            })
            .collect();
        let costs = LineCosts::new(&points);
        let fit = costs.fit(1, 6).unwrap();
        let direct: f64 = points[1..=6]
            .iter()
            .map(|p| (p.error - (fit.k * p.x + fit.b)).powi(2) / p.variance)
            .sum();
        assert!((fit.chi2 - direct).abs() < 1e-9 * direct.max(1.0));
        // The least-squares line: the weighted residuals are orthogonal to 1 and x.
        let (mut r1, mut rx) = (0.0, 0.0);
        for p in &points[1..=6] {
            let r = (p.error - (fit.k * p.x + fit.b)) / p.variance;
            r1 += r;
            rx += r * p.x;
        }
        assert!(r1.abs() < 1e-6 && rx.abs() < 1e-4, "{r1} {rx}");
    }

    #[test]
    fn one_point_does_not_make_a_line() {
        let points = [point(1.0, 0.0, 1.0), point(2.0, 0.0, 1.0)];
        let costs = LineCosts::new(&points);
        assert!(costs.fit(0, 0).is_none());
        assert!(costs.fit(0, 1).is_some());
    }
}
