//! The options of a fit. They are stored in every coefficient set, so a set says how it was made.

use super::axis_map::AxisMap;
use serde::{Deserialize, Serialize};

/// How stage 2 chooses its segments on each axis.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Segmentation {
    /// Optimal breakpoints by dynamic programming, their number chosen by an information
    /// criterion on the measured noise of the step means.
    #[default]
    Auto,
    /// Fixed ranges per axis, as in the paper's Table 2; an axis without ranges is segmented
    /// automatically. The union of the range ends is the set of breakpoints; the intervals between
    /// them (including any gap the ranges leave, such as [-50, 60] in Table 2) are segments too.
    Manual(AxisMap<Option<Vec<[f64; 2]>>>),
}

/// How neighbouring stage-2 segments meet.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Joins {
    /// One continuous piecewise-linear curve: the corrected output cannot jump at a breakpoint.
    Continuous,
    /// Each segment its own line fitted to the steps inside it, as the paper does. The corrected
    /// output may jump at breakpoints; the fit reports by how much.
    Independent,
    /// A continuous curve that jumps only where a jump pays for its parameter by the
    /// information criterion, e.g. at the ends of a range a correction table leaves out or at
    /// the zero-rate step of a dead zone; or a smooth polynomial curve where that needs fewer
    /// parameters. The most accurate on held-out sessions of every device class measured
    /// (`docs/stage2.md`), hence the default.
    #[default]
    Mixed,
    /// L1 trend filtering: one continuous curve whose kinks are shrunk rather than selected
    /// (the penalty on the slope changes chosen by Mallows' `C_p`, then relaxed on the kinks
    /// that are large against the noise). Suited to many weak kinks at a coarse spacing.
    Trend,
    /// Mixed joins, except that where mixed chooses the piecewise curve (not the smooth one)
    /// the trend-filtered curve replaces it when its `C_p` is lower. Better than mixed on the
    /// worst axes of the Table 2 classes, equal elsewhere (`docs/stage2.md`).
    MixedTrend,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FitSettings {
    /// Fit stage 1 only on steps with |rate| <= this value (deg/s), as the paper's procedure does.
    /// `None`: all steps.
    pub linear_range_dps: Option<f64>,
    pub segmentation: Segmentation,
    pub joins: Joins,
    /// Fewest steps in an automatically chosen segment.
    pub min_steps_per_segment: usize,
    /// Most segments per axis in automatic mode; `None`: as many as the data and the criterion allow.
    pub max_segments: Option<usize>,
}

impl Default for FitSettings {
    fn default() -> Self {
        FitSettings {
            linear_range_dps: None,
            segmentation: Segmentation::Auto,
            joins: Joins::Mixed,
            min_steps_per_segment: 3,
            max_segments: None,
        }
    }
}
