use super::axis::Axis;
use super::budget::OutOfBudget;

/// Why a session could not be fitted, or a coefficient set could not be used.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FitError {
    #[error("axis {axis} has {found} distinct rates {detail}; the fit needs at least {needed}")]
    TooFewRates {
        axis: Axis,
        found: usize,
        needed: usize,
        /// Where the steps went, e.g. "within the linear range of 100 deg/s".
        detail: String,
    },
    #[error(
        "the stage-1 design is rank-deficient (condition number {condition_number:.3e}): the steps do not determine bias and matrix"
    )]
    RankDeficient { condition_number: f64 },
    #[error("the scale/misalignment matrix is singular: it cannot be inverted")]
    SingularMatrix,
    #[error("invalid fit settings: {0}")]
    InvalidSettings(String),
    #[error("axis {axis}: {message}")]
    Segmentation { axis: Axis, message: String },
    /// The fit stopped at its deadline or was cancelled (a server's bound, not the data's fault).
    #[error(transparent)]
    OutOfBudget(#[from] OutOfBudget),
    #[error(
        "step on axis {axis} at {rate_dps} deg/s has {count} sample(s); the fit needs at least 2 a step, to estimate its noise"
    )]
    TooFewSamples {
        axis: Axis,
        rate_dps: f64,
        count: u64,
    },
    /// The fit produced a set that its own readers would refuse (a NaN or an infinity, which JSON
    /// cannot carry): a defect of the fit, reported rather than stored.
    #[error("the fit produced a coefficient set that cannot be stored: {0}")]
    Unrepresentable(CoefficientError),
    #[error("step on axis {axis} at {rate_dps} deg/s has a non-finite value in {field}")]
    NonFiniteStep {
        axis: Axis,
        rate_dps: f64,
        field: &'static str,
    },
}

/// Why a coefficient set is not usable, naming the offending field.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("invalid coefficient set: {field}: {message}")]
pub struct CoefficientError {
    pub field: String,
    pub message: String,
}
