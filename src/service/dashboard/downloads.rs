//! What a version's downloads hold: its JSON (never signed), its binary form (signed only if
//! the version passed its limits; a rejected one's with the signature zeroed), its raw session.

use super::no_version;
use crate::service::Service;
use crate::service::documents::VersionBody;
use crate::service::error::ServiceError;
use crate::service::sessions::RawBytes;
use crate::service::signable::{Accepted, unsigned_binary};
use crate::store::{Repository, Version};

async fn stored(repo: &dyn Repository, serial: &str, number: i64) -> Result<Version, ServiceError> {
    repo.version(serial, number)
        .await?
        .ok_or_else(|| no_version(serial, number))
}

/// A version's download: its bytes, and whether it passed its limits (and so, for the binary
/// form, is signed). Rejected downloads say so in their file names.
pub struct VersionFile {
    pub bytes: Vec<u8>,
    pub rejected: bool,
}

/// The version document with its coefficient set (as `GET .../versions/{version}` gives it):
/// not signed, whatever its status (no `signature` member).
pub async fn json(
    service: &Service,
    serial: &str,
    number: i64,
) -> Result<VersionFile, ServiceError> {
    let repo = service.repository().as_ref();
    let v = stored(repo, serial, number).await?;
    let bytes = serde_json::to_vec(&VersionBody::of(&v)?)
        .map_err(|e| ServiceError::internal("the version document", e))?;
    Ok(VersionFile {
        bytes,
        rejected: v.rejected_reasons.is_some(),
    })
}

/// The binary form (docs/firmware-format.md) of a version: signed with the server's key where
/// the device fetch signs ([`Service::sign`]) when it passed its limits, active or not; with the
/// signature all zeros, which no device accepts, when it was rejected.
pub async fn binary(
    service: &Service,
    serial: &str,
    number: i64,
) -> Result<VersionFile, ServiceError> {
    let repo = service.repository().as_ref();
    let v = stored(repo, serial, number).await?;
    match Accepted::of(&v) {
        Ok(accepted) => Ok(VersionFile {
            bytes: service.sign(accepted)?,
            rejected: false,
        }),
        Err(rejected) => Ok(VersionFile {
            bytes: unsigned_binary(rejected.0)?,
            rejected: true,
        }),
    }
}

/// The session of the device as uploaded (the client's gzip or zstd as sent, else the exact
/// bytes), by the same use case as `GET /sessions/{id}/raw`: a file download takes either coding.
pub async fn raw_session(
    service: &Service,
    serial: &str,
    id: i64,
) -> Result<RawBytes, ServiceError> {
    let of_device = service
        .session(id)
        .await
        .ok()
        .filter(|s| s.serial == serial);
    if of_device.is_none() {
        return Err(ServiceError::NotFound(format!(
            "device {serial:?} has no session {id}"
        )));
    }
    service.raw_session(id, |_| true).await
}
