//! Stage 2, "dynamic compensation": a piecewise-linear model of the error that stage 1 leaves on
//! each axis (the paper's Equations (5)-(7)).
//!
//! For the steps exciting axis `a`, `x = v_a` is the stage-1 output and `e = x - rate` its error;
//! on each segment `e = k*x + b`, and the corrected output is `x - (k*x + b)`.
//!
//! Segmentation is automatic and reproducible: for every number of segments `m`, the best
//! breakpoints come from dynamic programming over the sorted steps (at least
//! `min_steps_per_segment` steps a segment), and `m` is chosen by the Bayesian information
//! criterion `chi2 + p ln n`, where chi2 weighs each step by the measured noise of its mean
//! (within-step variance / count, carried through stage 1) and `p` counts the curve's values and
//! breakpoints. No tuning constant enters.
//!
//! Three ways to join the segments ([`Joins`]): one continuous curve, refitted by least squares
//! on the chosen breakpoints; independent lines, as the paper fits them; and, by default, mixed:
//! the continuous curve broken by a jump only where the jump pays by the criterion
//! ([`mixed`]), or a smooth polynomial with zero-rate features where that needs fewer
//! parameters ([`smooth`]), whichever has the lower criterion. Mixed was the most accurate on
//! held-out sessions of every device class simulated (1.08x the noise floor in the median over
//! 32 devices, against 1.14x continuous and 1.19x independent; `docs/stage2.md`).
//!
//! Beyond the calibrated range the outermost segment holds: the first segment is unbounded below,
//! the last unbounded above, and together the segments cover every value with no gap.

mod breakpoints;
mod independent;
mod line_costs;
mod mixed;
mod moments;
mod smooth;
mod spline;
#[cfg(test)]
mod test_curves;
mod trend;
mod trend_path;

use super::budget::{Budget, OutOfBudget};
use super::segment::{self, Segment};
use super::settings::Joins;
use breakpoints::Breakpoints;
use line_costs::LineCosts;
use serde::{Deserialize, Serialize};

/// One step as stage 2 sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point {
    /// Stage-1 output on the excited axis (step mean), deg/s.
    pub x: f64,
    /// `x - rate`, deg/s.
    pub error: f64,
    /// Variance of `x` as a step mean, (deg/s)^2.
    pub variance: f64,
    pub rate_dps: f64,
}

impl Point {
    fn weight(&self) -> f64 {
        1.0 / self.variance
    }
}

/// How the breakpoints of one axis are set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Breaks<'a> {
    Auto {
        min_steps_per_segment: usize,
        max_segments: Option<usize>,
    },
    /// Fixed breakpoints (sorted, distinct), e.g. the ends of the paper's ranges.
    Fixed(&'a [f64]),
}

/// Information criterion of one candidate number of segments.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    pub segments: usize,
    pub chi2: f64,
    pub bic: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct AxisFit {
    pub segments: Vec<Segment>,
    /// The breakpoints, outermost ones included (for auto mode, the first and last step).
    pub knots: Vec<f64>,
    pub chi2: f64,
    /// Free parameters of the curve, as the information criterion counts them.
    pub parameters: f64,
    /// The candidates the criterion compared (auto mode only).
    pub candidates: Vec<Candidate>,
}

/// Why stage 2 of one axis did not produce a curve.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Stage2Error {
    /// What kept the fit from succeeding, e.g. a manual segment with no steps.
    #[error("{0}")]
    Unfittable(String),
    #[error(transparent)]
    OutOfBudget(#[from] OutOfBudget),
}

impl From<String> for Stage2Error {
    fn from(message: String) -> Self {
        Stage2Error::Unfittable(message)
    }
}

/// Fits the stage-2 segments of one axis. `points` must be sorted by `x` and hold at least two
/// steps. The automatic selection checks `budget` between units of work.
pub fn fit(
    points: &[Point],
    breaks: Breaks<'_>,
    joins: Joins,
    budget: &Budget,
) -> Result<AxisFit, Stage2Error> {
    match breaks {
        Breaks::Fixed(knots) => {
            let segments = fit_on_knots(points, knots, joins)?;
            let lines = knots.len().saturating_sub(1);
            Ok(AxisFit {
                chi2: chi2(points, &segments),
                parameters: match joins {
                    Joins::Independent => 2 * lines,
                    Joins::Continuous | Joins::Mixed | Joins::Trend | Joins::MixedTrend => {
                        lines + 1
                    }
                } as f64,
                segments,
                knots: knots.to_vec(),
                candidates: Vec::new(),
            })
        }
        Breaks::Auto {
            min_steps_per_segment,
            max_segments,
        } => match joins {
            Joins::Mixed => {
                mixed_fit(points, min_steps_per_segment, max_segments, budget).map(|(f, _)| f)
            }
            Joins::Trend => match trend_path::select(points, budget)? {
                Some(shrunk) if max_segments.is_none_or(|m| shrunk.segments.len() <= m) => {
                    Ok(shrunk)
                }
                // More segments than allowed, more steps than trend filtering takes, or nothing
                // to filter: the default's curve.
                _ => mixed_fit(points, min_steps_per_segment, max_segments, budget).map(|f| f.0),
            },
            Joins::MixedTrend => {
                let (mixed, smooth) =
                    mixed_fit(points, min_steps_per_segment, max_segments, budget)?;
                if smooth {
                    return Ok(mixed);
                }
                // C_p in chi-square units: what each curve's held-out chi-square is estimated
                // to be, its parameters counted as the criterion charges them.
                let cp = |f: &AxisFit| f.chi2 + 2.0 * f.parameters;
                match trend_path::select(points, budget)? {
                    Some(shrunk)
                        if cp(&shrunk) < cp(&mixed)
                            && max_segments.is_none_or(|m| shrunk.segments.len() <= m) =>
                    {
                        Ok(shrunk)
                    }
                    _ => Ok(mixed),
                }
            }
            _ => select(points, min_steps_per_segment, max_segments, joins, budget),
        },
    }
}

/// Mixed joins: the best by the criterion of the pieces (continuous, broken by jumps that pay)
/// and the smooth curve; and whether the smooth curve won.
fn mixed_fit(
    points: &[Point],
    min_steps_per_segment: usize,
    max_segments: Option<usize>,
    budget: &Budget,
) -> Result<(AxisFit, bool), Stage2Error> {
    let min_points = check_min_points(points, min_steps_per_segment)?;
    let pieces = mixed::select(points, min_points, max_segments, budget)?;
    budget.check()?;
    let smooth = smooth::select(points, max_segments);
    let log_n = (points.len() as f64).ln();
    let pieces_criterion = pieces
        .as_ref()
        .map_or(f64::INFINITY, |f| f.chi2 + f.parameters * log_n);
    match smooth {
        Some(s) if s.chi2 + s.parameters * log_n < pieces_criterion => Ok((
            AxisFit {
                segments: s.segments,
                knots: s.knots,
                chi2: s.chi2,
                parameters: s.parameters,
                candidates: Vec::new(),
            },
            true,
        )),
        _ => pieces
            .map(|p| (p, false))
            .ok_or_else(|| "no segmentation could be fitted".to_string().into()),
    }
}

/// Every smooth curve the default's selection compares, each with its parameter count: what
/// the held-out oracle (`calib::heldout::oracle`) chooses among with knowledge of the truth.
pub(crate) fn smooth_candidates(points: &[Point]) -> Vec<(Vec<Segment>, f64)> {
    smooth::candidates(points)
        .into_iter()
        .map(|s| (s.segments, s.parameters))
        .collect()
}

/// The automatic continuous selection, as [`Joins::Mixed`] uses it on each piece.
fn select_continuous(
    points: &[Point],
    min_points: usize,
    max_segments: Option<usize>,
    budget: &Budget,
) -> Result<AxisFit, Stage2Error> {
    select(points, min_points, max_segments, Joins::Continuous, budget)
}

/// The fewest points a segment holds, or why the points cannot hold one.
fn check_min_points(points: &[Point], min_steps_per_segment: usize) -> Result<usize, Stage2Error> {
    let min_points = min_steps_per_segment.max(2);
    if points.len() < min_points {
        return Err(Stage2Error::Unfittable(format!(
            "{} steps cannot hold a segment of {min_points} steps",
            points.len()
        )));
    }
    Ok(min_points)
}

/// The corrected output's largest jump at a breakpoint, deg/s, and whether the corrected output
/// rises with the input everywhere.
pub fn continuity(segments: &[Segment]) -> (f64, bool) {
    let mut max_jump: f64 = 0.0;
    let mut monotonic = segments.iter().all(|s| s.k < 1.0);
    for pair in segments.windows(2) {
        let Some(at) = pair[0].hi else { continue };
        // Corrected output is x - e(x): its jump is the drop of the modelled error.
        let rise = pair[0].error_at(at) - pair[1].error_at(at);
        max_jump = max_jump.max(rise.abs());
        monotonic &= rise >= -1e-12 * at.abs().max(1.0);
    }
    (max_jump, monotonic)
}

/// Every jump of the corrected output at a breakpoint larger than rounding: where it is and
/// the output's rise across it, deg/s.
pub fn jumps(segments: &[Segment]) -> Vec<(f64, f64)> {
    segments
        .windows(2)
        .filter_map(|pair| {
            let at = pair[0].hi?;
            let rise = pair[0].error_at(at) - pair[1].error_at(at);
            (rise.abs() > 1e-12 * at.abs().max(1.0)).then_some((at, rise))
        })
        .collect()
}

/// The stage-2 RMS that a second session at the same rates, with fresh noise, should show for
/// this fit: Mallows' `C_p`, i.e. Efron's covariance penalty with the fit's parameters as its
/// degrees of freedom.
///
/// A fresh session's step `i` misses the fitted curve by its own noise (variance `var_i`) plus
/// the curve's error there; the fitted session's residual is smaller, because the curve has
/// followed that session's noise by `cov(fitted_i, error_i)`. In expectation the held-out sum of
/// squares is the fitted one plus `2 sum cov(fitted_i, error_i)`, and for a least-squares curve
/// of `p` parameters that sum is `p` times the mean variance of a step mean (the trace of the hat
/// matrix). `p` is the count the criterion charges (values, breakpoints, jumps and the search
/// for them), so the selection's own freedom is paid for too.
pub fn predicted_held_out_rms(points: &[Point], fit: &AxisFit) -> f64 {
    let n = points.len() as f64;
    let residual_squares: f64 = points
        .iter()
        .map(|p| {
            let model = segment::find(&fit.segments, p.x).map_or(f64::NAN, |s| s.error_at(p.x));
            (p.error - model).powi(2)
        })
        .sum();
    let mean_variance = points.iter().map(|p| p.variance).sum::<f64>() / n;
    ((residual_squares + 2.0 * fit.parameters * mean_variance) / n).sqrt()
}

fn fit_on_knots(points: &[Point], knots: &[f64], joins: Joins) -> Result<Vec<Segment>, String> {
    if knots.len() < 2 {
        return Err("needs at least two breakpoints".into());
    }
    match joins {
        // Fixed breakpoints leave no jump to find: mixed joins are the continuous curve there.
        Joins::Continuous | Joins::Mixed | Joins::Trend | Joins::MixedTrend => {
            spline::fit(points, knots)
                .map(|(values, _)| segment::segments_through(knots, &values))
                .ok_or_else(|| {
                    format!(
                        "the breakpoints {knots:?} leave a segment with no steps to determine it"
                    )
                })
        }
        Joins::Independent => independent::fit(points, knots).map_err(|j| {
            format!(
                "the segment [{}, {}] holds fewer than two steps",
                knots[j],
                knots[j + 1]
            )
        }),
    }
}

fn chi2(points: &[Point], segments: &[Segment]) -> f64 {
    points
        .iter()
        .map(|p| {
            let model = segment::find(segments, p.x).map_or(f64::NAN, |s| s.error_at(p.x));
            (p.error - model).powi(2) * p.weight()
        })
        .sum()
}

/// Number of free parameters of a curve with `m` segments: its lines and its `m - 1` interior
/// breakpoints.
fn parameters(m: usize, joins: Joins) -> f64 {
    match joins {
        // m + 1 knot values.
        Joins::Continuous | Joins::Mixed | Joins::Trend | Joins::MixedTrend => (2 * m) as f64,
        // 2 per line.
        Joins::Independent => (3 * m - 1) as f64,
    }
}

/// The most points a [`refine`] call may fit in all (each candidate move refits the curve over
/// every point). Sessions of the device classes (up to a few hundred steps an axis, tens of
/// segments) use under a tenth of it, so their refinement always runs to its end. A curve of
/// hundreds of segments over tens of thousands of steps (the step cap with 3 samples a step,
/// whose noisy variances buy a segment for little) stops before the move that would pass the
/// bound: that session's fit went from 23 to 18 s (BENCHMARKS.md, "Cost with the number of
/// rates"); the rest is the selection's own loop over segment counts.
const REFINE_POINT_FITS: usize = 1 << 24;

/// Moves interior knots to neighbouring steps while that lowers the continuous curve's chi2.
///
/// The dynamic programme's breakpoints are optimal for lines fitted independently; joining them
/// into one continuous curve can favour a knot a step or two away. Coordinate descent from the
/// programme's answer closes that gap at the cost of a few refits, of `max_point_fits` points
/// at most in all (the first fit included).
fn refine(
    points: &[Point],
    indices: &mut [usize],
    min_gap: usize,
    max_point_fits: usize,
    budget: &Budget,
) -> Result<f64, OutOfBudget> {
    let mut knots = Vec::with_capacity(indices.len());
    let mut best = knots_chi2(points, indices, Joins::Continuous, &mut knots);
    let mut fitted = points.len();
    for _sweep in 0..8 {
        let mut improved = false;
        for j in 1..indices.len().saturating_sub(1) {
            budget.check()?;
            for candidate in [indices[j] - 1, indices[j] + 1] {
                if candidate < indices[j - 1] + min_gap || candidate + min_gap > indices[j + 1] {
                    continue;
                }
                if fitted + points.len() > max_point_fits {
                    return Ok(best);
                }
                fitted += points.len();
                let original = std::mem::replace(&mut indices[j], candidate);
                let chi2 = knots_chi2(points, indices, Joins::Continuous, &mut knots);
                if chi2 < best {
                    best = chi2;
                    improved = true;
                } else {
                    indices[j] = original;
                }
            }
        }
        if !improved {
            break;
        }
    }
    Ok(best)
}

/// With more points than this (more than any session of the device classes, 201 rates an axis),
/// the search over segment counts stops [`PATIENCE`] counts past the best.
const PATIENT_ABOVE: usize = 256;
const PATIENCE: usize = 6;

fn select(
    points: &[Point],
    min_steps_per_segment: usize,
    max_segments: Option<usize>,
    joins: Joins,
    budget: &Budget,
) -> Result<AxisFit, Stage2Error> {
    let min_points = check_min_points(points, min_steps_per_segment)?;
    let line_costs = LineCosts::new(points);
    let mut table = Breakpoints::new(&line_costs, points.len(), min_points);
    let log_n = (points.len() as f64).ln();
    let bic = |m: usize, chi2: f64| chi2 + parameters(m, joins) * log_n;
    let limit = max_segments.unwrap_or(usize::MAX).min(table.max_segments());
    let mut knots = Vec::new();

    // The programme's breakpoints for each number of segments. chi2 >= 0, so once the penalty
    // alone reaches the best criterion found, no larger number of segments can win.
    //
    // That bound is loose when chi2 is large (thousands of steps: chi2 ~ n), and each further
    // number of segments costs a layer of the table; beyond [`PATIENT_ABOVE`] points the search
    // also stops once [`PATIENCE`] numbers in a row have not beaten the best.
    let patience = if points.len() > PATIENT_ABOVE {
        PATIENCE
    } else {
        usize::MAX
    };
    let mut tried: Vec<(Vec<usize>, f64)> = Vec::new();
    let mut best_bic = f64::INFINITY;
    let mut best_m = 0;
    for m in 1..=limit {
        if bic(m, 0.0) >= best_bic || m - best_m > patience {
            break;
        }
        let Some(indices) = table.knots(m, budget)? else {
            break;
        };
        let chi2 = knots_chi2(points, &indices, joins, &mut knots);
        if bic(m, chi2) < best_bic {
            best_bic = bic(m, chi2);
            best_m = m;
        }
        tried.push((indices, chi2));
    }
    // Joined into one curve, the leading candidates may gain from moving breakpoints (see
    // `refine`); the others are too far behind for a refinement to bring them level.
    if joins != Joins::Independent
        && let Some(lead) = argmin(tried.iter().enumerate().map(|(i, (_, c))| bic(i + 1, *c)))
    {
        let end = (lead + 2).min(tried.len());
        for (indices, chi2) in &mut tried[lead.saturating_sub(1)..end] {
            *chi2 = refine(points, indices, min_points - 1, REFINE_POINT_FITS, budget)?;
        }
    }
    let candidates: Vec<Candidate> = tried
        .iter()
        .enumerate()
        .map(|(i, (_, chi2))| Candidate {
            segments: i + 1,
            chi2: *chi2,
            bic: bic(i + 1, *chi2),
        })
        .collect();
    let chosen = argmin(candidates.iter().map(|c| c.bic))
        .filter(|&i| candidates[i].bic.is_finite())
        .ok_or_else(|| "no segmentation could be fitted".to_string())?;
    let knots: Vec<f64> = tried[chosen].0.iter().map(|&i| points[i].x).collect();
    let segments = fit_on_knots(points, &knots, joins)?;
    Ok(AxisFit {
        chi2: candidates[chosen].chi2,
        parameters: parameters(chosen + 1, joins),
        segments,
        knots,
        candidates,
    })
}

/// Chi-square of the curve on the breakpoints at the given points, infinite if it cannot be
/// fitted.
fn knots_chi2(points: &[Point], indices: &[usize], joins: Joins, knots: &mut Vec<f64>) -> f64 {
    knots.clear();
    knots.extend(indices.iter().map(|&i| points[i].x));
    match joins {
        Joins::Continuous | Joins::Mixed | Joins::Trend | Joins::MixedTrend => {
            spline::fit(points, knots).map_or(f64::INFINITY, |(_, chi2)| chi2)
        }
        Joins::Independent => {
            fit_on_knots(points, knots, joins).map_or(f64::INFINITY, |s| chi2(points, &s))
        }
    }
}

/// Index of the smallest value (the first of equals); NaN never wins.
fn argmin(values: impl Iterator<Item = f64>) -> Option<usize> {
    values
        .enumerate()
        .filter(|(_, v)| !v.is_nan())
        .min_by(|(_, a), (_, b)| a.total_cmp(b))
        .map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::*;

    const NO_LIMIT: Budget = Budget::UNLIMITED;

    use super::test_curves::{KNOTS, Normal, curve};

    /// Steps at -300..=300 every 10 deg/s with errors `error(x)` plus noise of `sigma`.
    fn points(error: impl Fn(f64) -> f64, sigma: f64, seed: u64) -> Vec<Point> {
        let mut noise = Normal(seed);
        (-30..=30)
            .map(|i| {
                let rate = i as f64 * 10.0;
                let e = error(rate) + sigma * noise.sample();
                Point {
                    x: rate + e,
                    error: e,
                    variance: sigma * sigma,
                    rate_dps: rate,
                }
            })
            .collect()
    }

    const AUTO: Breaks<'static> = Breaks::Auto {
        min_steps_per_segment: 3,
        max_segments: None,
    };

    #[test]
    fn automatic_breakpoints_land_on_the_kinks_of_a_piecewise_linear_error() {
        // Noise of a 500-sample step mean at 0.1 deg/s per sample.
        let sigma = 0.1 / 500f64.sqrt();
        let exact = (0..10)
            .filter(|&seed| {
                let fit = fit(
                    &points(curve, sigma, seed),
                    AUTO,
                    Joins::Continuous,
                    &NO_LIMIT,
                )
                .unwrap();
                let (jump, monotonic) = continuity(&fit.segments);
                assert!(jump < 1e-12 && monotonic);
                // A breakpoint sits on the step at the kink: x = rate + error, and the error's
                // noise (0.0045) is far below the 10 deg/s step spacing.
                fit.segments.len() == KNOTS.len() - 1
                    && fit.knots[1..5]
                        .iter()
                        .zip(&KNOTS[1..5])
                        .all(|(found, kink)| (found - kink - curve(*kink)).abs() < 5.0 * sigma)
            })
            .count();
        // BIC adds a spurious segment when noise alone lowers chi2 by more than 2 ln 61 = 8.2 at
        // the best of ~50 positions, which happens in the order of one session in ten; 8 of 10
        // allows for that and still fails a criterion that over- or under-fits as a rule.
        assert!(exact >= 8, "{exact} of 10");
    }

    #[test]
    fn refinement_moves_a_misplaced_knot_and_stops_at_its_bound_of_work() {
        // The kink at 100 deg/s (index 40) with the knot put one step off, at 110: moving it
        // back lowers chi2 by far more than the noise (a 2e-4 deg/s curve error against step
        // means of 1e-5), so an unbounded refinement makes the move.
        let sigma = 1e-5;
        let p = points(
            |x| {
                if x < 100.0 {
                    0.0
                } else {
                    2e-4 * (x - 100.0) / 10.0
                }
            },
            sigma,
            3,
        );
        let start = [0, 41, p.len() - 1];
        let mut moved = start;
        let before = knots_chi2(&p, &start, Joins::Continuous, &mut Vec::new());
        let after = refine(&p, &mut moved, 1, usize::MAX, &NO_LIMIT).unwrap();
        assert_eq!(moved, [0, 40, p.len() - 1]);
        assert!(after < before);
        // A bound of one fit over the points: only the starting curve's, no move is tried.
        let mut bounded = start;
        let chi2 = refine(&p, &mut bounded, 1, p.len(), &NO_LIMIT).unwrap();
        assert_eq!(bounded, start);
        assert_eq!(chi2, before);
    }

    #[test]
    fn a_straight_error_line_gets_a_single_segment() {
        let sigma = 0.0045;
        let single = (0..20)
            .filter(|&seed| {
                let p = points(|x| 0.001 * x - 0.02, sigma, seed);
                fit(&p, AUTO, Joins::Continuous, &NO_LIMIT)
                    .unwrap()
                    .segments
                    .len()
                    == 1
            })
            .count();
        // BIC's penalty of 2 ln 61 = 8.2 per added segment is beaten by noise alone when the best
        // of ~55 possible breakpoints lowers chi2 by more than that, which happens for a few
        // percent of sessions; 16 of 20 leaves room for that and still fails a criterion that
        // overfits as a rule.
        assert!(single >= 16, "{single} of 20");
    }

    #[test]
    fn independent_segments_jump_and_continuous_ones_do_not() {
        let sigma = 0.0045;
        let p = points(curve, sigma, 11);
        let independent = fit(&p, AUTO, Joins::Independent, &NO_LIMIT).unwrap();
        let continuous = fit(&p, AUTO, Joins::Continuous, &NO_LIMIT).unwrap();
        assert!(continuity(&independent.segments).0 > 1e-6);
        assert!(continuity(&continuous.segments).0 < 1e-12);
    }

    #[test]
    fn thousands_of_rates_fit_with_mixed_joins_and_a_cancelled_budget_stops_every_stage() {
        // 6,000 steps: past the exact candidates, so the thinned table and the patience bound
        // are what runs.
        let mut noise = Normal(17);
        let sigma = 0.0045;
        let p: Vec<Point> = (0..6000)
            .map(|i| {
                let rate = -300.0 + 0.1 * i as f64;
                let e = curve(rate) + sigma * noise.sample();
                Point {
                    x: rate + e,
                    error: e,
                    variance: sigma * sigma,
                    rate_dps: rate,
                }
            })
            .collect();
        let fit = fit(&p, AUTO, Joins::Mixed, &NO_LIMIT).unwrap();
        // The curve's four kinks need five segments; chi2 per step near 1 says it was found.
        assert!(fit.chi2 / p.len() as f64 <= 1.1, "{}", fit.chi2);
        let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
        let cancelled = Budget::unlimited().cancelled_by(flag);
        for joins in [
            Joins::Continuous,
            Joins::Independent,
            Joins::Mixed,
            Joins::Trend,
            Joins::MixedTrend,
        ] {
            assert_eq!(
                super::fit(&p, AUTO, joins, &cancelled),
                Err(Stage2Error::OutOfBudget(OutOfBudget::Cancelled))
            );
        }
    }

    #[test]
    fn fixed_breakpoints_reproduce_a_manual_segmentation() {
        let p = points(curve, 0.0045, 5);
        let fit = fit(&p, Breaks::Fixed(&KNOTS), Joins::Continuous, &NO_LIMIT).unwrap();
        assert_eq!(fit.segments.len(), 5);
        assert_eq!(fit.segments[0].lo, None);
        assert_eq!(fit.segments[0].hi, Some(-150.0));
        assert_eq!(fit.segments[4].lo, Some(200.0));
        assert_eq!(fit.segments[4].hi, None);
        assert!(fit.candidates.is_empty());
    }

    #[test]
    fn breakpoints_with_no_steps_between_them_are_an_error() {
        let p = points(curve, 0.0045, 5);
        let err = fit(
            &p,
            Breaks::Fixed(&[0.0, 1.0, 2.0, 3.0]),
            Joins::Independent,
            &NO_LIMIT,
        )
        .unwrap_err();
        assert_eq!(
            err,
            Stage2Error::Unfittable("the segment [1, 2] holds fewer than two steps".into())
        );
    }
}
