//! The change feed: what other processes changed in the database, for the caches of a server
//! that shares it with other replicas.
//!
//! On PostgreSQL, triggers announce every change of a device's active version and of a token on
//! the channel [`CHANNEL`] (migrations/postgres/20261215000002_change_feed.sql), and each server
//! listens on a connection of its own. Notifications are lost while that connection is down, so
//! after every (re)connection, once it listens, the feed reads every device's active generation
//! ([`Change::Resync`]): what was missed is found by comparison. A connection that broke without
//! saying so is noticed by the heartbeat: each server announces `ping` every [`HEARTBEAT`], and a
//! listener that has heard nothing at all for [`SILENCE`] is taken for lost.
//!
//! SQLite serves one process, whose caches are kept in step by its own writes: it has no feed.

use super::postgres::ACQUIRE_TIMEOUT;
use sqlx::postgres::{PgListener, PgPool, PgPoolOptions};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// The notification channel the triggers announce on.
pub const CHANNEL: &str = "gyrocal_changes";
/// How often a server announces `ping` on [`CHANNEL`].
pub const HEARTBEAT: Duration = Duration::from_secs(5);
/// A listener that has heard nothing (not even its own ping) for this long is reconnected.
pub const SILENCE: Duration = Duration::from_secs(15);
/// The longest wait between two connection attempts while the database is away.
const MAX_BACKOFF: Duration = Duration::from_secs(5);
/// Changes queued for the consumer at most; past it the feed waits for it.
const QUEUE: usize = 1024;

/// One change another process (or this one) committed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Change {
    /// The active version of `serial` changed; the new state has `generation`.
    Active { serial: String, generation: i64 },
    /// A token was created, revoked or changed.
    Tokens,
    /// The feed listens (again): changes made before may have been missed. Every device with an
    /// active version and its generation now; tokens may have changed too.
    Resync(Vec<(String, i64)>),
    /// The feed lost its connection: changes are missed until the next [`Change::Resync`].
    Lost(String),
}

impl Change {
    /// The change a notification's payload announces; `None` for `ping` and for what this
    /// version does not know (announced by a newer replica during a rolling upgrade).
    fn parse(payload: &str) -> Option<Change> {
        let mut words = payload.splitn(3, ' ');
        match (words.next(), words.next(), words.next()) {
            (Some("active"), Some(generation), Some(serial)) => Some(Change::Active {
                serial: serial.to_string(),
                generation: generation.parse().ok()?,
            }),
            (Some("tokens"), None, None) => Some(Change::Tokens),
            _ => None,
        }
    }
}

/// Starts the feed of the database behind `pool` on the current runtime. It reconnects by
/// itself, and ends when the receiver is dropped.
pub fn postgres_feed(pool: PgPool) -> mpsc::Receiver<Change> {
    let (tx, rx) = mpsc::channel(QUEUE);
    tokio::spawn(run(pool, tx));
    rx
}

/// Why a listening session ended.
enum Ended {
    /// The consumer is gone: the server stops.
    Closed,
    /// The connection was lost (or never made); the reason, for the log.
    Lost(String),
}

async fn run(pool: PgPool, tx: mpsc::Sender<Change>) {
    // Its own connection, outside the request pool, so that listening never takes a connection
    // from the requests.
    let listen_pool = PgPoolOptions::new()
        .max_connections(1)
        .acquire_timeout(ACQUIRE_TIMEOUT)
        .connect_lazy_with((*pool.connect_options()).clone());
    let mut backoff = Duration::from_millis(100);
    loop {
        let started = Instant::now();
        match listen(&pool, &listen_pool, &tx).await {
            Ended::Closed => return,
            Ended::Lost(reason) => {
                if tx.send(Change::Lost(reason)).await.is_err() {
                    return;
                }
            }
        }
        // A session that lasted is a new outage: try again soon; one that failed at once, a
        // continuing one: back off.
        backoff = if started.elapsed() > SILENCE {
            Duration::from_millis(100)
        } else {
            (backoff * 2).min(MAX_BACKOFF)
        };
        tokio::select! {
            () = tx.closed() => return,
            () = tokio::time::sleep(backoff) => {}
        }
    }
}

/// One listening connection, from LISTEN to its loss.
async fn listen(pool: &PgPool, listen_pool: &PgPool, tx: &mpsc::Sender<Change>) -> Ended {
    let lost = |what: &str, e: sqlx::Error| Ended::Lost(format!("{what}: {e}"));
    let mut listener = match PgListener::connect_with(listen_pool).await {
        Ok(listener) => listener,
        Err(e) => return lost("connecting", e),
    };
    listener.ignore_pool_close_event(true);
    // A lost connection ends this session (and the listener with it): the next one reads the
    // state afresh.
    listener.eager_reconnect(false);
    if let Err(e) = listener.listen(CHANNEL).await {
        return lost("LISTEN", e);
    }
    // Listening from here on: what committed before is in this read, what commits after is
    // announced (both, for what commits in between: a change applied twice is applied once).
    let generations: Vec<(String, i64)> =
        match sqlx::query_as("SELECT serial, generation FROM active_versions")
            .fetch_all(pool)
            .await
        {
            Ok(rows) => rows,
            Err(e) => return lost("reading the active generations", e),
        };
    if tx.send(Change::Resync(generations)).await.is_err() {
        return Ended::Closed;
    }
    // The listener is read on a task of its own, through a channel (which a `select!` may
    // cancel safely), and dropped with that task when the session ends.
    let (heard_tx, mut heard) = mpsc::channel::<Result<String, String>>(QUEUE);
    let reader = tokio::spawn(async move {
        loop {
            let next = match listener.try_recv().await {
                Ok(Some(n)) => Ok(n.payload().to_string()),
                Ok(None) => Err("the connection closed".to_string()),
                Err(e) => Err(e.to_string()),
            };
            let end = next.is_err();
            if heard_tx.send(next).await.is_err() || end {
                return;
            }
        }
    });
    let _abort_reader = AbortOnDrop(reader);
    let mut heartbeat = tokio::time::interval(HEARTBEAT);
    heartbeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last_heard = Instant::now();
    loop {
        tokio::select! {
            () = tx.closed() => return Ended::Closed,
            next = heard.recv() => match next {
                Some(Ok(payload)) => {
                    last_heard = Instant::now();
                    if let Some(change) = Change::parse(&payload)
                        && tx.send(change).await.is_err()
                    {
                        return Ended::Closed;
                    }
                }
                Some(Err(reason)) => return Ended::Lost(reason),
                None => return Ended::Lost("the listener stopped".into()),
            },
            _ = heartbeat.tick() => {
                if last_heard.elapsed() > SILENCE {
                    return Ended::Lost(format!(
                        "nothing heard on {CHANNEL} for {} s, not even this server's heartbeat",
                        SILENCE.as_secs()
                    ));
                }
                // Through the request pool: a failure here (the database away) shows on the
                // listener too.
                let _ = sqlx::query("SELECT pg_notify($1, 'ping')")
                    .bind(CHANNEL)
                    .execute(pool)
                    .await;
            }
        }
    }
}

struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payloads_parse_to_changes() {
        assert_eq!(
            Change::parse("active 42 GYRO-1 a"),
            Some(Change::Active {
                serial: "GYRO-1 a".into(),
                generation: 42
            })
        );
        assert_eq!(Change::parse("tokens"), Some(Change::Tokens));
        assert_eq!(Change::parse("ping"), None);
        assert_eq!(Change::parse("active x GYRO-1"), None);
        assert_eq!(Change::parse("active 42"), None);
        assert_eq!(Change::parse("something new"), None);
    }
}
