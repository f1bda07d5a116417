//! Keeps this server's caches (the signed active sets, the token lookups) in step with what
//! other replicas, and the CLI, commit to the shared database: the store's change feed
//! ([`crate::store::changes`]) applied as it comes.

use crate::service::Service;
use crate::store::changes::Change;
use std::sync::Arc;
use tokio::sync::mpsc;

/// Applies `changes` to the caches until the feed ends (the task is aborted when the server
/// stops).
pub async fn run(mut changes: mpsc::Receiver<Change>, service: Arc<Service>) {
    let (cache, tokens) = (service.cache(), service.token_cache());
    while let Some(change) = changes.recv().await {
        match change {
            Change::Active { serial, generation } => cache.announce(&serial, generation),
            Change::Tokens => tokens.clear(),
            Change::Resync(generations) => {
                cache.resync(&generations, std::time::Instant::now());
                tokens.clear();
                tracing::info!(
                    devices = generations.len(),
                    "change feed listening; caches checked against the database"
                );
            }
            Change::Lost(reason) => tracing::warn!(
                reason,
                "change feed lost; reconnecting (cached sets are checked when it is back)"
            ),
        }
    }
}
