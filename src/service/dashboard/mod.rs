//! What the dashboard's pages show, gathered from the repository into view structs. Pages call
//! these, never the repository; the JSON handlers that do the same thing (activation, the
//! station control chart) call the same functions.
//!
//! Every listing is bounded: [`RECENT_UPLOADS`], [`SEARCH_RESULTS`], [`CONTROL_POINTS`].

pub mod activation;
pub mod control;
pub mod device;
pub mod downloads;
pub mod fleet;
pub mod version;

use crate::calib::coefficients::CoefficientSet;
use crate::http::ApiError;
use crate::store::Version;

/// Uploads listed on the fleet page.
pub const RECENT_UPLOADS: i64 = 20;
/// Devices listed for a serial-number search.
pub const SEARCH_RESULTS: usize = 50;
/// The most recent points of a control chart (per station, and of the other stations).
pub const CONTROL_POINTS: i64 = 500;

/// The coefficient set of a stored version.
pub fn coefficient_set(v: &Version) -> Result<CoefficientSet, ApiError> {
    serde_json::from_str(&v.coefficients_json).map_err(|e| {
        ApiError::Internal(format!(
            "stored coefficient set of {} v{}: {e}",
            v.serial, v.version
        ))
    })
}

pub fn no_device(serial: &str) -> ApiError {
    ApiError::NotFound(format!("no device with serial number {serial:?}"))
}

pub fn no_version(serial: &str, version: i64) -> ApiError {
    ApiError::NotFound(format!("device {serial:?} has no version {version}"))
}
