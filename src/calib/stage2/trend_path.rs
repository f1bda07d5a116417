//! Trend-filtered joins: the continuous curve of L1 trend filtering ([`trend`](super::trend)),
//! its penalty `lambda` chosen along a grid by Mallows' `C_p`.
//!
//! The degrees of freedom of order-1 trend filtering are unbiasedly estimated by the number of
//! knots it keeps plus two (Tibshirani and Taylor, "Degrees of freedom in lasso problems",
//! Annals of Statistics 2012), so `C_p = chi2 + 2 (knots + 2)` estimates the held-out chi-square
//! at the same rates without a search to pay for: `lambda` is one continuous parameter, the knots
//! follow from it.

use super::trend::Problem;
use super::{AxisFit, Point, spline};
use crate::calib::budget::{Budget, OutOfBudget};
use crate::calib::segment::{self, Segment};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Grid points per decade of `lambda`, from `lambda_max` (the straight line) down.
const PER_DECADE: f64 = 6.0;
/// Decades below `lambda_max` the grid may reach.
const DECADES: f64 = 6.0;
/// The walk down the grid stops once `C_p` is this far (chi-square units) above the best: the
/// penalty rises by 2 a knot and chi2 falls by less, so the best cannot come back.
const GIVE_UP: f64 = 20.0;
/// A multiplier this close to `lambda` (relative) marks a kept knot.
const ACTIVE: f64 = 1e-4;

/// Experimental variant switch (set by examples while the variants are compared).
pub static VARIANT: AtomicUsize = AtomicUsize::new(0);
pub static MARGIN: AtomicUsize = AtomicUsize::new(0);

/// One grid point's candidate.
struct Candidate {
    knots: Vec<f64>,
    penalised: Vec<f64>,
    chi2_penalised: f64,
    relaxed: Option<(Vec<f64>, f64)>,
    /// The interior steps with a knot (index into the kinks) and their slope changes.
    active: Vec<usize>,
    kinks: Vec<f64>,
}

pub(super) fn select(points: &[Point], budget: &Budget) -> Result<Option<AxisFit>, OutOfBudget> {
    let variant = VARIANT.load(Ordering::Relaxed);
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
    if n < 2 {
        return Ok(None);
    }
    if n < 4 {
        return Ok(line());
    }
    let problem = Problem::new(&x, &y, &w);
    let chi2_of = |knots: &[f64], values: &[f64]| -> f64 {
        let segments = segment::segments_through(knots, values);
        chi2(points, &segments)
    };
    let log_n = (n as f64).ln();
    let path = |scale: &[f64]| -> Result<Option<Candidate>, OutOfBudget> {
        let Some(lambda_max) = problem
            .lambda_max(scale)
            .filter(|l| l.is_finite() && *l > 0.0)
        else {
            return Ok(None);
        };
        let mut best: Option<(f64, Candidate)> = None;
        let mut warm: Option<Vec<f64>> = None;
        let steps = (PER_DECADE * DECADES) as usize;
        for k in 1..=steps {
            budget.check()?;
            let lambda = lambda_max * 10f64.powf(-(k as f64) / PER_DECADE);
            let solution = problem.solve(lambda, scale, warm.as_deref());
            let active: Vec<usize> = (0..n - 2)
                .filter(|&i| solution.nu[i].abs() >= (1.0 - ACTIVE) * lambda * scale[i])
                .collect();
            let mut knots = Vec::with_capacity(active.len() + 2);
            let mut penalised = Vec::with_capacity(active.len() + 2);
            knots.push(x[0]);
            penalised.push(solution.values[0]);
            for &i in &active {
                knots.push(x[i + 1]);
                penalised.push(solution.values[i + 1]);
            }
            knots.push(x[n - 1]);
            penalised.push(solution.values[n - 1]);
            let chi2_penalised = chi2_of(&knots, &penalised);
            let df = (active.len() + 2) as f64;
            let relaxed = spline::fit(points, &knots);
            let criterion = match variant % 10 {
                2 => relaxed.as_ref().map_or(f64::INFINITY, |r| r.1) + 2.0 * df,
                3 => relaxed.as_ref().map_or(f64::INFINITY, |r| r.1) + log_n * (2.0 * df - 2.0),
                _ => chi2_penalised + 2.0 * df,
            };
            let kinks: Vec<f64> = active.iter().map(|&i| solution.kinks[i]).collect();
            let candidate = Candidate {
                knots,
                penalised,
                chi2_penalised,
                relaxed,
                active,
                kinks,
            };
            warm = Some(solution.nu);
            let dense = candidate.active.len() + 2 >= n;
            match &best {
                Some((b, _)) if criterion >= *b => {
                    if criterion > b + GIVE_UP {
                        break;
                    }
                }
                _ => best = Some((criterion, candidate)),
            }
            if dense {
                break;
            }
        }
        Ok(best.map(|b| b.1))
    };
    let ones = vec![1.0; n - 2];
    let Some(mut chosen) = path(&ones)? else {
        return Ok(line());
    };
    if variant % 10 >= 5 {
        // Adaptive: a kink the first pass found large is penalised less, by its size over the
        // noise of a raw slope change there.
        let noise = problem.kink_noise();
        let mut scale = ones.clone();
        for (&i, k) in chosen.active.iter().zip(&chosen.kinks) {
            let z = k.abs() / noise[i];
            scale[i] = match variant % 10 {
                5 => 1.0 / (1.0 + z),
                6 => 1.0 / (1.0 + z * z).sqrt(),
                _ => 1.0 / (1.0 + 10.0 * z),
            };
        }
        if let Some(second) = path(&scale)? {
            chosen = second;
        }
    }
    let df = chosen.knots.len() as f64;
    let values = match (variant % 10, &chosen.relaxed) {
        (1..=3, Some((relaxed, _))) => relaxed.clone(),
        (4, Some((relaxed, _))) => relaxed
            .iter()
            .zip(&chosen.penalised)
            .map(|(r, p)| 0.5 * (r + p))
            .collect(),
        _ => chosen.penalised.clone(),
    };
    let chi2 = if values == chosen.penalised {
        chosen.chi2_penalised
    } else {
        chi2_of(&chosen.knots, &values)
    };
    Ok(Some(AxisFit {
        segments: segment::segments_through(&chosen.knots, &values),
        knots: chosen.knots,
        chi2,
        parameters: df,
        candidates: Vec::new(),
    }))
}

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
