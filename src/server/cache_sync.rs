//! Keeps this server's caches (the signed active sets, the token lookups) in step with what
//! other replicas, and the CLI, commit to the shared database: the store's change feed
//! ([`crate::store::changes`]) applied as it comes.

use crate::http::auth::TokenCache;
use crate::http::cache::ActiveCache;
use crate::store::changes::Change;
use std::sync::Arc;
use tokio::sync::mpsc;

/// Applies `changes` to the caches until the feed ends (the task is aborted when the server
/// stops).
pub async fn run(
    mut changes: mpsc::Receiver<Change>,
    cache: Arc<ActiveCache>,
    tokens: Arc<TokenCache>,
) {
    while let Some(change) = changes.recv().await {
        match change {
            Change::Active { serial, generation } => cache.invalidate(&serial, generation),
            Change::Tokens => tokens.clear(),
            Change::Resync(generations) => {
                for (serial, generation) in &generations {
                    cache.invalidate(serial, *generation);
                }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::http::cache::{CachedActive, Rendered};
    use axum::http::HeaderValue;
    use bytes::Bytes;

    fn entry(generation: i64) -> CachedActive {
        let rendered = || Rendered {
            etag: HeaderValue::from_static("\"test\""),
            body: Bytes::from_static(b"{}"),
        };
        CachedActive {
            generation,
            version: generation,
            json: rendered(),
            binary: rendered(),
        }
    }

    fn cached(cache: &ActiveCache, serial: &str) -> Option<i64> {
        cache.get(serial).map(|e| e.generation)
    }

    #[tokio::test]
    async fn changes_drop_older_sets_and_keep_a_racing_fetch_from_caching_one() {
        let cache = Arc::new(ActiveCache::default());
        let tokens = Arc::new(TokenCache::new(crate::http::auth::TOKEN_CACHE_TTL));
        cache.put("A", entry(5));
        cache.put("B", entry(3));
        let (tx, rx) = mpsc::channel(8);
        let task = tokio::spawn(run(rx, cache.clone(), tokens));
        tx.send(Change::Active {
            serial: "A".into(),
            generation: 6,
        })
        .await
        .unwrap();
        // A resync that finds B as cached and A newer still.
        tx.send(Change::Resync(vec![("A".into(), 7), ("B".into(), 3)]))
            .await
            .unwrap();
        drop(tx);
        task.await.unwrap();
        assert_eq!(cached(&cache, "A"), None, "an older set is dropped");
        assert_eq!(cached(&cache, "B"), Some(3), "a current set is kept");
        // A fetch that read generation 6 before hearing of 7 does not cache it...
        cache.put("A", entry(6));
        assert_eq!(cached(&cache, "A"), None);
        // ... the current one is cached, and announcing it again (this server's own write
        // coming back through the feed) keeps it.
        cache.put("A", entry(7));
        cache.invalidate("A", 7);
        assert_eq!(cached(&cache, "A"), Some(7));
    }
}
