//! Held-out evaluation: fit one simulated session of a device, judge the coefficients on a
//! second session of the same device with fresh noise.
//!
//! This is what a user does with a real device, and the only figure in which nothing fitted has
//! seen the data judged. The ratio of the held-out stage-2 RMS to the held-out session's own
//! noise floor (`sqrt(mean(var / n))` of its step means) is 1 for a perfect correction and about
//! `sqrt(1 + p / n)` for a curve of `p` parameters fitted to `n` steps.

pub mod oracle;

use super::axis_map::AxisMap;
use super::error::FitError;
use super::fit::fit;
use super::metrics;
use super::settings::FitSettings;
use super::simulator::{DeviceClass, Scenario, simulate};
use super::steps::{Step, from_samples};
use serde::Serialize;

/// Noise seed of the fitted session; the held-out one is the next seed.
pub const FIT_SEED: u64 = 1;
pub const HELD_OUT_SEED: u64 = 2;

/// One axis of one trial.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct AxisOutcome {
    /// Held-out stage-2 RMS over its noise floor.
    pub ratio: f64,
    pub held_out_rms_dps: f64,
    pub held_out_floor_dps: f64,
    /// What the held-out RMS is in expectation over the held-out session's noise, deg/s:
    /// `sqrt(floor^2 + mean(d^2))`, `d` the corrected noise-free output's error at each step
    /// (known here because the device is simulated). The held-out RMS scatters about it by the
    /// held-out session's own noise, about `1 / sqrt(2 n)` of the floor's share for `n` steps.
    pub expected_rms_dps: f64,
    /// The fit's own estimate of the held-out stage-2 RMS (`cv_rms_stage2_dps`), deg/s.
    pub cv_rms_dps: Option<f64>,
    pub segments: usize,
    pub max_jump_dps: f64,
}

/// A device fitted on one session and judged on another.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Trial {
    pub class: DeviceClass,
    pub device_seed: u64,
    pub rates: usize,
    pub axes: AxisMap<AxisOutcome>,
}

/// The steps of `scenario`'s session with noise seed `seed`, as ingest would aggregate them.
pub fn session_steps(scenario: &Scenario, seed: u64) -> Vec<Step> {
    from_samples(simulate(&scenario.device, &scenario.session(seed)))
}

/// Fits `scenario` on its session of seed [`FIT_SEED`] and judges it on [`HELD_OUT_SEED`].
pub fn trial(scenario: &Scenario, settings: &FitSettings) -> Result<Trial, FitError> {
    let fitted = fit(&session_steps(scenario, FIT_SEED), settings)?.coefficients;
    let correction = fitted.correction();
    let held_out = metrics::evaluate(&correction, &session_steps(scenario, HELD_OUT_SEED));
    let expected_bias_squares = AxisMap::from_fn(|axis| {
        let rates = &scenario.plan.rates_dps;
        let squares: f64 = rates
            .iter()
            .map(|&rate| {
                let mut w = [0.0; 3];
                w[axis.index()] = rate;
                let out = correction.apply(scenario.device.true_output(w))[axis.index()];
                (out - rate).powi(2)
            })
            .sum();
        squares / rates.len() as f64
    });
    let axes = AxisMap::from_fn(|axis| {
        let judged = &held_out.axes[axis];
        let own = &fitted.metrics.axes[axis];
        AxisOutcome {
            ratio: judged.rms_stage2_dps / judged.noise_floor_dps,
            held_out_rms_dps: judged.rms_stage2_dps,
            held_out_floor_dps: judged.noise_floor_dps,
            expected_rms_dps: (judged.noise_floor_dps.powi(2) + expected_bias_squares[axis]).sqrt(),
            cv_rms_dps: own.cv_rms_stage2_dps,
            segments: own.segments,
            max_jump_dps: own.max_jump_dps,
        }
    });
    Ok(Trial {
        class: scenario.class,
        device_seed: scenario.device_seed,
        rates: scenario.plan.rates_dps.len(),
        axes,
    })
}

/// The standard set of devices the targets are judged on: `per_class` device seeds (1, 2, ...)
/// of every class.
pub fn standard_scenarios(per_class: u64) -> Vec<Scenario> {
    DeviceClass::ALL
        .into_iter()
        .flat_map(|class| (1..=per_class).map(move |seed| class.scenario(seed)))
        .collect()
}

/// Median of the values (the mean of the middle two for an even count); NaN for none.
pub fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    match values.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => values[n / 2],
        n => 0.5 * (values[n / 2 - 1] + values[n / 2]),
    }
}
