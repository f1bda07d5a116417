//! Activation (roll back or forward): the one use case behind `POST .../activate` and the
//! dashboard's Activate button.

use super::no_version;
use crate::http::ApiError;
use crate::http::cache::{ActiveCache, CachedActive};
use crate::signing::Keypair;
use crate::store::{ActiveVersion, Repository};

/// Makes `version` the active one of `serial` (audited as `actor`) and puts the newly active set
/// in the device-fetch cache, so the next fetch serves it.
pub async fn activate(
    repo: &dyn Repository,
    cache: &ActiveCache,
    key: &Keypair,
    serial: &str,
    version: i64,
    actor: &str,
) -> Result<ActiveVersion, ApiError> {
    let active = repo
        .activate(serial, version, actor)
        .await?
        .ok_or_else(|| no_version(serial, version))?;
    cache.put(serial, CachedActive::render(&active, key)?);
    Ok(active)
}
