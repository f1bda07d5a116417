use thiserror::Error;

/// Why a device or session plan cannot be simulated.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum SimulatorError {
    #[error("{name} must be {requirement}, got {value}")]
    Parameter {
        name: String,
        requirement: &'static str,
        value: f64,
    },
    #[error("a piecewise-linear curve needs at least 2 knots, got {0}")]
    TooFewKnots(usize),
    #[error(
        "curve knots must be finite, with strictly increasing rates; knot {index} is ({rate_dps}, {error_dps})"
    )]
    BadKnot {
        index: usize,
        rate_dps: f64,
        error_dps: f64,
    },
    #[error("3 axes x {rates} rates x {samples_per_step} samples a step overflows a sample count")]
    TooManySamples {
        rates: usize,
        samples_per_step: usize,
    },
}

/// Checks `value` against `ok`, naming the parameter in the error.
pub(super) fn check(
    name: impl FnOnce() -> String,
    value: f64,
    requirement: &'static str,
    ok: impl FnOnce(f64) -> bool,
) -> Result<(), SimulatorError> {
    if ok(value) {
        Ok(())
    } else {
        Err(SimulatorError::Parameter {
            name: name(),
            requirement,
            value,
        })
    }
}
