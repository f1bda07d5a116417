//! Trend-filtered joins: the continuous curve of L1 trend filtering ([`trend`](super::trend)),
//! its penalty `lambda` chosen along a grid by Mallows' `C_p`, then once more with the penalty
//! of each kink the first pass kept lowered by its significance (the adaptive lasso).
//!
//! The degrees of freedom of order-1 trend filtering are unbiasedly estimated by the number of
//! knots it keeps plus two (Tibshirani and Taylor, "Degrees of freedom in lasso problems",
//! Annals of Statistics 2012), so `C_p = chi2 + 2 (knots + 2)` estimates the held-out chi-square
//! at the same rates with nothing further to pay for the search: `lambda` is one continuous
//! parameter and the knots follow from it. The L1 penalty shrinks every kink it keeps by the same
//! amount, which costs accuracy where a kink is large (a jump between two steps becomes two large
//! kinks); the second pass divides each kept kink's penalty by `1 + z`, `z` its size over the
//! noise of a raw slope change there, so large kinks are nearly unpenalised and weak ones still
//! shrunk. Its degrees of freedom are taken as the same count (approximately unbiased for the
//! adaptive lasso, Zou, Hastie and Tibshirani 2007), and measured to predict the held-out figure
//! as well (`docs/stage2.md`).
//!
//! Cost: at most [`GRID`] solves a pass, each `O(n)` a step for at most
//! [`trend::MAX_ITERATIONS`](super::trend::MAX_ITERATIONS) steps; the walk down the grid stops
//! once `C_p` has risen [`GIVE_UP`] above its best.

use super::trend::Problem;
use super::{AxisFit, Point, spline};
use crate::calib::budget::{Budget, OutOfBudget};
use crate::calib::segment::{self, Segment};

/// Grid points per decade of `lambda`, from `lambda_max` (the straight line) down.
const PER_DECADE: f64 = 6.0;
/// Grid points a pass may visit: six decades below `lambda_max`.
const GRID: usize = 36;
/// The walk down the grid stops once `C_p` is this far (chi-square units) above the best: each
/// further knot costs 2 and a smaller `lambda` only adds knots, so ten knots' worth of loss does
/// not come back.
const GIVE_UP: f64 = 20.0;
/// Most distinct steps an axis is trend-filtered at: twice the most any session of the device
/// classes has (201), and what keeps the cost bounded (the grid's solves are `O(n)` each, some
/// 0.8 s for three axes of 2,000 steps, measured). Beyond, [`select`] gives `None` and the caller uses the
/// default's curve.
pub const MAX_STEPS: usize = 512;
/// A multiplier this close to its bound (relative) marks a kept knot. At the solver's tolerance
/// the multiplier of a kept kink is within about `1e-8` of the bound, and that of a zero kink
/// well inside it.
const ACTIVE: f64 = 1e-4;

/// One grid point's curve: its knots (the end steps and the kept kinks) and its values there.
struct Candidate {
    knots: Vec<f64>,
    values: Vec<f64>,
    chi2: f64,
    /// The interior steps with a knot (index into the kinks) and their slope changes.
    active: Vec<usize>,
    kinks: Vec<f64>,
}

/// The trend-filtered curve of the points (sorted by `x`), `None` when they determine none
/// (fewer than two distinct outputs, or a weight or value that is not finite) or hold more than
/// [`MAX_STEPS`] distinct outputs.
pub(super) fn select(points: &[Point], budget: &Budget) -> Result<Option<AxisFit>, OutOfBudget> {
    // Steps at the same output cannot be told apart by a knot between them: merge them.
    let mut x: Vec<f64> = Vec::with_capacity(points.len());
    let mut y: Vec<f64> = Vec::with_capacity(points.len());
    let mut w: Vec<f64> = Vec::with_capacity(points.len());
    for p in points {
        let weight = p.weight();
        if !(weight.is_finite() && weight > 0.0 && p.x.is_finite() && p.error.is_finite()) {
            return Ok(None);
        }
        match x.last() {
            Some(&last) if p.x <= last => {
                let j = x.len() - 1;
                y[j] = (y[j] * w[j] + p.error * weight) / (w[j] + weight);
                w[j] += weight;
            }
            _ => {
                x.push(p.x);
                y.push(p.error);
                w.push(weight);
            }
        }
    }
    let n = x.len();
    if !(2..=MAX_STEPS).contains(&n) {
        return Ok(None);
    }
    let line = || -> Option<AxisFit> {
        let knots = vec![x[0], x[n - 1]];
        let (values, chi2) = spline::fit(points, &knots)?;
        Some(AxisFit {
            segments: segment::segments_through(&knots, &values),
            knots,
            chi2,
            parameters: 2.0,
            candidates: Vec::new(),
        })
    };
    if n < 4 {
        return Ok(line());
    }
    let problem = Problem::new(&x, &y, &w);
    let path = |scale: &[f64]| -> Result<Option<(f64, Candidate)>, OutOfBudget> {
        let Some(lambda_max) = problem
            .lambda_max(scale)
            .filter(|l| l.is_finite() && *l > 0.0)
        else {
            // Exactly a line (no slope change to pay for), or a spacing the solve refuses.
            return Ok(None);
        };
        // At lambda_max and above: the weighted least-squares line, two parameters.
        let mut best: Option<(f64, Candidate)> = line().map(|l| {
            let candidate = Candidate {
                knots: l.knots,
                values: vec![
                    l.segments[0].error_at(x[0]),
                    l.segments[0].error_at(x[n - 1]),
                ],
                chi2: l.chi2,
                active: Vec::new(),
                kinks: Vec::new(),
            };
            (l.chi2 + 4.0, candidate)
        });
        let mut warm: Option<Vec<f64>> = None;
        for k in 1..=GRID {
            budget.check()?;
            let lambda = lambda_max * 10f64.powf(-(k as f64) / PER_DECADE);
            let solution = problem.solve(lambda, scale, warm.as_deref());
            let active: Vec<usize> = (0..n - 2)
                .filter(|&i| solution.nu[i].abs() >= (1.0 - ACTIVE) * lambda * scale[i])
                .collect();
            let mut knots = Vec::with_capacity(active.len() + 2);
            let mut values = Vec::with_capacity(active.len() + 2);
            for i in std::iter::once(0)
                .chain(active.iter().map(|i| i + 1))
                .chain(std::iter::once(n - 1))
            {
                knots.push(x[i]);
                values.push(solution.values[i]);
            }
            let chi2 = chi2(points, &segment::segments_through(&knots, &values));
            let criterion = chi2 + 2.0 * (active.len() + 2) as f64;
            let dense = active.len() + 2 >= n;
            let kinks = active.iter().map(|&i| solution.kinks[i]).collect();
            warm = Some(solution.nu);
            match &best {
                Some((b, _)) if criterion >= *b => {
                    if criterion > b + GIVE_UP {
                        break;
                    }
                }
                _ => {
                    let candidate = Candidate {
                        knots,
                        values,
                        chi2,
                        active,
                        kinks,
                    };
                    best = Some((criterion, candidate));
                }
            }
            if dense {
                break;
            }
        }
        Ok(best)
    };
    let uniform = vec![1.0; n - 2];
    let Some((first_cp, mut chosen)) = path(&uniform)? else {
        return Ok(line());
    };
    if chosen.active.is_empty() {
        return Ok(line());
    }
    let noise = problem.kink_noise();
    let mut scale = uniform;
    for (&i, kink) in chosen.active.iter().zip(&chosen.kinks) {
        scale[i] = 1.0 / (1.0 + kink.abs() / noise[i]);
    }
    // The adaptive curve replaces the first only where it is estimated better: its weights come
    // from the same data, which the knot count does not charge.
    if let Some((cp, adaptive)) = path(&scale)?
        && cp < first_cp
    {
        chosen = adaptive;
    }
    let parameters = chosen.knots.len() as f64;
    Ok(Some(AxisFit {
        segments: segment::segments_through(&chosen.knots, &chosen.values),
        knots: chosen.knots,
        chi2: chosen.chi2,
        parameters,
        candidates: Vec::new(),
    }))
}

/// Weighted chi-square of the segments over the sorted points.
fn chi2(points: &[Point], segments: &[Segment]) -> f64 {
    let mut j = 0;
    points
        .iter()
        .map(|p| {
            while j + 1 < segments.len() && segments[j].hi.is_some_and(|hi| hi < p.x) {
                j += 1;
            }
            (p.error - segments[j].error_at(p.x)).powi(2) * p.weight()
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::calib::stage2::test_curves::{KNOTS, Normal, curve};

    /// Steps at -300..=300 every 10 deg/s (x taken as the rate), errors `error(x)` plus noise of
    /// `sigma`; the variance the fit is told is that of `sigma`, or of 0.0045 deg/s for
    /// noise-free points.
    fn points(error: impl Fn(f64) -> f64, sigma: f64, seed: u64) -> Vec<Point> {
        let mut noise = Normal(seed);
        (-30..=30)
            .map(|i| {
                let x = i as f64 * 10.0;
                Point {
                    x,
                    error: error(x) + sigma * noise.sample(),
                    variance: if sigma > 0.0 {
                        sigma * sigma
                    } else {
                        0.0045f64.powi(2)
                    },
                    rate_dps: x,
                }
            })
            .collect()
    }

    fn model(fit: &AxisFit, x: f64) -> f64 {
        segment::find(&fit.segments, x).unwrap().error_at(x)
    }

    #[test]
    fn a_piecewise_linear_error_is_recovered_within_the_noise_with_knots_at_its_kinks() {
        // Noise of a 500-sample step mean at 0.1 deg/s a sample.
        let sigma = 0.1 / 500f64.sqrt();
        for seed in 0..10 {
            let p = points(curve, sigma, seed);
            let fit = select(&p, &Budget::UNLIMITED).unwrap().unwrap();
            // A least-squares curve of `df` parameters misses the truth at the steps by about
            // sigma sqrt(df / n) in RMS (0.4 sigma for the some 10 parameters here); shrinkage
            // adds a bias of a fraction of that. sigma itself bounds it with room to spare and
            // still fails a fit that misses a kink (the weakest, 0.0018 in slope, leaves errors
            // of several sigma over its 100 deg/s).
            let rms = (p
                .iter()
                .map(|q| (model(&fit, q.x) - curve(q.x)).powi(2))
                .sum::<f64>()
                / p.len() as f64)
                .sqrt();
            assert!(rms < sigma, "seed {seed}: {rms} vs {sigma}");
            // Every true kink has a knot within a step of it.
            for kink in &KNOTS[1..5] {
                assert!(
                    fit.knots.iter().any(|k| (k - kink).abs() <= 10.0),
                    "seed {seed}: no knot near {kink}: {:?}",
                    fit.knots
                );
            }
            let (jump, _) = super::super::continuity(&fit.segments);
            assert!(jump < 1e-9, "{jump}");
            assert_eq!(fit.parameters, fit.knots.len() as f64);
        }
    }

    #[test]
    fn a_straight_line_gets_no_knot() {
        // Noise-free: the line exactly, one segment.
        let exact = select(&points(|x| 0.001 * x - 0.02, 0.0, 1), &Budget::UNLIMITED)
            .unwrap()
            .unwrap();
        assert_eq!(exact.segments.len(), 1);
        assert!((model(&exact, 100.0) - 0.08).abs() < 1e-12);
        // With noise, C_p along the lasso path is a noisy estimate of the risk, and on pure noise
        // its minimum sometimes sits at a small lambda with a few shrunk knots: measured, 14 of
        // these 20 sessions give the single line, the others 4 to 30 segments. 12 of 20 allows
        // two sessions' change and fails a criterion that overfits as a rule. Whatever it keeps,
        // the curve stays within the noise of a step mean of the line (RMS over the steps under
        // sigma; the least-squares line's own is sigma sqrt(2 / 61) = 0.18 sigma, and measured
        // the worst 0.90 sigma).
        let truth = |x: f64| 0.001 * x - 0.02;
        let mut single = 0;
        for seed in 0..20 {
            let p = points(truth, 0.0045, seed);
            let f = select(&p, &Budget::UNLIMITED).unwrap().unwrap();
            let rms = (p
                .iter()
                .map(|q| (model(&f, q.x) - truth(q.x)).powi(2))
                .sum::<f64>()
                / p.len() as f64)
                .sqrt();
            assert!(rms < 0.0045, "seed {seed}: {rms}");
            single += usize::from(f.segments.len() == 1);
        }
        assert!(single >= 12, "{single} of 20");
    }

    #[test]
    fn degenerate_inputs_give_a_line_or_nothing_and_a_cancelled_budget_stops() {
        let budget = Budget::UNLIMITED;
        // Constant errors: no slope change to pay for.
        let constant = select(&points(|_| 0.3, 0.0, 1), &budget).unwrap().unwrap();
        assert_eq!(constant.segments.len(), 1);
        // Two steps: the line through them.
        let two = &points(|x| 0.001 * x, 0.0, 1)[..2];
        assert_eq!(select(two, &budget).unwrap().unwrap().segments.len(), 1);
        // Every step at one output: nothing to fit a slope to.
        let mut same = points(|x| 0.001 * x, 0.0045, 2);
        for q in &mut same {
            q.x = 5.0;
        }
        assert!(select(&same, &budget).unwrap().is_none());
        // Huge weights (variance 1e-30) and a jump of a thousand noise widths: still a curve.
        let mut heavy = points(|x| if x > 0.0 { 0.5 } else { 0.0 }, 0.0045, 3);
        for q in &mut heavy {
            q.variance = 1e-30;
        }
        let fit = select(&heavy, &budget).unwrap().unwrap();
        assert!(
            fit.segments
                .iter()
                .all(|s| s.k.is_finite() && s.b.is_finite())
        );
        let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
        let cancelled = Budget::unlimited().cancelled_by(flag);
        assert_eq!(
            select(&points(curve, 0.0045, 4), &cancelled).err(),
            Some(OutOfBudget::Cancelled)
        );
    }
}
