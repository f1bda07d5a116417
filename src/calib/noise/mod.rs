//! Noise characterisation of a static record: the overlapping Allan deviation per axis and the
//! datasheet figures read from it (IEEE Std 952-1997, IEEE Std 1431-2004).
//!
//! Conventions of this module (beside gyrocal's, in [`crate::calib`]):
//! - A *static record* is a run with the unit at rest: commanded rate 0 on every row, time stamps
//!   `t_s` in seconds at one regular interval `tau0_s` ([`StaticRecord`]). Rates are deg/s.
//! - Averaging times `tau_s` are whole multiples `m * tau0_s` of the sample interval; the Allan
//!   deviation `adev_dps` is in deg/s.
//! - The figures are in datasheet units: angle random walk `N` in deg/sqrt(h), bias instability
//!   `B` in deg/h, rate random walk `K` in deg/h/sqrt(h). In the model of the Allan variance that
//!   they come from, with `N` in deg/sqrt(s), `B` in deg/s and `K` in deg/s/sqrt(s):
//!   `sigma^2(tau) = N^2 / tau + (2 ln 2 / pi) B^2 + K^2 tau / 3` (IEEE 952, Annex C), so that
//!   `N` is the -1/2 line at `tau` = 1 s, `B` the flat floor divided by `sqrt(2 ln 2 / pi)`
//!   = 0.664, and `K` the +1/2 line at `tau` = 3 s.
//! - Every interval is two-sided at [`NoiseOptions::confidence`] (default 95%).
//!
//! Memory: the record is held once, one f64 per sample and axis (24 bytes a sample; 32 while
//! its time stamps are checked); the Allan deviation turns it into its cumulative sum in place.
//! [`MAX_SAMPLES`] bounds it.

mod adev;
mod edf;
mod error;
mod figures;
mod record;

pub use adev::{AdevPoint, TauSpacing, overlapping_adev, taus};
pub use edf::{NoiseType, chi_squared_interval, edf_simple};
pub use error::NoiseError;
pub use figures::{FLICKER_FLOOR, Figure, NoiseFit, fit_noise_model};
pub use record::{INTERVAL_TOLERANCE, MAX_SAMPLES, MIN_SAMPLES, StaticRecord};

use crate::calib::axis::Axis;
use serde::Serialize;

/// How a static record is analysed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoiseOptions {
    /// The averaging times.
    pub spacing: TauSpacing,
    /// Two-sided confidence level of every interval, in (0, 1).
    pub confidence: f64,
}

impl Default for NoiseOptions {
    fn default() -> Self {
        Self {
            spacing: TauSpacing::Octave,
            confidence: 0.95,
        }
    }
}

/// The noise of one axis.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AxisNoise {
    pub axis: Axis,
    /// The Allan deviation at each averaging time, ascending.
    pub points: Vec<AdevPoint>,
    /// The fitted model of the Allan variance the figures are read from.
    pub fit: NoiseFit,
    /// Angle random walk, deg/sqrt(h); `None` when white rate noise never dominates.
    pub arw_deg_per_sqrt_h: Option<Figure>,
    /// Bias instability, deg/h; `None` when the record does not reach the flat floor.
    pub bias_instability_deg_per_h: Option<Figure>,
    /// Rate random walk, deg/h/sqrt(h); `None` when the record is too short to show it.
    pub rrw_deg_per_h_sqrt_h: Option<Figure>,
}

/// The noise of the three axes of a static record.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NoiseReport {
    pub samples: usize,
    pub tau0_s: f64,
    pub confidence: f64,
    pub axes: Vec<AxisNoise>,
}

/// Analyses a static record: the overlapping Allan deviation of each axis and its figures.
/// The record is consumed (its memory becomes the cumulative sums); axes run on up to three
/// threads.
pub fn analyse(record: StaticRecord, options: &NoiseOptions) -> Result<NoiseReport, NoiseError> {
    if !(options.confidence > 0.0 && options.confidence < 1.0) {
        return Err(NoiseError::Confidence(options.confidence));
    }
    let samples = record.samples();
    let tau0_s = record.tau0_s();
    let ms = taus(samples, options.spacing);
    let axes = record.into_axes();
    let results: Vec<Vec<AdevPoint>> = std::thread::scope(|scope| {
        let handles: Vec<_> = axes
            .into_iter()
            .map(|rates| {
                let ms = &ms;
                scope.spawn(move || overlapping_adev(rates, tau0_s, ms))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("the Allan deviation does not panic"))
            .collect()
    });
    let axes = Axis::ALL
        .into_iter()
        .zip(results)
        .map(|(axis, points)| axis_noise(axis, points, samples, options.confidence))
        .collect();
    Ok(NoiseReport {
        samples,
        tau0_s,
        confidence: options.confidence,
        axes,
    })
}

fn axis_noise(axis: Axis, points: Vec<AdevPoint>, samples: usize, confidence: f64) -> AxisNoise {
    let (fit, points) = fit_noise_model(points, samples, confidence);
    AxisNoise {
        axis,
        arw_deg_per_sqrt_h: fit.arw(&points, confidence),
        bias_instability_deg_per_h: fit.bias_instability(&points, confidence),
        rrw_deg_per_h_sqrt_h: fit.rrw(&points, confidence),
        points,
        fit,
    }
}

#[cfg(test)]
mod tests;
