//! A simulated rate-table session: the paper's procedure run on a [`DeviceModel`], streamed as
//! [`Sample`]s.

use super::device::{BIAS_REFERENCE_TEMP_C, DeviceModel};
use super::error::{SimulatorError, check};
use super::rng::Xoshiro256StarStar;
use crate::calib::axis::Axis;
use crate::calib::sample::Sample;
use serde::{Deserialize, Serialize};
use std::iter::FusedIterator;

/// Time between the last sample of one step and the first of the next, s: the table
/// accelerating to the next rate and settling, during which nothing is recorded.
pub const SETTLE_S: f64 = 2.0;
/// Unit temperature at the start of a session, °C: the bias reference, so a device's `bias_dps`
/// is its bias at power-on.
pub const START_TEMP_C: f64 = BIAS_REFERENCE_TEMP_C;
/// Self-heating after power-on: the unit warms by [`WARMUP_RISE_C`] with time constant
/// [`WARMUP_TAU_S`], so over the default session (~460 s) it drifts by about 2 °C.
pub const WARMUP_RISE_C: f64 = 4.0;
pub const WARMUP_TAU_S: f64 = 600.0;
/// Standard deviation of the temperature sensor's white noise, °C.
pub const TEMP_SENSOR_NOISE_C: f64 = 0.05;

/// Substreams of the session seed: the gyro noise does not change when the temperature column
/// is switched on or off.
const GYRO_NOISE_STREAM: u64 = 2;
const TEMPERATURE_STREAM: u64 = 3;

/// The unit's true temperature `t_s` seconds into a session, °C.
pub fn unit_temperature_c(t_s: f64) -> f64 {
    START_TEMP_C - WARMUP_RISE_C * (-t_s / WARMUP_TAU_S).exp_m1()
}

/// What to run on the rate table, and what to record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SessionPlan {
    /// Commanded rates, deg/s, run in this order on each axis in turn (x, y, z).
    pub rates_dps: Vec<f64>,
    pub samples_per_step: usize,
    /// White noise standard deviation on each output axis, deg/s.
    pub noise_dps: f64,
    /// Output resolution; `None` leaves outputs unquantised.
    pub lsb_dps: Option<f64>,
    /// Record the unit temperature in `Sample::temp_c`. The unit warms, and a device with a
    /// bias temperature coefficient drifts, whether or not the temperature is recorded.
    pub temperature: bool,
    /// Record the session time in `Sample::t_s`.
    pub time: bool,
    pub sample_rate_hz: f64,
    pub seed: u64,
}

impl SessionPlan {
    /// The paper's rates: −300 to +300 deg/s in steps of 10 (61 rates).
    pub fn paper_rates() -> Vec<f64> {
        // From integers, so that every rate is exact rather than an accumulated sum.
        (-30..=30).map(|i| i as f64 * 10.0).collect()
    }

    /// Number of steps: every rate on every axis.
    pub fn step_count(&self) -> usize {
        3 * self.rates_dps.len()
    }

    /// Number of samples the session yields; `None` if it overflows `usize`.
    pub fn sample_count(&self) -> Option<usize> {
        self.rates_dps
            .len()
            .checked_mul(3)?
            .checked_mul(self.samples_per_step)
    }

    pub fn validate(&self) -> Result<(), SimulatorError> {
        for (i, rate) in self.rates_dps.iter().enumerate() {
            check(
                || format!("rates_dps[{i}]"),
                *rate,
                "finite",
                f64::is_finite,
            )?;
        }
        check(
            || "noise_dps".into(),
            self.noise_dps,
            "finite and >= 0",
            |v| v.is_finite() && v >= 0.0,
        )?;
        if let Some(lsb) = self.lsb_dps {
            check(
                || "lsb_dps".into(),
                lsb,
                "finite and > 0",
                |v| v.is_finite() && v > 0.0,
            )?;
        }
        check(
            || "sample_rate_hz".into(),
            self.sample_rate_hz,
            "finite and > 0",
            |v| v.is_finite() && v > 0.0,
        )?;
        if self.sample_count().is_none() {
            return Err(SimulatorError::TooManySamples {
                rates: self.rates_dps.len(),
                samples_per_step: self.samples_per_step,
            });
        }
        Ok(())
    }
}

impl Default for SessionPlan {
    /// The paper's procedure: 61 rates, 500 samples a step, 0.1 deg/s noise, no quantisation,
    /// no time or temperature column, 1000 Hz, seed 1.
    fn default() -> Self {
        Self {
            rates_dps: Self::paper_rates(),
            samples_per_step: 500,
            noise_dps: 0.1,
            lsb_dps: None,
            temperature: false,
            time: false,
            sample_rate_hz: 1000.0,
            seed: 1,
        }
    }
}

/// Simulates `plan` on `device`. The iterator owns what it needs, so it can outlive both.
///
/// # Panics
/// If the device or the plan is invalid; use [`try_simulate`] for untrusted input.
pub fn simulate(device: &DeviceModel, plan: &SessionPlan) -> Simulation {
    try_simulate(device, plan).unwrap_or_else(|error| panic!("cannot simulate: {error}"))
}

/// Simulates `plan` on `device`, after checking both.
pub fn try_simulate(
    device: &DeviceModel,
    plan: &SessionPlan,
) -> Result<Simulation, SimulatorError> {
    device.validate()?;
    plan.validate()?;
    let remaining = plan.sample_count().expect("validated");
    // The true rate is constant over a step, so the noise-free output is computed once a step
    // and each sample only adds drift, noise and quantisation.
    let step_outputs = Axis::ALL
        .iter()
        .flat_map(|&axis| {
            plan.rates_dps.iter().map(move |&rate| {
                let mut w = [0.0; 3];
                w[axis.index()] = rate;
                device.true_output(w)
            })
        })
        .collect();
    let tempco = device.bias_tempco_dps_per_c;
    Ok(Simulation {
        rates_dps: plan.rates_dps.clone(),
        step_outputs,
        tempco,
        drifts: tempco.iter().any(|&c| c != 0.0),
        samples_per_step: plan.samples_per_step,
        noise_dps: plan.noise_dps,
        lsb_dps: plan.lsb_dps,
        record_temperature: plan.temperature,
        record_time: plan.time,
        sample_rate_hz: plan.sample_rate_hz,
        step_period_s: plan.samples_per_step as f64 / plan.sample_rate_hz + SETTLE_S,
        gyro_rng: Xoshiro256StarStar::for_stream(plan.seed, GYRO_NOISE_STREAM),
        temperature_rng: Xoshiro256StarStar::for_stream(plan.seed, TEMPERATURE_STREAM),
        step: 0,
        sample: 0,
        remaining,
    })
}

/// The samples of a simulated session, generated lazily: memory is one noise-free output per
/// step, whatever the number of samples.
#[derive(Clone, Debug)]
pub struct Simulation {
    rates_dps: Vec<f64>,
    /// Noise-free output at the bias reference temperature, per step in session order.
    step_outputs: Vec<[f64; 3]>,
    tempco: [f64; 3],
    drifts: bool,
    samples_per_step: usize,
    noise_dps: f64,
    lsb_dps: Option<f64>,
    record_temperature: bool,
    record_time: bool,
    sample_rate_hz: f64,
    step_period_s: f64,
    gyro_rng: Xoshiro256StarStar,
    temperature_rng: Xoshiro256StarStar,
    step: usize,
    sample: usize,
    remaining: usize,
}

impl Iterator for Simulation {
    type Item = Sample;

    #[inline]
    fn next(&mut self) -> Option<Sample> {
        if self.remaining == 0 {
            return None;
        }
        let (step, sample) = (self.step, self.sample);
        let n_rates = self.rates_dps.len();
        // From the indices rather than accumulated, so time carries no growing rounding error.
        let t_s = step as f64 * self.step_period_s + sample as f64 / self.sample_rate_hz;
        let temperature_c =
            (self.drifts || self.record_temperature).then(|| unit_temperature_c(t_s));

        let mut gyro = self.step_outputs[step];
        if let (true, Some(temp_c)) = (self.drifts, temperature_c) {
            let dt = temp_c - BIAS_REFERENCE_TEMP_C;
            for (g, c) in gyro.iter_mut().zip(self.tempco) {
                *g += c * dt;
            }
        }
        for g in &mut gyro {
            *g += self.noise_dps * self.gyro_rng.gaussian();
        }
        if let Some(lsb) = self.lsb_dps {
            for g in &mut gyro {
                *g = lsb * (*g / lsb).round();
            }
        }

        let out = Sample {
            axis: Axis::ALL[step / n_rates],
            rate_dps: self.rates_dps[step % n_rates],
            gyro,
            t_s: self.record_time.then_some(t_s),
            temp_c: temperature_c
                .filter(|_| self.record_temperature)
                .map(|t| t + TEMP_SENSOR_NOISE_C * self.temperature_rng.gaussian()),
        };

        self.remaining -= 1;
        self.sample += 1;
        if self.sample == self.samples_per_step {
            self.sample = 0;
            self.step += 1;
        }
        Some(out)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        (self.remaining, Some(self.remaining))
    }
}

impl ExactSizeIterator for Simulation {}
impl FusedIterator for Simulation {}

#[cfg(test)]
mod tests;
