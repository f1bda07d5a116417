//! What a version's downloads hold: its JSON, its signed binary form, its raw session.

use super::{coefficient_set, no_version};
use crate::firmware::FirmwareSet;
use crate::http::ApiError;
use crate::http::types::version_json;
use crate::signing::Keypair;
use crate::store::{RawSession, Repository, Version};

async fn stored(repo: &dyn Repository, serial: &str, number: i64) -> Result<Version, ApiError> {
    repo.version(serial, number)
        .await?
        .ok_or_else(|| no_version(serial, number))
}

/// The version document with its coefficient set (as `GET .../versions/{version}` gives it).
pub async fn json(repo: &dyn Repository, serial: &str, number: i64) -> Result<Vec<u8>, ApiError> {
    Ok(version_json(&stored(repo, serial, number).await?))
}

/// The signed binary form (docs/firmware-format.md) of any version, active or not.
pub async fn signed_binary(
    repo: &dyn Repository,
    key: &Keypair,
    serial: &str,
    number: i64,
) -> Result<Vec<u8>, ApiError> {
    let v = stored(repo, serial, number).await?;
    let set = coefficient_set(&v)?;
    let n = u32::try_from(number)
        .map_err(|_| ApiError::BadRequest(format!("version {number} exceeds u32")))?;
    key.sign_binary(&FirmwareSet::from_set(serial, n, &set))
        .map_err(|e| ApiError::Internal(format!("binary form of {serial}: {e}")))
}

/// The stored session of the device (gzip bytes).
pub async fn raw_session(
    repo: &dyn Repository,
    serial: &str,
    id: i64,
) -> Result<RawSession, ApiError> {
    repo.raw_session(id)
        .await?
        .filter(|s| s.serial == serial)
        .ok_or_else(|| ApiError::NotFound(format!("device {serial:?} has no session {id}")))
}
