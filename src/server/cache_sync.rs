//! Keeps this server's caches (the signed active sets, the token lookups) in step with what
//! other replicas, and the CLI, commit to the shared database: the store's change feed
//! ([`crate::store::changes`]) applied as it comes, in the order it comes (commit order).

use crate::service::{Service, metrics};
use crate::store::changes::{BOUND, Change};
use std::sync::Arc;
use tokio::sync::mpsc;

/// Applies `changes` to the caches until the feed ends (the task is aborted when the server
/// stops). The signed-set cache follows the feed (the server told it so before serving): it
/// answers nothing before the first resync, nothing once the feed is lost, and nothing when the
/// feed has not vouched for the last [`BOUND`] (see [`crate::service::cache`]).
pub async fn run(mut changes: mpsc::Receiver<Change>, service: Arc<Service>) {
    let (cache, tokens) = (service.cache(), service.token_cache());
    while let Some(change) = changes.recv().await {
        match change {
            Change::Active { serial, generation } => cache.announce(&serial, generation),
            Change::Tokens => tokens.clear(),
            Change::Resync { generations, as_of } => {
                cache.resync(&generations, as_of + BOUND);
                tokens.clear();
                metrics::record_change_feed(true);
                tracing::info!(
                    devices = generations.len(),
                    "change feed listening; caches checked against the database"
                );
            }
            Change::Heard { as_of } => cache.trust_until(as_of + BOUND),
            Change::Lost(reason) => {
                cache.lost();
                metrics::record_change_feed(false);
                tracing::warn!(
                    reason,
                    "change feed lost; device fetches read the database until it listens again"
                );
            }
        }
    }
}
