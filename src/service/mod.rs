//! The use cases, between the front ends (HTTP, CLI) and the engine and the store: one module
//! each. The service owns the repository, the fit pool, the body budget, the signer and the
//! signed-body cache; it alone keeps the cache in step with the database ([`Service::publish`]).
//!
//! Its inputs are domain values parsed once ([`values`]); its errors one enum
//! ([`ServiceError`]), which each front end maps once.

pub mod cache;
pub mod dashboard;
pub mod devices;
pub mod documents;
pub mod error;
pub mod fit;
pub mod fit_pool;
pub mod inflight;
pub mod limits;
pub mod metrics;
pub mod models;
pub mod qa;
pub mod rate_limit;
pub mod refit;
pub mod sessions;
pub mod signable;
pub mod signin;
pub mod tokens;
pub mod upload;
pub mod values;
pub mod versions;

pub use error::{ServiceError, ServiceResult};
pub use tokens::Caller;
pub use values::{FitParams, FitRequest, IdempotencyKey, Label, QaTime, Serial};

use crate::signing::Keypair;
use crate::store::{ActiveVersion, Repository};
use cache::{ActiveCache, CachedActive, Ticket};
use fit_pool::FitPool;
use inflight::{BodyBudget, UploadLimits};
use std::sync::Arc;

/// The application: what every front end calls.
pub struct Service {
    repo: Arc<dyn Repository>,
    cache: ActiveCache,
    /// Runs the CPU-bound ingest + fit jobs, a bounded number at once, each within the deadline.
    fit_pool: FitPool,
    /// The budget of body bytes being received or fitted at once.
    inflight: BodyBudget,
    /// The largest inflated session of a gzip body, bytes.
    inflated_limit: u64,
    /// Signs accepted coefficient sets, and nothing else: reached only through
    /// [`Service::sign`], which takes a [`signable::Accepted`] version.
    signing_key: Arc<Keypair>,
    /// Bearer-token lookups, cached briefly.
    tokens: tokens::TokenCache,
    /// Cache loads, one per device at a time ([`crate::turns`]).
    loads: crate::turns::Turns,
    /// Dashboard sign-in attempts, per address and per token ([`signin`]).
    signin_limits: signin::SignInLimits,
    /// An upload naming an unregistered model registers it ([`models`]); off by default.
    auto_register_models: bool,
}

impl Service {
    /// A service over `repo` with `fit_workers` fit workers and the bounds of `uploads` (the
    /// inflated-size limit in force for bodies of at most `body_limit` bytes).
    pub fn new(
        repo: Arc<dyn Repository>,
        signing_key: Arc<Keypair>,
        fit_workers: usize,
        uploads: &UploadLimits,
        body_limit: usize,
    ) -> Self {
        Service {
            repo,
            cache: ActiveCache::default(),
            fit_pool: FitPool::new(fit_workers, uploads.fit_deadline),
            inflight: BodyBudget::new(uploads.inflight_bytes, uploads.inflight_wait),
            inflated_limit: uploads.inflated_limit(body_limit),
            signing_key,
            tokens: tokens::TokenCache::new(tokens::TOKEN_CACHE_TTL),
            loads: crate::turns::Turns::default(),
            signin_limits: signin::SignInLimits::default(),
            auto_register_models: false,
        }
    }

    /// The token administration over the same repository.
    pub fn tokens(&self) -> tokens::Tokens<'_> {
        tokens::Tokens::new(self.repo.as_ref())
    }

    pub fn repository(&self) -> &Arc<dyn Repository> {
        &self.repo
    }

    pub fn fit_pool(&self) -> &FitPool {
        &self.fit_pool
    }

    pub fn inflight(&self) -> &BodyBudget {
        &self.inflight
    }

    /// The signed-body cache, for invalidations from outside the process (other replicas).
    /// The token lookups, for the change feed to clear ([`crate::store::changes`]).
    pub fn token_cache(&self) -> &tokens::TokenCache {
        &self.tokens
    }

    pub fn cache(&self) -> &ActiveCache {
        &self.cache
    }

    /// The one place the cache learns of a write: `active` is what `serial`'s devices fetch
    /// now, as committed by a write that started after `ticket` was taken. Called before the
    /// write is acknowledged: from its return on, no fetch is answered an older set
    /// ([`ActiveCache::publish`]). Rendered and cached (newest generation wins); a failure to
    /// render still announces the generation and leaves the set to the next fetch.
    fn publish(&self, active: &ActiveVersion, ticket: Ticket) {
        let serial = active.version.serial.as_str();
        match CachedActive::render(active, &self.signing_key) {
            Ok(entry) => {
                self.cache.publish(serial, entry, ticket);
            }
            Err(e) => {
                tracing::error!(error = %e, serial, "rendering the coefficient cache");
                self.cache.announce(serial, active.generation);
            }
        }
    }
}
