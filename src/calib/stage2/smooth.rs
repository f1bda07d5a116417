//! A smooth error curve: a polynomial in the stage-1 output (degree 1 to [`MAX_DEGREE`]), with
//! optionally a kink, a jump and a step of its own at the zero-rate step, chosen by the
//! information criterion `chi2 + p ln n`.
//!
//! Cubic and saturation curves bend everywhere, and a piecewise-linear curve follows them only
//! with many segments, each bought with parameters; a polynomial of a few terms follows them
//! with a few. The zero-rate features are where real gyros break symmetry: a scale factor that
//! differs by sign (IEEE Std 1431's asymmetry, a kink), and the bias step or dead zone at rest
//! (a jump, and the zero-rate step on its own). Their places are known before the data are seen,
//! so each costs one parameter, its size.
//!
//! The curve is handed on as segments `{lo, hi, k, b}` like every stage-2 curve: the chords of
//! the polynomial between at most [`MAX_KNOTS`] knots (every step while there are no more;
//! evenly thinned beyond), which meet the polynomial at the steps and differ from it between two
//! steps by `f'' h^2 / 8`, far under the noise for the step spacings of a session. Collinear
//! neighbours are merged, so a straight line is one segment.

use super::Point;
use crate::calib::segment::Segment;
use nalgebra::{DMatrix, DVector};

/// Highest polynomial degree tried.
pub const MAX_DEGREE: usize = 7;
/// Most knots of the chords that carry the curve.
pub const MAX_KNOTS: usize = 257;

/// The zero-rate features that may join the polynomial.
const KINK: usize = 1;
const JUMP: usize = 2;
const ALONE: usize = 4;

/// A selected smooth curve.
pub struct SmoothFit {
    pub segments: Vec<Segment>,
    pub knots: Vec<f64>,
    pub chi2: f64,
    pub parameters: f64,
}

/// Where the zero-rate features sit: the zero-rate step's output and the middles of the gaps on
/// either side of it.
#[derive(Clone, Copy)]
struct Zero {
    x: f64,
    below: f64,
    above: f64,
}

/// The basis: Legendre polynomials `P_0..P_MAX_DEGREE` of `u = (x - centre) / half_width`
/// (orthogonal over the range, so the normal equations stay well conditioned), then the kink
/// `max(u - u0, 0)`, the jump `[x > above]`, and the zero step alone `[below < x < above]`.
struct Basis {
    centre: f64,
    half_width: f64,
    zero: Option<Zero>,
}

/// Which side of a jump a value is taken on, at the jump's own position.
#[derive(Clone, Copy, PartialEq)]
enum Side {
    Left,
    Right,
}

impl Basis {
    fn len(&self) -> usize {
        MAX_DEGREE + 1 + if self.zero.is_some() { 3 } else { 0 }
    }

    /// The basis functions at `x`; at a jump's position, their limit from `side`.
    fn row(&self, x: f64, side: Side, out: &mut Vec<f64>) {
        out.clear();
        let u = (x - self.centre) / self.half_width;
        let (mut previous, mut current) = (1.0, u);
        out.push(1.0);
        out.push(u);
        for d in 1..MAX_DEGREE {
            // (d + 1) P_{d+1} = (2d + 1) u P_d - d P_{d-1}.
            let next = ((2 * d + 1) as f64 * u * current - d as f64 * previous) / (d + 1) as f64;
            out.push(next);
            previous = current;
            current = next;
        }
        if let Some(z) = self.zero {
            let above = x > z.above || (x == z.above && side == Side::Right);
            let below = x < z.below || (x == z.below && side == Side::Left);
            out.push(((x - z.x) / self.half_width).max(0.0));
            out.push(if above { 1.0 } else { 0.0 });
            out.push(if !above && !below { 1.0 } else { 0.0 });
        }
    }
}

/// The columns of one candidate model: polynomial terms up to `degree`, and the features in
/// the bit set `features`.
fn columns(degree: usize, features: usize) -> Vec<usize> {
    let mut c: Vec<usize> = (0..=degree).collect();
    for (bit, column) in [(KINK, 0), (JUMP, 1), (ALONE, 2)] {
        if features & bit != 0 {
            c.push(MAX_DEGREE + 1 + column);
        }
    }
    c
}

/// The smooth curve with the lowest criterion; `None` when the points determine none (fewer
/// than three, or all at one output). `max_segments` excludes curves that need more segments.
pub fn select(points: &[Point], max_segments: Option<usize>) -> Option<SmoothFit> {
    let (basis, solved) = solve_all(points)?;
    let log_n = (points.len() as f64).ln();
    let best = solved
        .into_iter()
        .filter(|s| (s.chi2 + s.cols.len() as f64 * log_n).is_finite())
        .min_by(|a, b| {
            let criterion = |s: &Solved| s.chi2 + s.cols.len() as f64 * log_n;
            criterion(a).total_cmp(&criterion(b))
        })?;
    let fit = chords(&basis, points, &best);
    if max_segments.is_some_and(|m| fit.segments.len() > m) {
        return None;
    }
    Some(fit)
}

/// Every candidate the criterion compares (each degree, each set of zero-rate features), as
/// curves: what the oracle of `calib::heldout` chooses among with knowledge of the truth.
pub fn candidates(points: &[Point]) -> Vec<SmoothFit> {
    let Some((basis, solved)) = solve_all(points) else {
        return Vec::new();
    };
    solved.iter().map(|s| chords(&basis, points, s)).collect()
}

/// One candidate's least-squares solution.
struct Solved {
    cols: Vec<usize>,
    coefficients: DVector<f64>,
    chi2: f64,
}

/// The basis of the points and the least-squares solution of every candidate it allows.
fn solve_all(points: &[Point]) -> Option<(Basis, Vec<Solved>)> {
    let n = points.len();
    if n < 3 || !(points[n - 1].x > points[0].x) {
        return None;
    }
    let basis = Basis {
        centre: 0.5 * (points[0].x + points[n - 1].x),
        half_width: 0.5 * (points[n - 1].x - points[0].x),
        zero: zero_step(points),
    };
    let p = basis.len();
    // Weighted normal equations of the full basis, once; each candidate takes its rows and
    // columns.
    let mut gram = DMatrix::<f64>::zeros(p, p);
    let mut rhs = DVector::<f64>::zeros(p);
    let mut weighted_squares = 0.0;
    let mut row = Vec::with_capacity(p);
    for point in points {
        basis.row(point.x, Side::Left, &mut row);
        let w = point.weight();
        for i in 0..p {
            let wi = w * row[i];
            rhs[i] += wi * point.error;
            for j in 0..=i {
                gram[(i, j)] += wi * row[j];
            }
        }
        weighted_squares += w * point.error * point.error;
    }
    for i in 0..p {
        for j in 0..i {
            gram[(j, i)] = gram[(i, j)];
        }
    }
    let feature_sets: &[usize] = if basis.zero.is_some() {
        &[0, 1, 2, 3, 4, 5, 6, 7]
    } else {
        &[0]
    };
    let mut solved = Vec::new();
    for degree in 1..=MAX_DEGREE.min(n - 2) {
        for &features in feature_sets {
            let cols = columns(degree, features);
            if cols.len() + 1 > n {
                continue;
            }
            let g = DMatrix::from_fn(cols.len(), cols.len(), |i, j| gram[(cols[i], cols[j])]);
            let r = DVector::from_fn(cols.len(), |i, _| rhs[cols[i]]);
            let Some(cholesky) = g.cholesky() else {
                continue;
            };
            let coefficients = cholesky.solve(&r);
            let chi2 = (weighted_squares - coefficients.dot(&r)).max(0.0);
            solved.push(Solved {
                cols,
                coefficients,
                chi2,
            });
        }
    }
    Some((basis, solved))
}

/// The candidate carried as chords between the steps (and its jump positions).
fn chords(basis: &Basis, points: &[Point], solved: &Solved) -> SmoothFit {
    let n = points.len();
    let Solved {
        cols,
        coefficients,
        chi2,
    } = solved;
    let mut row = Vec::with_capacity(basis.len());
    let value = |x: f64, side: Side, row: &mut Vec<f64>| {
        basis.row(x, side, row);
        cols.iter()
            .zip(coefficients.iter())
            .map(|(&c, a)| row[c] * a)
            .sum::<f64>()
    };
    // Knots: every step (or an even thinning), and the jump positions when the model has them.
    let mut knots: Vec<f64> = if n <= MAX_KNOTS {
        points.iter().map(|p| p.x).collect()
    } else {
        let (lo, hi) = (points[0].x, points[n - 1].x);
        (0..MAX_KNOTS)
            .map(|i| lo + (hi - lo) * i as f64 / (MAX_KNOTS - 1) as f64)
            .collect()
    };
    let has = |bit: usize| {
        cols.iter()
            .any(|&c| c == MAX_DEGREE + 1 + bit.trailing_zeros() as usize)
    };
    if let Some(z) = basis.zero {
        if has(KINK) {
            knots.push(z.x);
        }
        if has(JUMP) || has(ALONE) {
            knots.push(z.above);
        }
        if has(ALONE) {
            knots.push(z.below);
        }
    }
    knots.sort_by(f64::total_cmp);
    knots.dedup();
    let ends: Vec<(f64, f64)> = knots
        .iter()
        .map(|&x| {
            (
                value(x, Side::Left, &mut row),
                value(x, Side::Right, &mut row),
            )
        })
        .collect();
    let last = knots.len() - 2;
    // Rounding of the chords is relative to the largest value and slope of the curve.
    let value_scale = ends
        .iter()
        .map(|(l, r)| l.abs().max(r.abs()))
        .fold(f64::MIN_POSITIVE, f64::max);
    let slope_scale = value_scale / (knots[last + 1] - knots[0]);
    let mut segments: Vec<Segment> = Vec::with_capacity(knots.len());
    for j in 0..=last {
        let (x0, x1) = (knots[j], knots[j + 1]);
        let (y0, y1) = (ends[j].1, ends[j + 1].0);
        let k = (y1 - y0) / (x1 - x0);
        let segment = Segment {
            lo: (j > 0).then_some(x0),
            hi: (j < last).then_some(x1),
            k,
            b: y0 - k * x0,
        };
        match segments.last_mut() {
            // Collinear with the previous chord and no jump between them: one segment.
            Some(previous)
                if (previous.k - k).abs() <= 1e-9 * slope_scale
                    && (previous.error_at(x0) - y0).abs() <= 1e-9 * value_scale =>
            {
                previous.hi = segment.hi;
            }
            _ => segments.push(segment),
        }
    }
    SmoothFit {
        segments,
        knots,
        chi2: *chi2,
        parameters: cols.len() as f64,
    }
}

/// The zero-rate step, when it is an interior step whose neighbours are apart from it.
fn zero_step(points: &[Point]) -> Option<Zero> {
    let i = points.iter().position(|p| p.rate_dps == 0.0)?;
    if i == 0 || i + 1 == points.len() {
        return None;
    }
    let (left, here, right) = (points[i - 1].x, points[i].x, points[i + 1].x);
    (left < here && here < right).then_some(Zero {
        x: here,
        below: 0.5 * (left + here),
        above: 0.5 * (here + right),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Steps whose stage-1 outputs fall every 10 deg/s, with errors `error(x)` and no noise.
    fn points(error: impl Fn(f64) -> f64) -> Vec<Point> {
        (-30..=30)
            .map(|i| {
                let x = i as f64 * 10.0;
                let e = error(x);
                Point {
                    x,
                    error: e,
                    variance: 1e-5,
                    rate_dps: if i == 0 { 0.0 } else { x - e },
                }
            })
            .collect()
    }

    #[test]
    fn a_cubic_is_recovered_by_a_few_terms_and_carried_by_chords_through_the_steps() {
        let cubic = |x: f64| 0.3 * (x / 300.0).powi(3) - 0.01;
        let p = points(cubic);
        let fit = select(&p, None).unwrap();
        // Noise-free: the cubic itself (4 terms) fits exactly and nothing beats it.
        assert!(fit.chi2 < 1e-9, "{}", fit.chi2);
        assert_eq!(fit.parameters, 4.0);
        for point in &p {
            let s = crate::calib::segment::find(&fit.segments, point.x).unwrap();
            assert!((s.error_at(point.x) - point.error).abs() < 1e-9);
        }
    }

    #[test]
    fn a_line_is_one_segment_and_a_kink_at_zero_two() {
        let line = select(&points(|x| 0.001 * x + 0.02), None).unwrap();
        assert_eq!(line.segments.len(), 1);
        let kink = select(&points(|x| if x > 0.0 { 0.001 * x } else { 0.0 }), None).unwrap();
        assert_eq!(kink.segments.len(), 2);
        assert!(kink.chi2 < 1e-9);
    }

    #[test]
    fn a_zero_step_jumps_around_the_zero_rate_step() {
        let p = points(|x| 0.02 * x.signum() * (x != 0.0) as u8 as f64);
        let fit = select(&p, None).unwrap();
        assert!(fit.chi2 < 1e-9, "{}", fit.chi2);
        let (jump, _) = super::super::continuity(&fit.segments);
        assert!((jump - 0.02).abs() < 1e-9, "{jump}");
    }
}
