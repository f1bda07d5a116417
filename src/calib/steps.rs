//! Step aggregates: everything the fit needs from the raw samples of one step.
//!
//! A step is the group of samples taken at one commanded rate on one excited axis. The fit only
//! ever uses step means and their noise, so ingest reduces each step to a [`StepAccumulator`] in
//! one pass and memory does not grow with the number of samples.

use super::axis::Axis;
use serde::{Deserialize, Serialize};

/// Running mean and covariance of the raw `[gx, gy, gz]` samples of one step, updated with
/// Welford's algorithm (numerically stable for long steps with a large mean).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepAccumulator {
    count: u64,
    mean: [f64; 3],
    /// Sums of products of deviations from the running mean: xx, yy, zz, xy, xz, yz.
    comoment: [f64; 6],
    temperature_count: u64,
    temperature_mean: f64,
}

impl StepAccumulator {
    pub fn new() -> Self {
        Self::default()
    }

    #[inline]
    pub fn push(&mut self, raw: [f64; 3]) {
        self.count += 1;
        // Through i64: one conversion instruction where u64 takes six, the same value (a count
        // is far below 2^53).
        let inv_n = 1.0 / self.count as i64 as f64;
        let d0 = raw[0] - self.mean[0];
        let d1 = raw[1] - self.mean[1];
        let d2 = raw[2] - self.mean[2];
        self.mean[0] += d0 * inv_n;
        self.mean[1] += d1 * inv_n;
        self.mean[2] += d2 * inv_n;
        // Deviations from the updated mean; the product of old and new deviations keeps the
        // update exact (Welford).
        let e0 = raw[0] - self.mean[0];
        let e1 = raw[1] - self.mean[1];
        let e2 = raw[2] - self.mean[2];
        self.comoment[0] += d0 * e0;
        self.comoment[1] += d1 * e1;
        self.comoment[2] += d2 * e2;
        self.comoment[3] += d0 * e1;
        self.comoment[4] += d0 * e2;
        self.comoment[5] += d1 * e2;
    }

    #[inline]
    pub fn push_temperature(&mut self, temperature_c: f64) {
        self.temperature_count += 1;
        self.temperature_mean +=
            (temperature_c - self.temperature_mean) / self.temperature_count as f64;
    }

    /// Pools another accumulator of the same step into this one (Chan et al.'s parallel update).
    pub fn merge(&mut self, other: &StepAccumulator) {
        if other.count == 0 {
            return;
        }
        if self.count == 0 {
            *self = other.clone();
            return;
        }
        let n_a = self.count as f64;
        let n_b = other.count as f64;
        let n = n_a + n_b;
        let d = [
            other.mean[0] - self.mean[0],
            other.mean[1] - self.mean[1],
            other.mean[2] - self.mean[2],
        ];
        let w = n_a * n_b / n;
        let pairs = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)];
        for (c, (i, j)) in pairs.into_iter().enumerate() {
            self.comoment[c] += other.comoment[c] + d[i] * d[j] * w;
        }
        for (i, di) in d.iter().enumerate() {
            self.mean[i] += di * n_b / n;
        }
        self.count += other.count;
        if other.temperature_count > 0 {
            let t_a = self.temperature_count as f64;
            let t_b = other.temperature_count as f64;
            self.temperature_mean =
                (self.temperature_mean * t_a + other.temperature_mean * t_b) / (t_a + t_b);
            self.temperature_count += other.temperature_count;
        }
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// The aggregate of this step, as the fit consumes it.
    pub fn finish(&self, axis: Axis, rate_dps: f64) -> Step {
        let denominator = if self.count > 1 {
            (self.count - 1) as f64
        } else {
            1.0
        };
        let c = self.comoment.map(|m| m / denominator);
        Step {
            axis,
            rate_dps,
            count: self.count,
            mean: self.mean,
            covariance: [[c[0], c[3], c[4]], [c[3], c[1], c[5]], [c[4], c[5], c[2]]],
            temperature_c: (self.temperature_count > 0).then_some(self.temperature_mean),
        }
    }
}

/// One step of a session reduced to what the fit needs. Rates and outputs in deg/s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Step {
    /// The turntable axis excited, in the device frame.
    pub axis: Axis,
    /// Commanded table rate, deg/s.
    pub rate_dps: f64,
    /// Number of raw samples pooled into this step.
    pub count: u64,
    /// Mean raw output `[gx, gy, gz]`, deg/s.
    pub mean: [f64; 3],
    /// Sample covariance of the raw outputs (divisor `count - 1`), (deg/s)^2.
    pub covariance: [[f64; 3]; 3],
    /// Mean temperature of the step, when the session has a temperature column.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temperature_c: Option<f64>,
}

impl Step {
    /// The true rate vector of this step: the commanded rate on the excited axis, zero elsewhere.
    pub fn true_rate(&self) -> [f64; 3] {
        let mut rate = [0.0; 3];
        rate[self.axis.index()] = self.rate_dps;
        rate
    }

    /// Covariance of the step mean, `covariance / count`.
    pub fn mean_covariance(&self) -> [[f64; 3]; 3] {
        let n = self.count.max(1) as f64;
        self.covariance.map(|row| row.map(|c| c / n))
    }
}

/// Reduces a stream of samples to its steps, each run of consecutive samples of one axis and rate
/// a step, as ingest does for a simulated session. For the held-out evaluation and the tests in
/// the calib tree, which do not depend on ingest.
pub(crate) fn from_samples(samples: impl Iterator<Item = super::sample::Sample>) -> Vec<Step> {
    let mut out = Vec::new();
    let mut current: Option<(Axis, f64, StepAccumulator)> = None;
    for s in samples {
        match &mut current {
            Some((axis, rate, acc)) if *axis == s.axis && *rate == s.rate_dps => acc.push(s.gyro),
            _ => {
                if let Some((axis, rate, acc)) = current.take() {
                    out.push(acc.finish(axis, rate));
                }
                let mut acc = StepAccumulator::new();
                acc.push(s.gyro);
                current = Some((s.axis, s.rate_dps, acc));
            }
        }
        if let (Some(t), Some((_, _, acc))) = (s.temp_c, &mut current) {
            acc.push_temperature(t);
        }
    }
    out.extend(current.map(|(axis, rate, acc)| acc.finish(axis, rate)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(samples: &[[f64; 3]]) -> ([f64; 3], [[f64; 3]; 3]) {
        let n = samples.len() as f64;
        let mut mean = [0.0; 3];
        for s in samples {
            for i in 0..3 {
                mean[i] += s[i] / n;
            }
        }
        let mut cov = [[0.0; 3]; 3];
        for s in samples {
            for i in 0..3 {
                for j in 0..3 {
                    cov[i][j] += (s[i] - mean[i]) * (s[j] - mean[j]) / (n - 1.0);
                }
            }
        }
        (mean, cov)
    }

    fn samples() -> Vec<[f64; 3]> {
        (0..1000)
            .map(|i| {
                let t = i as f64;
                [
                    300.0 + (t * 0.37).sin(),
                    -2.0 + (t * 1.3).cos() * 0.2,
                    1e3 + (t * 0.11).sin() * (t * 0.7).cos(),
                ]
            })
            .collect()
    }

    #[test]
    fn welford_matches_two_pass_mean_and_covariance() {
        let data = samples();
        let mut acc = StepAccumulator::new();
        data.iter().for_each(|s| acc.push(*s));
        let step = acc.finish(Axis::X, 300.0);
        let (mean, cov) = naive(&data);
        for i in 0..3 {
            assert!((step.mean[i] - mean[i]).abs() < 1e-12 * mean[i].abs().max(1.0));
            for j in 0..3 {
                assert!((step.covariance[i][j] - cov[i][j]).abs() < 1e-10);
            }
        }
    }

    #[test]
    fn merging_two_halves_equals_one_pass() {
        let data = samples();
        let mut whole = StepAccumulator::new();
        data.iter().for_each(|s| whole.push(*s));
        let (left, right) = data.split_at(337);
        let mut a = StepAccumulator::new();
        let mut b = StepAccumulator::new();
        left.iter().for_each(|s| a.push(*s));
        right.iter().for_each(|s| b.push(*s));
        a.merge(&b);
        let (w, m) = (whole.finish(Axis::Y, 1.0), a.finish(Axis::Y, 1.0));
        assert_eq!(w.count, m.count);
        for i in 0..3 {
            assert!((w.mean[i] - m.mean[i]).abs() < 1e-12 * w.mean[i].abs().max(1.0));
            for j in 0..3 {
                assert!((w.covariance[i][j] - m.covariance[i][j]).abs() < 1e-10);
            }
        }
    }
}
