//! The device-fetch hot path: each device's active version rendered once (body and strong
//! ETag), kept in memory and replaced whenever a write changes it.

use crate::store::ActiveVersion;
use axum::http::HeaderValue;
use bytes::Bytes;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::sync::{Arc, RwLock};

pub struct CachedActive {
    pub generation: i64,
    pub version: i64,
    pub etag: HeaderValue,
    pub body: Bytes,
}

impl CachedActive {
    pub fn render(active: &ActiveVersion) -> Self {
        let body = super::types::version_json(&active.version);
        let digest = Sha256::digest(&body);
        let hex: String = digest[..12].iter().map(|b| format!("{b:02x}")).collect();
        let etag = format!("\"v{}-{hex}\"", active.version.version);
        CachedActive {
            generation: active.generation,
            version: active.version.version,
            etag: HeaderValue::from_str(&etag).unwrap_or(HeaderValue::from_static("\"0\"")),
            body: Bytes::from(body),
        }
    }
}

#[derive(Default)]
pub struct ActiveCache {
    map: RwLock<HashMap<String, Arc<CachedActive>>>,
}

impl ActiveCache {
    pub fn get(&self, serial: &str) -> Option<Arc<CachedActive>> {
        self.map.read().ok()?.get(serial).cloned()
    }

    /// Keeps the newer of the cached and the given entry (by generation), so racing writers and
    /// readers that loaded an older state cannot overwrite a newer one.
    pub fn put(&self, serial: &str, entry: CachedActive) -> Arc<CachedActive> {
        let entry = Arc::new(entry);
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
}
