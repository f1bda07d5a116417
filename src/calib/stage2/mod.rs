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
//! By default the segments join into one continuous curve, refitted by least squares on the
//! chosen breakpoints. Continuity is the choice because the corrected output then cannot jump at a
//! breakpoint and, with every slope `k < 1`, is monotonic; independently fitted segments (the
//! paper's way, available as [`Joins::Independent`]) jump at every breakpoint by about the noise
//! of a line's end, which in held-out tests costs accuracy rather than buying it (the measurements
//! are in `docs/stage2.md`).
//!
//! Beyond the calibrated range the outermost segment holds: the first segment is unbounded below,
//! the last unbounded above, and together the segments cover every value with no gap.

mod breakpoints;
mod independent;
mod line_costs;
mod spline;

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
    /// The candidates the criterion compared (auto mode only).
    pub candidates: Vec<Candidate>,
}

/// Fits the stage-2 segments of one axis. `points` must be sorted by `x` and hold at least two
/// steps. The error names what kept the fit from succeeding.
pub fn fit(points: &[Point], breaks: Breaks<'_>, joins: Joins) -> Result<AxisFit, String> {
    match breaks {
        Breaks::Fixed(knots) => {
            let segments = fit_on_knots(points, knots, joins)?;
            Ok(AxisFit {
                chi2: chi2(points, &segments),
                segments,
                knots: knots.to_vec(),
                candidates: Vec::new(),
            })
        }
        Breaks::Auto {
            min_steps_per_segment,
            max_segments,
        } => select(points, min_steps_per_segment, max_segments, joins),
    }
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

/// Leave-one-step-out cross-validation: each step's stage-2 error when the whole stage-2 fit,
/// breakpoint selection included, is redone without it. `None` when some fold cannot be fitted.
pub fn cross_validate(points: &[Point], breaks: Breaks<'_>, joins: Joins) -> Option<Vec<f64>> {
    let mut rest = Vec::with_capacity(points.len().saturating_sub(1));
    points
        .iter()
        .enumerate()
        .map(|(held_out, p)| {
            rest.clear();
            rest.extend(
                points
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| *i != held_out)
                    .map(|(_, q)| *q),
            );
            let fit = fit(&rest, breaks, joins).ok()?;
            let s = segment::find(&fit.segments, p.x)?;
            Some(p.x - s.error_at(p.x) - p.rate_dps)
        })
        .collect()
}

fn fit_on_knots(points: &[Point], knots: &[f64], joins: Joins) -> Result<Vec<Segment>, String> {
    if knots.len() < 2 {
        return Err("needs at least two breakpoints".into());
    }
    match joins {
        Joins::Continuous => spline::fit(points, knots)
            .map(|values| segment::segments_through(knots, &values))
            .ok_or_else(|| {
                format!("the breakpoints {knots:?} leave a segment with no steps to determine it")
            }),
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
        Joins::Continuous => (2 * m) as f64,
        // 2 per line.
        Joins::Independent => (3 * m - 1) as f64,
    }
}

fn select(
    points: &[Point],
    min_steps_per_segment: usize,
    max_segments: Option<usize>,
    joins: Joins,
) -> Result<AxisFit, String> {
    let min_points = min_steps_per_segment.max(2);
    if points.len() < min_points {
        return Err(format!(
            "{} steps cannot hold a segment of {min_points} steps",
            points.len()
        ));
    }
    let line_costs = LineCosts::new(points);
    let mut table = Breakpoints::new(&line_costs, points.len(), min_points);
    let log_n = (points.len() as f64).ln();
    let limit = max_segments.unwrap_or(usize::MAX).min(table.max_segments());
    let mut best: Option<(f64, AxisFit)> = None;
    let mut candidates = Vec::new();
    for m in 1..=limit {
        // chi2 >= 0, so no curve with this many segments or more can beat the best found.
        let floor = parameters(m, joins) * log_n;
        if best
            .as_ref()
            .is_some_and(|(best_bic, _)| floor >= *best_bic)
        {
            break;
        }
        let Some(indices) = table.knots(m) else { break };
        let knots: Vec<f64> = indices.iter().map(|&i| points[i].x).collect();
        let Ok(segments) = fit_on_knots(points, &knots, joins) else {
            continue;
        };
        let chi2 = chi2(points, &segments);
        let bic = chi2 + floor;
        candidates.push(Candidate {
            segments: m,
            chi2,
            bic,
        });
        if best.as_ref().is_none_or(|(best_bic, _)| bic < *best_bic) {
            let fit = AxisFit {
                segments,
                knots,
                chi2,
                candidates: Vec::new(),
            };
            best = Some((bic, fit));
        }
    }
    let (_, mut best) = best.ok_or_else(|| "no segmentation could be fitted".to_string())?;
    best.candidates = candidates;
    Ok(best)
}
