//! The device-fetch hot path: each device's active version rendered once (JSON body with its
//! signature, signed binary form, and a strong ETag for each), kept in memory.
//!
//! The service keeps it in step with the database ([`super::Service::publish`] after every
//! write that changes what a device fetches). Its interface is small on purpose: [`get`],
//! [`put`] (newest generation wins), [`invalidate`] and [`invalidate_all`] (for changes made
//! elsewhere, such as another replica). A load that read the database before an invalidation
//! cannot put its older result back afterwards ([`Ticket`]).
//!
//! [`get`]: ActiveCache::get
//! [`put`]: ActiveCache::put
//! [`invalidate`]: ActiveCache::invalidate
//! [`invalidate_all`]: ActiveCache::invalidate_all

use super::documents::{SignatureDoc, SignedVersionBody, VersionBody};
use super::error::ServiceError;
use super::signable::{Accepted, signed_binary};
use crate::firmware;
use crate::signing::{self, Keypair};
use crate::store::ActiveVersion;
use axum::http::HeaderValue;
use bytes::Bytes;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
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
    /// Only an accepted version is rendered ([`Accepted`]): a rejected one, which the store
    /// never makes active, is refused as corrupt data rather than signed.
    pub fn render(active: &ActiveVersion, key: &Keypair) -> Result<Self, ServiceError> {
        let v = &active.version;
        let accepted = Accepted::of(v).map_err(|rejected| rejected.as_corrupt())?;
        let binary = signed_binary(accepted, key)?;
        let (_, signature) = firmware::split_signature(&binary).ok_or_else(|| {
            ServiceError::internal("the signed binary form", "it is shorter than a signature")
        })?;
        let body = SignedVersionBody {
            version: VersionBody::of(v)?,
            signature: SignatureDoc {
                algorithm: signing::ALGORITHM.to_string(),
                canonical_form: firmware::canonical_form().to_string(),
                value: crate::hex::encode(signature),
            },
        };
        let json = serde_json::to_vec(&body)
            .map_err(|e| ServiceError::internal("the signed version document", e))?;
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

/// Taken before a load from the database; a put with it is refused if an invalidation of the
/// same device (or of all) came in between: the load may have read what it said is stale.
#[derive(Clone, Copy, Debug)]
pub struct Ticket {
    all: u64,
    device: u64,
}

/// Devices whose invalidations are counted one by one; past it the counts are dropped and every
/// ticket then taken refused once (bounds memory when a feed announces every device).
const COUNTED_DEVICES: usize = 100_000;

#[derive(Default)]
struct Entries {
    map: HashMap<String, Arc<CachedActive>>,
    /// Per device, how many invalidations it has had. Per device, so that the stream of other
    /// devices' changes (another replica's uploads, through the feed) does not refuse this
    /// device's puts and turn its fetches into database reads.
    invalidations: HashMap<String, u64>,
}

impl Entries {
    fn bump(&mut self, serial: &str, all: &AtomicU64) {
        if self.invalidations.len() >= COUNTED_DEVICES {
            self.invalidations.clear();
            all.fetch_add(1, Ordering::AcqRel);
        }
        *self.invalidations.entry(serial.to_string()).or_insert(0) += 1;
    }
}

#[derive(Default)]
pub struct ActiveCache {
    entries: RwLock<Entries>,
    /// Counts invalidations of everything.
    epoch: AtomicU64,
}

impl ActiveCache {
    pub fn get(&self, serial: &str) -> Option<Arc<CachedActive>> {
        self.entries.read().ok()?.map.get(serial).cloned()
    }

    /// To take before reading the database for a [`ActiveCache::put`] of `serial`.
    pub fn ticket(&self, serial: &str) -> Ticket {
        let device = self
            .entries
            .read()
            .map(|e| e.invalidations.get(serial).copied().unwrap_or(0))
            .unwrap_or(u64::MAX);
        Ticket {
            all: self.epoch.load(Ordering::Acquire),
            device,
        }
    }

    /// Keeps the newer of the cached and the given entry (by generation), so racing writers and
    /// readers that loaded an older state cannot overwrite a newer one; keeps nothing when an
    /// invalidation of `serial` came after `ticket` was taken. Returns the entry to serve.
    pub fn put(&self, serial: &str, entry: CachedActive, ticket: Ticket) -> Arc<CachedActive> {
        let entry = Arc::new(entry);
        let Ok(mut entries) = self.entries.write() else {
            return entry;
        };
        // Under the write lock, which the invalidations take too: none is half done.
        let stale = self.epoch.load(Ordering::Acquire) != ticket.all
            || entries.invalidations.get(serial).copied().unwrap_or(0) != ticket.device;
        if stale {
            // Not kept; but an older entry must not outlive it either (`entry` may be what a
            // write has just committed: the old set must not be served after it was
            // acknowledged).
            if entries
                .map
                .get(serial)
                .is_some_and(|held| held.generation < entry.generation)
            {
                entries.map.remove(serial);
            }
            return entry;
        }
        match entries.map.get(serial) {
            Some(existing) if existing.generation >= entry.generation => existing.clone(),
            _ => {
                entries.map.insert(serial.to_string(), entry.clone());
                entry
            }
        }
    }

    /// Forgets `serial`'s entry: the next fetch reads the database.
    pub fn invalidate(&self, serial: &str) {
        if let Ok(mut entries) = self.entries.write() {
            entries.bump(serial, &self.epoch);
            entries.map.remove(serial);
        }
    }

    /// Another process made generation `generation` of `serial` active
    /// ([`crate::store::changes`]): an older entry is dropped and loads begun before are not
    /// kept; an entry as new or newer (this server's own write coming back through the feed)
    /// stays.
    pub fn invalidate_before(&self, serial: &str, generation: i64) {
        if let Ok(mut entries) = self.entries.write() {
            if entries
                .map
                .get(serial)
                .is_some_and(|e| e.generation >= generation)
            {
                return;
            }
            entries.bump(serial, &self.epoch);
            entries.map.remove(serial);
        }
    }

    /// After a (re)connection of the change feed, every device's active generation as the
    /// database has it: older entries are dropped, current ones kept, and every load begun
    /// before is refused (the feed may have missed any device's change).
    pub fn resync(&self, generations: &[(String, i64)]) {
        if let Ok(mut entries) = self.entries.write() {
            self.epoch.fetch_add(1, Ordering::AcqRel);
            for (serial, generation) in generations {
                if entries
                    .map
                    .get(serial)
                    .is_some_and(|e| e.generation < *generation)
                {
                    entries.map.remove(serial);
                }
            }
        }
    }

    /// Forgets every entry (e.g. after losing track of changes made elsewhere).
    pub fn invalidate_all(&self) {
        if let Ok(mut entries) = self.entries.write() {
            self.epoch.fetch_add(1, Ordering::AcqRel);
            entries.map.clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(generation: i64) -> CachedActive {
        let rendered = || Rendered {
            etag: HeaderValue::from_static("\"e\""),
            body: Bytes::new(),
        };
        CachedActive {
            generation,
            version: generation,
            json: rendered(),
            binary: rendered(),
        }
    }

    #[test]
    fn the_newest_generation_wins_and_a_load_from_before_an_invalidation_is_not_kept() {
        let cache = ActiveCache::default();
        cache.put("A", entry(2), cache.ticket("A"));
        // An older state loaded by a slower reader does not replace the newer one.
        assert_eq!(cache.put("A", entry(1), cache.ticket("A")).generation, 2);
        assert_eq!(cache.get("A").unwrap().generation, 2);
        // A load that began before an invalidation is served to its caller, not cached.
        let before = cache.ticket("A");
        cache.invalidate("A");
        assert!(cache.get("A").is_none());
        assert_eq!(cache.put("A", entry(3), before).generation, 3);
        assert!(cache.get("A").is_none());
        cache.put("A", entry(3), cache.ticket("A"));
        cache.put("B", entry(1), cache.ticket("B"));
        assert_eq!(cache.get("A").unwrap().generation, 3);
        cache.invalidate_all();
        assert!(cache.get("A").is_none() && cache.get("B").is_none());
    }

    #[test]
    fn a_refused_put_still_drops_the_older_set_it_replaces() {
        let cache = ActiveCache::default();
        cache.put("A", entry(2), cache.ticket("A"));
        let ticket = cache.ticket("A");
        // The feed reconnects and finds A at 2 (read before this server's write of 3 committed):
        // every load begun before is refused, 2 is current and kept.
        cache.resync(&[("A".to_string(), 2)]);
        assert_eq!(cache.get("A").unwrap().generation, 2);
        // The write's publish of 3 is refused, and 2 is not served after 3 was committed.
        assert_eq!(cache.put("A", entry(3), ticket).generation, 3);
        assert!(cache.get("A").is_none());
    }

    #[test]
    fn another_devices_invalidation_does_not_refuse_a_put() {
        let cache = ActiveCache::default();
        let ticket = cache.ticket("A");
        cache.invalidate_before("B", 4);
        cache.invalidate("C");
        cache.put("A", entry(1), ticket);
        assert_eq!(cache.get("A").unwrap().generation, 1);
    }

    #[test]
    fn a_change_from_elsewhere_drops_older_entries_and_keeps_current_ones() {
        let cache = ActiveCache::default();
        cache.put("A", entry(5), cache.ticket("A"));
        cache.put("B", entry(3), cache.ticket("B"));
        let racing = cache.ticket("A");
        cache.invalidate_before("A", 6);
        cache.invalidate_before("B", 3);
        assert!(cache.get("A").is_none(), "an older set is dropped");
        assert_eq!(
            cache.get("B").unwrap().generation,
            3,
            "a current set is kept"
        );
        // A fetch that read generation 5 before hearing of 6 does not cache it...
        cache.put("A", entry(5), racing);
        assert!(cache.get("A").is_none());
        // ... the current one is cached, and this server's own write coming back through the
        // feed keeps it.
        cache.put("A", entry(6), cache.ticket("A"));
        cache.invalidate_before("A", 6);
        assert_eq!(cache.get("A").unwrap().generation, 6);
    }
}
