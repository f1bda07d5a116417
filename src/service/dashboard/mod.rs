//! What the dashboard's pages show, gathered from the repository into view structs. Pages call
//! these, never the repository; the JSON handler of the station control chart calls the same
//! function, and the dashboard's Activate button the same [`Service::activate`] as the API.
//!
//! Every listing is bounded: [`RECENT_UPLOADS`], [`SEARCH_RESULTS`], [`CONTROL_POINTS`].

pub mod control;
pub mod device;
pub mod downloads;
pub mod fleet;
pub mod version;

use crate::calib::coefficients::CoefficientSet;
use crate::service::error::ServiceError;
use crate::store::Version;

/// Uploads listed on the fleet page.
pub const RECENT_UPLOADS: i64 = 20;
/// Devices listed for a serial-number search.
pub const SEARCH_RESULTS: usize = 50;
/// The most recent points of a control chart (per station, and of the other stations).
pub const CONTROL_POINTS: i64 = 200;
/// The most recent versions of a period whose worst stage-2 RMS the fleet page's histogram
/// draws (read by the database from an index; 8 bytes each in memory). The yield counts every
/// version of the period.
pub const FLEET_DISTRIBUTION_ROWS: i64 = 100_000;

/// The coefficient set of a stored version.
pub fn coefficient_set(v: &Version) -> Result<CoefficientSet, ServiceError> {
    crate::service::signable::stored_set(v)
}

pub fn no_device(serial: &str) -> ServiceError {
    ServiceError::NotFound(format!("no device with serial number {serial:?}"))
}

pub fn no_version(serial: &str, version: i64) -> ServiceError {
    ServiceError::NotFound(format!("device {serial:?} has no version {version}"))
}
