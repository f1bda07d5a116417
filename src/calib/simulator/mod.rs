//! A synthetic three-axis gyro on a rate table: produces sessions with known truth, to test the
//! calibration end to end and to reproduce the paper.
//!
//! # Device model
//!
//! For a true rate vector `w` (deg/s) and unit temperature `T` (°C), each sample is
//!
//! ```text
//! raw = bias + tempco * (T - 25) + M * (w + n(w)) + noise,   n(w)_a = n_a(w_a)
//! raw = lsb * round(raw / lsb)                                 (when an LSB is set)
//! ```
//!
//! - `bias`, `M` follow gyrocal's conventions (see [`crate::calib`]): `M` row-major, `M[i][j]`
//!   output axis `i`'s response to a true rate on axis `j`.
//! - `n_a` is axis `a`'s [`Nonlinearity`], applied to that axis's own true rate before `M`, so a
//!   perfect stage-1 correction `M^-1 (raw - bias)` leaves exactly `n_a(w_a)` plus noise on axis
//!   `a`: the error curve stage 2 fits. Table 2 of the paper fits that error against the stage-1
//!   output rather than the true rate; the two differ by less than 0.003 deg/s (see [`paper`]).
//! - `noise` is white Gaussian, standard deviation `noise_dps`, independent across axes and
//!   samples. Quantisation rounds half away from zero.
//! - `tempco` (deg/s per °C, default 0) makes the bias follow the unit's temperature, which warms
//!   slowly after power-on (see [`unit_temperature_c`]); the temperature column, when recorded,
//!   is that temperature plus sensor noise.
//!
//! # Session
//!
//! Each axis in turn (x, y, z), each rate of the plan in order, `samples_per_step` samples at
//! `sample_rate_hz`, [`SETTLE_S`] seconds between steps: sample `j` of step `k` (counted over the
//! whole session) is at `t = k * (samples_per_step / sample_rate_hz + SETTLE_S) + j /
//! sample_rate_hz`. The table is perfect: the true rate is the commanded rate on the excited
//! axis, zero on the others.
//!
//! # Determinism
//!
//! All randomness comes from [`rng`] (xoshiro256** seeded through SplitMix64, Gaussian by the
//! polar method), written here so a seed reproduces a session bit for bit whatever crate
//! versions resolve. A session draws its gyro noise from one stream, in sample order and x, y, z
//! within a sample, and its temperature noise from another, both derived from the plan's seed.
//! This module does no I/O: writers consume the [`Simulation`] iterator.

mod classes;
mod device;
mod error;
mod nonlinearity;
pub mod paper;
pub mod rng;
mod session;
mod static_record;

pub use classes::{DeviceClass, Scenario};
pub use device::{BIAS_REFERENCE_TEMP_C, DeviceModel};
pub use error::SimulatorError;
pub use nonlinearity::{NonlinearTerm, Nonlinearity, PiecewiseLinear, RangeLine};
pub use session::{
    SETTLE_S, START_TEMP_C, SessionPlan, Simulation, TEMP_SENSOR_NOISE_C, WARMUP_RISE_C,
    WARMUP_TAU_S, simulate, try_simulate, unit_temperature_c,
};
pub use static_record::{
    FlickerModel, NoiseFigures, StaticPlan, StaticSimulation, gauss_markov_avar, simulate_static,
};
