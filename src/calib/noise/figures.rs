//! The datasheet figures, read from the Allan deviation.
//!
//! Method (IEEE Std 952-1997, Annex C): the Allan variance is fitted as the sum of the three
//! fixed-slope terms of a gyro's noise, `sigma^2(tau) = N^2/tau + (2 ln2/pi) B^2 + K^2 tau/3`:
//! on a log-log plot, the lines of slope -1/2 (angle random walk), 0 (bias instability) and
//! +1/2 (rate random walk). The fit is weighted least squares in the variance, each point
//! weighted by its own variance `2 sigma^4 / edf` (iterated: the weights and each point's noise
//! type, hence its edf, come from the previous fit), with each coefficient kept non-negative
//! (every subset of the terms is tried; the best feasible one wins).
//!
//! A fit of the whole curve, rather than of each line alone over the points where the local
//! log-log slope is near -1/2 (resp. +1/2): the local slope between two neighbouring octaves has
//! a spread of +-0.5 and more at the long averaging times, where rate random walk shows itself
//! (a few clusters: edf 2 to 5), so a region chosen by slope is chosen by the noise. The fitted
//! terms find the regions instead.
//!
//! Each figure is then read at the one averaging time where it is best determined: where
//! `edf * share^2` is largest, `share` being its term's part of the fitted variance (the relative
//! variance of the term read there is `2 / (edf share^2)`). It is that point's variance less the
//! other two fitted terms at that time, converted; its interval is that point's chi-squared
//! interval, less the same. The point is one where the term is the largest of the three; a
//! figure whose term is the largest nowhere, or whose interval reaches 0 (the record cannot
//! tell it from nothing at the confidence level), is not resolved by the record: `None`. ARW is the -1/2 line through that point read at
//! 1 s; bias instability the floor over 0.664 (`sqrt(2 ln2 / pi)`); RRW the +1/2 line at 3 s.

use super::adev::AdevPoint;
use super::edf::{NoiseType, chi_squared_interval, edf_simple};
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

/// `sqrt(2 ln 2 / pi)`, the flat floor of flicker rate noise's Allan deviation over its
/// bias instability: 0.6643.
pub const FLICKER_FLOOR: f64 = 0.664_282_089_165_290_2;

/// The fitted model of the Allan variance, in base units: `sigma^2(tau) = n^2/tau + (FLICKER_FLOOR
/// b)^2 + k^2 tau / 3` with `n` in deg/sqrt(s), `b` in deg/s, `k` in deg/s/sqrt(s). A term the
/// data do not support is 0. These draw the fitted slopes of a plot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct NoiseFit {
    pub n_deg_per_sqrt_s: f64,
    pub b_dps: f64,
    pub k_dps_per_sqrt_s: f64,
}

/// A figure with its interval, and where it was read.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Figure {
    pub value: f64,
    /// `[low, high]` at the report's confidence level.
    pub ci: [f64; 2],
    /// The averaging time it was read at, s.
    pub tau_s: f64,
    /// The degrees of freedom of that point.
    pub edf: f64,
}

const TERMS: usize = 3;
const WHITE: usize = 0;
const FLICKER: usize = 1;
const RRW: usize = 2;
/// IRLS rounds. Measured on a simulated hour at 100 Hz (the MEMS figures): from the fourth
/// round to the sixth the figures and fitted terms move by at most 2%, from the sixth to the
/// twelfth by 0.25% (the rate random walk term; the others less), far inside their intervals.
const ROUNDS: usize = 6;

fn basis(term: usize, tau: f64) -> f64 {
    match term {
        WHITE => 1.0 / tau,
        FLICKER => 1.0,
        _ => tau,
    }
}

impl NoiseFit {
    fn from_coefficients(c: [f64; TERMS]) -> Self {
        NoiseFit {
            n_deg_per_sqrt_s: c[WHITE].sqrt(),
            b_dps: c[FLICKER].sqrt() / FLICKER_FLOOR,
            k_dps_per_sqrt_s: (3.0 * c[RRW]).sqrt(),
        }
    }

    fn coefficients(&self) -> [f64; TERMS] {
        [
            self.n_deg_per_sqrt_s.powi(2),
            (self.b_dps * FLICKER_FLOOR).powi(2),
            self.k_dps_per_sqrt_s.powi(2) / 3.0,
        ]
    }

    /// The fitted variance of each term at `tau`.
    fn terms(&self, tau: f64) -> [f64; TERMS] {
        let c = self.coefficients();
        std::array::from_fn(|j| c[j] * basis(j, tau))
    }

    /// The fitted Allan variance at `tau`, (deg/s)^2.
    pub fn avar(&self, tau: f64) -> f64 {
        self.terms(tau).iter().sum()
    }

    fn dominant(&self, tau: f64) -> NoiseType {
        let t = self.terms(tau);
        if t[WHITE] >= t[FLICKER] && t[WHITE] >= t[RRW] {
            NoiseType::WhiteFm
        } else if t[FLICKER] >= t[RRW] {
            NoiseType::FlickerFm
        } else {
            NoiseType::RandomWalkFm
        }
    }

    /// Angle random walk, deg/sqrt(h).
    pub fn arw(&self, points: &[AdevPoint], confidence: f64) -> Option<Figure> {
        self.read(points, WHITE, confidence, |r, tau| (r * tau).sqrt() * 60.0)
    }

    /// Bias instability, deg/h.
    pub fn bias_instability(&self, points: &[AdevPoint], confidence: f64) -> Option<Figure> {
        self.read(points, FLICKER, confidence, |r, _| {
            r.sqrt() / FLICKER_FLOOR * 3600.0
        })
    }

    /// Rate random walk, deg/h/sqrt(h).
    pub fn rrw(&self, points: &[AdevPoint], confidence: f64) -> Option<Figure> {
        self.read(points, RRW, confidence, |r, tau| {
            (3.0 * r / tau).sqrt() * 3600.0 * 60.0
        })
    }

    /// Term `term` read where it is best determined; `convert(variance, tau)` to its units.
    fn read(
        &self,
        points: &[AdevPoint],
        term: usize,
        confidence: f64,
        convert: impl Fn(f64, f64) -> f64,
    ) -> Option<Figure> {
        if self.coefficients()[term] <= 0.0 {
            return None;
        }
        let share = |p: &AdevPoint| self.terms(p.tau_s)[term] / self.avar(p.tau_s);
        let dominant = |p: &&AdevPoint| {
            let t = self.terms(p.tau_s);
            (0..TERMS).all(|j| t[term] >= t[j])
        };
        let best = points
            .iter()
            .filter(dominant)
            .max_by(|a, b| (a.edf * share(a).powi(2)).total_cmp(&(b.edf * share(b).powi(2))))?;
        let t = self.terms(best.tau_s);
        let others: f64 = (0..TERMS).filter(|&j| j != term).map(|j| t[j]).sum();
        let value = |dev: f64| convert((dev * dev - others).max(0.0), best.tau_s);
        let [low, high] = chi_squared_interval(best.adev_dps, best.edf, confidence);
        if low * low <= others {
            // The interval reaches 0: at this confidence the record cannot tell the term from
            // nothing (a minute's last point, edf 2, "finds" a bias instability of [0, 46]).
            return None;
        }
        Some(Figure {
            value: value(best.adev_dps),
            ci: [value(low), value(high)],
            tau_s: best.tau_s,
            edf: best.edf,
        })
    }
}

/// Fits the noise model to the Allan deviation of a record of `samples` samples, and sets each
/// point's edf (for the noise type the fit finds dominant there) and its interval.
pub fn fit_noise_model(
    mut points: Vec<AdevPoint>,
    samples: usize,
    confidence: f64,
) -> (NoiseFit, Vec<AdevPoint>) {
    let phase_points = samples + 1;
    let mut fit: Option<NoiseFit> = None;
    for _ in 0..ROUNDS {
        let edfs: Vec<f64> = points
            .iter()
            .map(|p| {
                let noise = fit.map_or(NoiseType::WhiteFm, |f| f.dominant(p.tau_s));
                edf_simple(phase_points, p.m, noise)
            })
            .collect();
        let scales: Vec<f64> = points
            .iter()
            .map(|p| match fit {
                Some(f) if f.avar(p.tau_s) > 0.0 => f.avar(p.tau_s),
                _ => p.adev_dps * p.adev_dps,
            })
            .collect();
        fit = Some(NoiseFit::from_coefficients(weighted_fit(
            &points, &edfs, &scales,
        )));
    }
    let fit = fit.unwrap_or(NoiseFit {
        n_deg_per_sqrt_s: 0.0,
        b_dps: 0.0,
        k_dps_per_sqrt_s: 0.0,
    });
    for p in &mut points {
        p.edf = edf_simple(phase_points, p.m, fit.dominant(p.tau_s));
        p.adev_ci = chi_squared_interval(p.adev_dps, p.edf, confidence);
    }
    (fit, points)
}

/// The non-negative coefficients minimising `sum_k edf_k / 2 ((avar_k - model_k) / scale_k)^2`.
fn weighted_fit(points: &[AdevPoint], edfs: &[f64], scales: &[f64]) -> [f64; TERMS] {
    let usable: Vec<usize> = (0..points.len())
        .filter(|&k| {
            // Rates near f64's range overflow the squares; such points carry nothing.
            let finite = scales[k].is_finite() && edfs[k].is_finite();
            finite && scales[k] > 0.0 && points[k].adev_dps > 0.0 && points[k].adev_dps.is_finite()
        })
        .collect();
    let mut best: Option<(f64, [f64; TERMS])> = None;
    for subset in 1u32..(1 << TERMS) {
        let columns: Vec<usize> = (0..TERMS).filter(|j| subset & (1 << j) != 0).collect();
        if columns.len() > usable.len() {
            continue;
        }
        let row_weight = |k: usize| (edfs[k] / 2.0).sqrt() / scales[k];
        let mut a = DMatrix::<f64>::from_fn(usable.len(), columns.len(), |r, c| {
            let k = usable[r];
            row_weight(k) * basis(columns[c], points[k].tau_s)
        });
        let y = DVector::<f64>::from_fn(usable.len(), |r, _| {
            let k = usable[r];
            row_weight(k) * points[k].adev_dps.powi(2)
        });
        // Columns scaled to unit norm: 1/tau and tau differ by 10^6 over a record.
        let norms: Vec<f64> = (0..columns.len()).map(|c| a.column(c).norm()).collect();
        if norms.iter().any(|n| !(*n > 0.0)) {
            continue;
        }
        for (c, n) in norms.iter().enumerate() {
            a.column_mut(c).scale_mut(1.0 / n);
        }
        if a.iter().chain(y.iter()).any(|v| !v.is_finite()) {
            continue;
        }
        // Bounded iterations: a 3-column SVD converges in a handful; None is a skipped subset.
        let Some(svd) = a.clone().try_svd(true, true, f64::EPSILON, 1000) else {
            continue;
        };
        let Ok(solution) = svd.solve(&y, 1e-14) else {
            continue;
        };
        let mut coefficients = [0.0; TERMS];
        for (c, &j) in columns.iter().enumerate() {
            coefficients[j] = solution[c] / norms[c];
        }
        if columns.iter().any(|&j| !(coefficients[j] > 0.0)) {
            continue;
        }
        let cost = (&a * &solution - &y).norm_squared();
        if best.is_none_or(|(c, _)| cost < c) {
            best = Some((cost, coefficients));
        }
    }
    best.map_or([0.0; TERMS], |(_, c)| c)
}
