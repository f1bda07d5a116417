//! Metrics of a correction on a session, all over step means and all through
//! [`Correction::apply`](super::correction::Correction), so they measure exactly what a device
//! will do with the coefficients.

mod evaluate;
mod scale_factor;

pub use evaluate::evaluate;

use super::axis::Axis;
use super::axis_map::AxisMap;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// How well a correction does on one axis of a session. Errors are on the excited axis, over the
/// step means of the steps exciting it: raw is `mean - rate`, stage 1 is `v - rate`, stage 2 is
/// `out - rate`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AxisErrors {
    pub steps: usize,
    /// Largest |rate| among the steps, deg/s.
    pub full_scale_dps: f64,
    pub rms_raw_dps: f64,
    pub rms_stage1_dps: f64,
    pub rms_stage2_dps: f64,
    /// `100 * (1 - rms_stage2 / rms_stage1)`: the paper's headline figure (52.37%).
    pub reduction_pct: f64,
    /// `sqrt(mean(var / n))` of the stage-1 output: the RMS error no correction can beat.
    pub noise_floor_dps: f64,
    /// Scale-factor nonlinearity, `max |error| / full scale`, in ppm, after each stage.
    pub nonlinearity_stage1_ppm: f64,
    pub nonlinearity_stage2_ppm: f64,
    /// Scale-factor asymmetry `|K+ - K-| / mean(K+, K-)` in ppm, from separate straight-line fits
    /// of the positive and the negative rates (IEEE Std 1431 style); `None` with fewer than two
    /// rates of a sign.
    pub asymmetry_raw_ppm: Option<f64>,
    pub asymmetry_stage2_ppm: Option<f64>,
}

/// One step of the session, for plots and reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepRow {
    pub axis: Axis,
    pub rate_dps: f64,
    pub count: u64,
    /// Mean raw output `[gx, gy, gz]`, deg/s.
    pub mean: [f64; 3],
    /// Standard deviation of the raw samples, deg/s.
    pub std: [f64; 3],
    /// Stage-1 output on the excited axis, deg/s.
    pub stage1_dps: f64,
    pub error_raw_dps: f64,
    pub error_stage1_dps: f64,
    pub error_stage2_dps: f64,
}

/// A correction judged on a session, e.g. one it was not fitted to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SessionMetrics {
    pub axes: AxisMap<AxisErrors>,
    pub steps: Vec<StepRow>,
}

/// What a stage-1 fit reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stage1Metrics {
    /// Condition number of the (column-scaled) least-squares design.
    pub condition_number: f64,
    pub steps_used: usize,
}

/// What the fit adds about one axis.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AxisFitMetrics {
    #[serde(flatten)]
    pub errors: AxisErrors,
    /// Predicted held-out stage-2 RMS, deg/s: what a second session at the same rates, with
    /// fresh noise, should show with these coefficients, estimated from this session alone
    /// (Mallows' C_p: the fit's residual sum of squares plus twice its parameters times the mean
    /// variance of a step mean; `docs/stage2.md`). The name is kept from the cross-validation it
    /// replaced.
    pub cv_rms_stage2_dps: Option<f64>,
    /// `M[a][a]`.
    pub scale_factor: f64,
    pub bias_dps: f64,
    /// `M[a][b]` for the other axes `b`: output `a`'s response to a true rate on `b`.
    pub cross_axis: BTreeMap<Axis, f64>,
    pub segments: usize,
    /// Largest jump of the corrected output at a breakpoint, deg/s (0 for continuous joins, up
    /// to rounding).
    pub max_jump_dps: f64,
    /// Whether `max_jump_dps` is within the noise of a step mean (`noise_floor_dps`).
    pub jumps_within_noise: bool,
    /// Every jump of the corrected output the curve keeps, where and how large.
    #[serde(default)]
    pub jumps: Vec<Jump>,
    /// Whether the corrected output rises with the input over the whole range.
    pub monotonic: bool,
}

/// A jump of the corrected output at a breakpoint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Jump {
    /// Where, deg/s of stage-1 output.
    pub at_dps: f64,
    /// The corrected output's rise across it, deg/s (negative: it falls).
    pub size_dps: f64,
    /// `|size_dps|` over the noise of a step mean (`noise_floor_dps`): below 1 a jump the data
    /// could not tell from none. `null` when the session shows no noise at all (a noise floor
    /// of 0: every sample of every step the same, as a logger of step means or a noise-free
    /// simulation writes), where the ratio has no finite value.
    pub size_over_noise: Option<f64>,
}

/// The figures a coefficient set carries about its own fit: small enough for a device to fetch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitMetrics {
    pub stage1: Stage1Metrics,
    pub axes: AxisMap<AxisFitMetrics>,
}

/// The detail of a fit that the coefficient set leaves out: per-step rows for plots, the stage-1
/// residuals and the segmentation candidates the criterion compared.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitDiagnostics {
    pub steps: Vec<StepRow>,
    /// Residual `mean - (bias + M * true)` per step, in the order of `steps`, deg/s.
    pub stage1_residuals_dps: Vec<[f64; 3]>,
    /// The information criterion of each number of segments tried (automatic mode).
    pub candidates: AxisMap<Vec<super::stage2::Candidate>>,
}
