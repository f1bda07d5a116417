//! The device-fetch hot path: each device's active version rendered once (JSON body with its
//! signature, signed binary form, and a strong ETag for each), kept in memory and replaced
//! whenever a write changes it.

use super::error::ApiError;
use super::types::{version_json, with_member};
use crate::calib::coefficients::CoefficientSet;
use crate::firmware::{self, FirmwareSet};
use crate::signing::{self, Keypair};
use crate::store::ActiveVersion;
use axum::http::HeaderValue;
use bytes::Bytes;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::sync::{Arc, RwLock};

/// One representation of the active set with its validator.
pub struct Rendered {
    pub etag: HeaderValue,
    pub body: Bytes,
}

pub struct CachedActive {
    pub generation: i64,
    pub version: i64,
    /// `application/json`: the version document with a `signature` member.
    pub json: Rendered,
    /// `application/octet-stream`: the signed binary form (docs/firmware-format.md).
    pub binary: Rendered,
}

fn etag(version: i64, body: &[u8], suffix: &str) -> HeaderValue {
    let digest = Sha256::digest(body);
    let hex = crate::hex::encode(&digest[..12]);
    let etag = format!("\"v{version}-{hex}{suffix}\"");
    HeaderValue::from_str(&etag).unwrap_or(HeaderValue::from_static("\"0\""))
}

impl CachedActive {
    /// Renders both representations, signing the canonical bytes of the set once: the binary
    /// form carries the signature at its end, the JSON form in its `signature` member.
    pub fn render(active: &ActiveVersion, key: &Keypair) -> Result<Self, ApiError> {
        let v = &active.version;
        let set: CoefficientSet = serde_json::from_str(&v.coefficients_json)
            .map_err(|e| ApiError::Internal(format!("stored coefficient set: {e}")))?;
        let number = u32::try_from(v.version)
            .map_err(|_| ApiError::Internal(format!("version {} exceeds u32", v.version)))?;
        let binary = key
            .sign_binary(&FirmwareSet::from_set(&v.serial, number, &set))
            .map_err(|e| ApiError::Internal(format!("binary form of {}: {e}", v.serial)))?;
        let (_, signature) = firmware::split_signature(&binary)
            .ok_or_else(|| ApiError::Internal("signed form too short".into()))?;
        let signature = format!(
            "{{\"algorithm\":\"{}\",\"canonical_form\":\"{}\",\"value\":\"{}\"}}",
            signing::ALGORITHM,
            firmware::canonical_form(),
            crate::hex::encode(signature)
        );
        let json = with_member(version_json(v), "signature", signature.as_bytes());
        Ok(CachedActive {
            generation: active.generation,
            version: v.version,
            json: Rendered {
                etag: etag(v.version, &json, ""),
                body: Bytes::from(json),
            },
            binary: Rendered {
                etag: etag(v.version, &binary, "-bin"),
                body: Bytes::from(binary),
            },
        })
    }
}

#[derive(Default)]
pub struct ActiveCache {
    map: RwLock<HashMap<String, Arc<CachedActive>>>,
    /// Per device, the newest generation another process is known to have made active
    /// ([`ActiveCache::invalidate`]): an entry older than it is stale, and is not put.
    floors: RwLock<HashMap<String, i64>>,
}

impl ActiveCache {
    pub fn get(&self, serial: &str) -> Option<Arc<CachedActive>> {
        self.map.read().ok()?.get(serial).cloned()
    }

    /// Keeps the newer of the cached and the given entry (by generation), so racing writers and
    /// readers that loaded an older state cannot overwrite a newer one.
    pub fn put(&self, serial: &str, entry: CachedActive) -> Arc<CachedActive> {
        let entry = Arc::new(entry);
        // Held while putting, so that an invalidation comes wholly before or after the put.
        let Ok(floors) = self.floors.read() else {
            return entry;
        };
        if floors.get(serial).is_some_and(|f| entry.generation < *f) {
            return entry;
        }
        let Ok(mut map) = self.map.write() else {
            return entry;
        };
        match map.get(serial) {
            Some(existing) if existing.generation >= entry.generation => existing.clone(),
            _ => {
                map.insert(serial.to_string(), entry.clone());
                entry
            }
        }
    }

    /// Another process made a version of `serial` active with `generation`: an older entry is
    /// dropped, and an older one loaded meanwhile (a fetch racing the change) will not be put.
    pub fn invalidate(&self, serial: &str, generation: i64) {
        let Ok(mut floors) = self.floors.write() else {
            return;
        };
        let floor = floors.entry(serial.to_string()).or_insert(generation);
        *floor = (*floor).max(generation);
        if let Ok(mut map) = self.map.write()
            && map.get(serial).is_some_and(|e| e.generation < generation)
        {
            map.remove(serial);
        }
    }
}
