//! Static records of known noise, for the Allan deviation ([`crate::calib::noise`]).
//!
//! Each axis's output is `bias + white + flicker + random walk`, sampled every `tau0` = 1/rate:
//! - white rate noise of angle random walk `N`: independent Gaussians of standard deviation
//!   `N / sqrt(tau0)` (Allan variance `N^2 / tau`);
//! - rate random walk `K`: a running sum of Gaussians of standard deviation `K sqrt(tau0)`
//!   (Allan variance `K^2 tau / 3` for tau much longer than tau0);
//! - bias instability `B` as flicker noise, made as a sum of first-order Gauss-Markov processes
//!   (AR(1), each started in its stationary state) with correlation times spaced two per decade
//!   from `2 tau0` to 100 times the record's length, of equal variance. Two per decade leave a
//!   ripple of 0.4% in the Allan deviation of their sum (measured from the closed form below),
//!   flat at `0.664 B` from about 100 tau0 to the record's length. The variance is set from the
//!   closed form of a Gauss-Markov process's Allan variance, `2 s^2 T^2 / tau^2 (tau/T - 3/2 +
//!   2 e^(-tau/T) - e^(-2 tau/T) / 2)`, summed over the processes, at the geometric middle of
//!   the span. Chosen over a 1/f filter (Kasdin's) because it streams in O(processes) a sample
//!   and its Allan variance is known in closed form at every tau, which the tests compare with.
//!
//! The three axes draw from three streams of the seed; within an axis one Gaussian a sample for
//! white noise, one for the random walk, then one per Gauss-Markov process.

use super::error::{SimulatorError, check};
use super::rng::Xoshiro256StarStar;
use crate::calib::axis::Axis;
use crate::calib::noise::FLICKER_FLOOR;
use crate::calib::sample::Sample;

/// The noise of one axis, in datasheet units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoiseFigures {
    pub arw_deg_per_sqrt_h: f64,
    pub bias_instability_deg_per_h: f64,
    pub rrw_deg_per_h_sqrt_h: f64,
}

impl NoiseFigures {
    /// A plausible consumer MEMS gyro: 0.3 deg/sqrt(h), 5 deg/h, 20 deg/h/sqrt(h).
    pub const MEMS: NoiseFigures = NoiseFigures {
        arw_deg_per_sqrt_h: 0.3,
        bias_instability_deg_per_h: 5.0,
        rrw_deg_per_h_sqrt_h: 20.0,
    };
}

/// What a static record simulates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StaticPlan {
    pub seconds: f64,
    pub rate_hz: f64,
    pub bias_dps: [f64; 3],
    pub noise: NoiseFigures,
    pub seed: u64,
}

/// Gauss-Markov correlation times per decade.
const PROCESSES_PER_DECADE: f64 = 2.0;

/// The Allan variance of a Gauss-Markov process of variance 1 and correlation time `t` at `tau`.
pub fn gauss_markov_avar(t: f64, tau: f64) -> f64 {
    let x = tau / t;
    2.0 / (x * x) * (x - 1.5 + 2.0 * (-x).exp() - 0.5 * (-2.0 * x).exp())
}

/// The flicker part of one axis: the Gauss-Markov processes and their common standard deviation.
#[derive(Clone, Debug)]
pub struct FlickerModel {
    pub correlation_times_s: Vec<f64>,
    pub sigma_dps: f64,
}

impl FlickerModel {
    pub fn new(bias_instability_dps: f64, tau0_s: f64, seconds: f64) -> FlickerModel {
        let (lo, hi) = (2.0 * tau0_s, 100.0 * seconds.max(tau0_s));
        let count = ((hi / lo).log10() * PROCESSES_PER_DECADE).ceil() as usize + 1;
        let correlation_times_s: Vec<f64> = (0..count)
            .map(|i| lo * 10f64.powf(i as f64 / PROCESSES_PER_DECADE))
            .collect();
        let middle = (lo * hi).sqrt();
        let unit: f64 = correlation_times_s
            .iter()
            .map(|&t| gauss_markov_avar(t, middle))
            .sum();
        let target = (FLICKER_FLOOR * bias_instability_dps).powi(2);
        FlickerModel {
            correlation_times_s,
            sigma_dps: (target / unit).sqrt(),
        }
    }

    /// The Allan variance of the sum at `tau`, (deg/s)^2.
    pub fn avar(&self, tau: f64) -> f64 {
        self.sigma_dps.powi(2)
            * self
                .correlation_times_s
                .iter()
                .map(|&t| gauss_markov_avar(t, tau))
                .sum::<f64>()
    }
}

struct AxisNoise {
    rng: Xoshiro256StarStar,
    white_sigma: f64,
    walk_sigma: f64,
    walk: f64,
    /// Per process: its coefficient, its innovation's standard deviation and its state.
    markov: Vec<(f64, f64, f64)>,
}

impl AxisNoise {
    fn new(plan: &StaticPlan, axis: usize) -> Self {
        let tau0 = 1.0 / plan.rate_hz;
        let n = plan.noise.arw_deg_per_sqrt_h / 60.0;
        let b = plan.noise.bias_instability_deg_per_h / 3600.0;
        let k = plan.noise.rrw_deg_per_h_sqrt_h / 216_000.0;
        let mut rng = Xoshiro256StarStar::for_stream(plan.seed, 100 + axis as u64);
        let flicker = FlickerModel::new(b, tau0, plan.seconds);
        let markov = if b > 0.0 {
            flicker
                .correlation_times_s
                .iter()
                .map(|&t| {
                    let phi = (-tau0 / t).exp();
                    let innovation = flicker.sigma_dps * (1.0 - phi * phi).sqrt();
                    (phi, innovation, flicker.sigma_dps * rng.gaussian())
                })
                .collect()
        } else {
            Vec::new()
        };
        AxisNoise {
            rng,
            white_sigma: n / tau0.sqrt(),
            walk_sigma: k * tau0.sqrt(),
            walk: 0.0,
            markov,
        }
    }

    #[inline]
    fn next(&mut self) -> f64 {
        let white = self.white_sigma * self.rng.gaussian();
        let value = white + self.walk;
        self.walk += self.walk_sigma * self.rng.gaussian();
        let mut flicker = 0.0;
        for (phi, innovation, state) in &mut self.markov {
            flicker += *state;
            *state = *phi * *state + *innovation * self.rng.gaussian();
        }
        value + flicker
    }
}

/// The samples of a static record, in time order.
pub struct StaticSimulation {
    axes: [AxisNoise; 3],
    bias_dps: [f64; 3],
    rate_hz: f64,
    index: usize,
    count: usize,
}

impl StaticPlan {
    pub fn validate(&self) -> Result<usize, SimulatorError> {
        check(
            || "--rate-hz".into(),
            self.rate_hz,
            "positive and at most 1e6",
            |v| v > 0.0 && v <= 1e6,
        )?;
        check(
            || "--static".into(),
            self.seconds,
            "positive",
            |v| v > 0.0 && v.is_finite(),
        )?;
        let noise = self.noise;
        for (name, value) in [
            ("--arw", noise.arw_deg_per_sqrt_h),
            ("--bias-instability", noise.bias_instability_deg_per_h),
            ("--rrw", noise.rrw_deg_per_h_sqrt_h),
        ] {
            check(
                || name.into(),
                value,
                "finite and non-negative",
                |v| v.is_finite() && v >= 0.0,
            )?;
        }
        let count = (self.seconds * self.rate_hz).round();
        check(
            || "--static x --rate-hz".into(),
            count,
            "at most 2^25 samples (a static record's limit)",
            |v| v <= crate::calib::noise::MAX_SAMPLES as f64,
        )?;
        Ok(count as usize)
    }
}

/// Simulates a static record.
pub fn simulate_static(plan: &StaticPlan) -> Result<StaticSimulation, SimulatorError> {
    let count = plan.validate()?;
    Ok(StaticSimulation {
        axes: std::array::from_fn(|a| AxisNoise::new(plan, a)),
        bias_dps: plan.bias_dps,
        rate_hz: plan.rate_hz,
        index: 0,
        count,
    })
}

impl StaticSimulation {
    /// The rates of one axis alone (no time stamps), for tests that need many records fast.
    pub fn axis_rates(plan: &StaticPlan, axis: usize) -> Result<Vec<f64>, SimulatorError> {
        let count = plan.validate()?;
        let mut noise = AxisNoise::new(plan, axis);
        Ok((0..count)
            .map(|_| plan.bias_dps[axis] + noise.next())
            .collect())
    }
}

impl Iterator for StaticSimulation {
    type Item = Sample;

    fn next(&mut self) -> Option<Sample> {
        if self.index == self.count {
            return None;
        }
        let gyro = std::array::from_fn(|a| self.bias_dps[a] + self.axes[a].next());
        // From the index, so time carries no growing rounding error.
        let t_s = self.index as f64 / self.rate_hz;
        self.index += 1;
        Some(Sample {
            axis: Axis::X,
            rate_dps: 0.0,
            gyro,
            t_s: Some(t_s),
            temp_c: None,
        })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = self.count - self.index;
        (left, Some(left))
    }
}
