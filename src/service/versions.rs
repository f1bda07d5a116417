//! Coefficient-set versions: the active one as devices fetch it (from the signed-body cache),
//! every version of a device, one version, and activation (roll back or forward).

use super::cache::CachedActive;
use super::devices::unknown;
use super::error::{ServiceError, ServiceResult};
use super::values::Serial;
use super::{Caller, Service};
use crate::store::{ActiveVersion, Version};
use std::sync::Arc;

pub fn no_version(serial: &Serial, version: i64) -> ServiceError {
    ServiceError::NotFound(format!(
        "device {:?} has no version {version}",
        serial.as_str()
    ))
}

/// How long a fetch that missed the cache waits for another fetch's load of the same device:
/// longer than a load takes when the database answers (a connection within the pool's 2 s
/// acquire timeout, then one indexed row).
pub const CACHE_LOAD_WAIT: std::time::Duration = std::time::Duration::from_secs(5);

impl Service {
    /// The active set of `serial`, rendered and signed: from the cache, else loaded and cached.
    pub async fn active_set(&self, serial: &Serial) -> ServiceResult<Arc<CachedActive>> {
        if let Some(entry) = self.cache.get(serial.as_str()) {
            return Ok(entry);
        }
        // One load of a device at a time: the fetchers that missed with this one find its
        // result in the cache when their turn comes.
        let _turn = self
            .loads
            .turn(serial.as_str(), CACHE_LOAD_WAIT)
            .await
            .map_err(|_| ServiceError::Busy {
                detail: format!(
                    "the active set of {} was being read from the database for over {} s",
                    serial.as_str(),
                    CACHE_LOAD_WAIT.as_secs()
                ),
                retry_after_s: 2,
            })?;
        if let Some(entry) = self.cache.get(serial.as_str()) {
            return Ok(entry);
        }
        let ticket = self.cache.ticket();
        let active = self
            .repo
            .active_version(serial.as_str())
            .await?
            .ok_or_else(|| unknown(serial))?;
        let entry = CachedActive::render(&active, &self.signing_key)?;
        Ok(self.cache.put(serial.as_str(), entry, ticket))
    }

    /// Every version of `serial`, oldest first; an unknown device is `NotFound`.
    pub async fn versions(&self, serial: &Serial) -> ServiceResult<Vec<Version>> {
        let versions = self.repo.versions(serial.as_str()).await?;
        if versions.is_empty() && self.repo.device(serial.as_str()).await?.is_none() {
            return Err(unknown(serial));
        }
        Ok(versions)
    }

    pub async fn version(&self, serial: &Serial, version: i64) -> ServiceResult<Version> {
        self.repo
            .version(serial.as_str(), version)
            .await?
            .ok_or_else(|| no_version(serial, version))
    }

    /// Makes `version` the active one (audited) and publishes it.
    pub async fn activate(
        &self,
        caller: &Caller,
        serial: &Serial,
        version: i64,
    ) -> ServiceResult<ActiveVersion> {
        let ticket = self.cache.ticket();
        let active = self
            .repo
            .activate(serial.as_str(), version, &caller.name)
            .await?
            .ok_or_else(|| no_version(serial, version))?;
        self.publish(&active, ticket);
        Ok(active)
    }
}
