//! The device-fetch hot path: each device's active version rendered once (JSON body with its
//! signature, signed binary form, and a strong ETag for each), kept in memory.
//!
//! The service keeps it in step with the database ([`super::Service::publish`] after every
//! write that changes what a device fetches), and the change feed with what other processes
//! commit (`server::cache_sync`). What it promises, and why each rule is there:
//!
//! - **Read your writes.** Once a write's [`ActiveCache::publish`] (or [`ActiveCache::announce`])
//!   has returned, which is before its 201 goes out, no [`ActiveCache::get`] returns an older
//!   generation of that device. Per device the cache keeps the newest generation announced to
//!   it (its *floor*: by a write, a feed notice, a resync), every entry it holds is at least that
//!   new, and a put of anything older is refused, whether or not the newer set itself was kept
//!   (issue 18: a write whose own put was refused, with the cache empty, let a fetcher's older
//!   load in after its 201).
//! - **Loads that may have missed something are not kept.** A [`Ticket`] is taken before a
//!   load reads the database; a put with it is refused after any event that may have hidden a
//!   change from the floors: a resync of the feed, the loss of the feed, an invalidation, or the
//!   floors being dropped at their bound ([`COUNTED_DEVICES`]). Refusing is always safe: the
//!   caller still gets what it read, and the next fetch reads the database again.
//! - **Nothing is answered from a feed that may be behind.** A cache that follows a change feed
//!   ([`ActiveCache::follow_feed`]) answers only while the feed has vouched, within its bound,
//!   that every change committed before is applied ([`ActiveCache::trust_until`]); after the
//!   feed's loss and until its resync, and whenever that vouching is overdue, `get` answers
//!   nothing and puts are not kept: every fetch reads the database.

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
use std::sync::{Arc, RwLock};
use std::time::Instant;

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

/// Taken before a load from the database; a put with it is refused if, since, anything came
/// that may have hidden a newer generation from the cache (see the module's rules).
#[derive(Clone, Copy, Debug)]
pub struct Ticket {
    epoch: u64,
}

/// Devices whose floors are kept one by one; past it the floors are dropped all at once and
/// every ticket taken before refused once (bounds memory when a feed announces every device:
/// every load begun after the drop reads a database that has every dropped generation).
const COUNTED_DEVICES: usize = 100_000;

/// Whether the entries may be answered.
#[derive(Clone, Copy, Debug)]
enum Trust {
    /// No change feed: this process is the only writer (SQLite), and its writes publish here.
    Own,
    /// Following a change feed that has vouched for every change committed before a time: the
    /// entries may be answered until this instant.
    Until(Instant),
    /// Following a change feed that is not (yet, or any longer) listening.
    Lost,
}

struct Entries {
    map: HashMap<String, Arc<CachedActive>>,
    /// Per device, the newest generation announced: every entry in `map` is at least as new,
    /// and a put of an older one is refused. Per device, so that the stream of other devices'
    /// changes (another replica's uploads, through the feed) does not refuse this device's puts
    /// and turn its fetches into database reads.
    floors: HashMap<String, i64>,
    /// Counts the events that refuse every ticket taken before.
    epoch: u64,
    trust: Trust,
    /// [`COUNTED_DEVICES`], or smaller in tests.
    counted_devices: usize,
}

impl Entries {
    fn answers(&self, now: Instant) -> bool {
        match self.trust {
            Trust::Own => true,
            Trust::Until(until) => now < until,
            Trust::Lost => false,
        }
    }

    /// Generation `generation` of `serial` is committed: older entries go, older puts are
    /// refused from now on.
    fn raise_floor(&mut self, serial: &str, generation: i64) {
        match self.floors.get_mut(serial) {
            Some(floor) => *floor = (*floor).max(generation),
            None => {
                if self.floors.len() >= self.counted_devices {
                    self.floors.clear();
                    self.epoch += 1;
                }
                self.floors.insert(serial.to_string(), generation);
            }
        }
        self.drop_older(serial, generation);
    }

    fn drop_older(&mut self, serial: &str, generation: i64) {
        if self
            .map
            .get(serial)
            .is_some_and(|held| held.generation < generation)
        {
            self.map.remove(serial);
        }
    }
}

pub struct ActiveCache {
    entries: RwLock<Entries>,
}

impl Default for ActiveCache {
    /// A cache without a change feed: what this process publishes is all there is.
    fn default() -> Self {
        ActiveCache::with_trust(Trust::Own, COUNTED_DEVICES)
    }
}

impl ActiveCache {
    fn with_trust(trust: Trust, counted_devices: usize) -> Self {
        ActiveCache {
            entries: RwLock::new(Entries {
                map: HashMap::new(),
                floors: HashMap::new(),
                epoch: 0,
                trust,
                counted_devices,
            }),
        }
    }

    /// From now on other processes write too, and a change feed tells of it: nothing is
    /// answered until its first [`ActiveCache::resync`].
    pub fn follow_feed(&self) {
        if let Ok(mut entries) = self.entries.write() {
            entries.trust = Trust::Lost;
            entries.epoch += 1;
        }
    }

    /// The cached set of `serial`, if there is one and the cache may answer now.
    pub fn get(&self, serial: &str) -> Option<Arc<CachedActive>> {
        self.get_at(serial, Instant::now())
    }

    fn get_at(&self, serial: &str, now: Instant) -> Option<Arc<CachedActive>> {
        let entries = self.entries.read().ok()?;
        if !entries.answers(now) {
            super::metrics::record_cache_unvouched();
            return None;
        }
        entries.map.get(serial).cloned()
    }

    /// To take before reading the database for a [`ActiveCache::put`] or before a write that
    /// will [`ActiveCache::publish`].
    pub fn ticket(&self) -> Ticket {
        // A poisoned lock keeps nothing anyway (see `put`).
        let epoch = self.entries.read().map(|e| e.epoch).unwrap_or(u64::MAX);
        Ticket { epoch }
    }

    /// What a load read from the database, which began after `ticket` was taken: kept unless
    /// the cache cannot answer now, an event refused the ticket, or a newer generation was
    /// announced; a newer cached entry wins. Returns the entry to serve.
    pub fn put(&self, serial: &str, entry: CachedActive, ticket: Ticket) -> Arc<CachedActive> {
        self.put_at(serial, Arc::new(entry), ticket, Instant::now())
    }

    fn put_at(
        &self,
        serial: &str,
        entry: Arc<CachedActive>,
        ticket: Ticket,
        now: Instant,
    ) -> Arc<CachedActive> {
        let Ok(mut entries) = self.entries.write() else {
            return entry;
        };
        let refused = entries.epoch != ticket.epoch
            || !entries.answers(now)
            || entries
                .floors
                .get(serial)
                .is_some_and(|floor| *floor > entry.generation);
        if refused {
            // Not kept; but `entry` is committed, so an older entry is stale either way.
            entries.drop_older(serial, entry.generation);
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

    /// A write committed `entry`, after `ticket` was taken: announced (no older generation of
    /// `serial` is answered after this returns), then kept as [`ActiveCache::put`] keeps it.
    pub fn publish(&self, serial: &str, entry: CachedActive, ticket: Ticket) -> Arc<CachedActive> {
        self.publish_at(serial, Arc::new(entry), ticket, Instant::now())
    }

    fn publish_at(
        &self,
        serial: &str,
        entry: Arc<CachedActive>,
        ticket: Ticket,
        now: Instant,
    ) -> Arc<CachedActive> {
        self.announce(serial, entry.generation);
        self.put_at(serial, entry, ticket, now)
    }

    /// Generation `generation` of `serial` is committed (a write of this process that could
    /// not render its set, or a notice of the change feed): an older entry is dropped and no
    /// older put is kept from now on; an entry as new or newer (this server's own write coming
    /// back through the feed) stays.
    pub fn announce(&self, serial: &str, generation: i64) {
        if let Ok(mut entries) = self.entries.write() {
            entries.raise_floor(serial, generation);
        }
    }

    /// Forgets `serial`'s entry, and refuses every load begun before: the next fetch reads the
    /// database.
    pub fn invalidate(&self, serial: &str) {
        if let Ok(mut entries) = self.entries.write() {
            entries.epoch += 1;
            entries.map.remove(serial);
        }
    }

    /// Forgets every entry, and refuses every load begun before.
    pub fn invalidate_all(&self) {
        if let Ok(mut entries) = self.entries.write() {
            entries.epoch += 1;
            entries.map.clear();
        }
    }

    /// The change feed listens (again), and `generations` is every device's active generation
    /// as the database had it once it listened: older entries are dropped, current ones kept,
    /// every load begun before is refused (the feed may have missed any device's change), and
    /// the cache answers again until `trusted_until`.
    pub fn resync(&self, generations: &[(String, i64)], trusted_until: Instant) {
        if let Ok(mut entries) = self.entries.write() {
            entries.epoch += 1;
            for (serial, generation) in generations {
                if let Some(floor) = entries.floors.get_mut(serial) {
                    *floor = (*floor).max(*generation);
                }
                entries.drop_older(serial, *generation);
            }
            if !matches!(entries.trust, Trust::Own) {
                entries.trust = Trust::Until(trusted_until);
            }
        }
    }

    /// The change feed has applied every change committed up to a time: the cache may answer
    /// until `until` (that time plus the feed's bound). Ignored while the feed is lost: only a
    /// resync makes the cache answer again.
    pub fn trust_until(&self, until: Instant) {
        if let Ok(mut entries) = self.entries.write()
            && let Trust::Until(current) = entries.trust
        {
            entries.trust = Trust::Until(current.max(until));
        }
    }

    /// The change feed stopped listening: changes are missed from now on, so nothing is answered
    /// from the cache, nor kept in it, until the next [`ActiveCache::resync`].
    pub fn lost(&self) {
        if let Ok(mut entries) = self.entries.write()
            && !matches!(entries.trust, Trust::Own)
        {
            entries.trust = Trust::Lost;
            entries.epoch += 1;
        }
    }
}

#[cfg(test)]
mod model;
#[cfg(test)]
mod tests;
