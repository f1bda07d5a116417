//! What a version's downloads hold: its JSON, its signed binary form, its raw session.

use super::no_version;
use crate::service::Service;
use crate::service::cache::signed_binary as signed_binary_of;
use crate::service::documents::VersionBody;
use crate::service::error::ServiceError;
use crate::service::sessions::RawBytes;
use crate::store::{Repository, Version};

async fn stored(repo: &dyn Repository, serial: &str, number: i64) -> Result<Version, ServiceError> {
    repo.version(serial, number)
        .await?
        .ok_or_else(|| no_version(serial, number))
}

/// The version document with its coefficient set (as `GET .../versions/{version}` gives it).
pub async fn json(service: &Service, serial: &str, number: i64) -> Result<Vec<u8>, ServiceError> {
    let repo = service.repository().as_ref();
    let v = stored(repo, serial, number).await?;
    serde_json::to_vec(&VersionBody::of(&v)?)
        .map_err(|e| ServiceError::internal("the version document", e))
}

/// The signed binary form (docs/firmware-format.md) of any version, active or not, signed with
/// the server's key where the device fetch signs ([`crate::service::cache::signed_binary`]).
pub async fn signed_binary(
    service: &Service,
    serial: &str,
    number: i64,
) -> Result<Vec<u8>, ServiceError> {
    let repo = service.repository().as_ref();
    let v = stored(repo, serial, number).await?;
    signed_binary_of(&v, service.signing_key())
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
