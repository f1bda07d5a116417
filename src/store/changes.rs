//! The change feed: what other processes changed in the database, for the caches of a server
//! that shares it with other replicas.
//!
//! On PostgreSQL, triggers announce every change of a device's active version and of a token on
//! the channel [`CHANNEL`] (migrations/postgres/20261215000002_change_feed.sql), and each server
//! listens on a connection of its own. Notifications are lost while that connection is down, so
//! after every (re)connection, once it listens, the feed reads every device's active generation
//! ([`Change::Resync`]): what was missed is found by comparison.
//!
//! **The bound.** Every [`HEARTBEAT`] the listening connection notifies the channel itself with
//! a ping of its own (`ping <token> <n>`). PostgreSQL delivers notifications in commit order,
//! so when the ping sent at `t` comes back, every change committed before `t` has been handed
//! on: the feed says so ([`Change::Heard`]), and the cache answers until `t +` [`BOUND`]. A
//! connection that hangs (a stopped backend, a silent network drop) sends nothing back; [`BOUND`]
//! after the last ping heard the cache stops answering (every fetch reads the database), and the
//! feed gives the connection up and connects afresh. So a replica answers from its cache only
//! sets that were current no longer than [`BOUND`] ago, whatever happens to its connection.
//!
//! **Reconnecting never waits on the old connection.** Each listening session runs on a thread
//! and runtime of its own, with a pool of its own for its one connection. Giving a session up
//! drops that runtime without waiting for anything in it: sqlx's `PgListener` sends `UNLISTEN *`
//! from a task when it is dropped, which on a hung connection would never finish (and on a
//! shared one-slot pool kept every reconnection waiting: issue 18); here that task is dropped
//! with the runtime and the socket closed. The next session opens a new connection at once, and
//! the server's TCP keepalives (set for that connection) reap the abandoned backend.
//!
//! SQLite serves one process, whose caches are kept in step by its own writes: it has no feed.

use sqlx::postgres::{PgConnectOptions, PgListener, PgPool, PgPoolOptions};
use std::collections::VecDeque;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, oneshot};

/// The notification channel the triggers announce on.
pub const CHANNEL: &str = "gyrocal_changes";
/// How often the listening connection pings itself.
pub const HEARTBEAT: Duration = Duration::from_secs(1);
/// How long after a ping was sent the cache may answer on its strength (and how long a session
/// may go without hearing its own ping before it is given up). Five heartbeats: a ping's round
/// trip is well under a millisecond on one network and stayed under a second on a loaded 2-core
/// machine, so a healthy feed is never taken for a hung one, while a device fetched from another
/// replica is at most this much behind a change.
pub const BOUND: Duration = Duration::from_secs(5);
/// How long connecting and `LISTEN` may take.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);
/// How long the resync read may take: every device's row, so as long as any statement may
/// (`STATEMENT_TIMEOUT`), not the connection's few seconds (a large fleet on a slow server
/// would otherwise never resync).
const RESYNC_TIMEOUT: Duration = Duration::from_secs(30);
/// The first wait after a failed connection attempt, doubled after each failure up to
/// [`MAX_BACKOFF`]; after a session that listened, the next attempt is made at once.
const FIRST_BACKOFF: Duration = Duration::from_millis(100);
const MAX_BACKOFF: Duration = Duration::from_secs(5);
/// Changes queued for the consumer at most; past it the feed waits for it.
const QUEUE: usize = 1024;
/// Pings awaiting their return at most (more than [`BOUND`] / [`HEARTBEAT`]).
const PINGS: usize = 64;
/// The `application_name` of a listening connection, followed by the server's process id: what
/// an operator (or a test) finds it by in `pg_stat_activity`.
pub const LISTENER_APPLICATION: &str = "gyrocal-listener";

/// One change another process (or this one) committed, or news of the feed itself.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Change {
    /// The active version of `serial` changed; the new state has `generation`.
    Active { serial: String, generation: i64 },
    /// A token was created, revoked or changed.
    Tokens,
    /// The feed listens (again): changes made before may have been missed. Every device with an
    /// active version and its generation, as read at `as_of` (once listening: what commits
    /// after is announced); tokens may have changed too.
    Resync {
        generations: Vec<(String, i64)>,
        as_of: Instant,
    },
    /// Every change committed before `as_of` has been handed on (this server's ping, sent at
    /// `as_of`, came back after them).
    Heard { as_of: Instant },
    /// The feed lost its connection: changes are missed until the next [`Change::Resync`].
    Lost(String),
}

impl Change {
    /// The change a notification's payload announces; `None` for pings and for what this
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
    let options = listener_options((*pool.connect_options()).clone());
    tokio::spawn(run(options, tx));
    rx
}

/// The request pool's options (its timeouts included), named for `pg_stat_activity`, with
/// server-side TCP keepalives so that PostgreSQL reaps the backend of a connection this server
/// gave up during a network drop within seconds (5 s idle, then 3 probes 1 s apart), not the
/// operating system's two hours.
fn listener_options(options: PgConnectOptions) -> PgConnectOptions {
    options
        .application_name(&format!("{LISTENER_APPLICATION} {}", std::process::id()))
        .options([
            ("tcp_keepalives_idle", "5"),
            ("tcp_keepalives_interval", "1"),
            ("tcp_keepalives_count", "3"),
        ])
}

/// Why a listening session ended.
enum Ended {
    /// The consumer is gone: the server stops.
    Closed,
    /// The connection was lost (or never made); the reason, for the log; whether it had
    /// listened (resynced and heard a ping of its own back).
    Lost { reason: String, listened: bool },
}

async fn run(options: PgConnectOptions, tx: mpsc::Sender<Change>) {
    let mut backoff = FIRST_BACKOFF;
    loop {
        let wait = match session(&options, &tx).await {
            Ended::Closed => return,
            Ended::Lost { reason, listened } => {
                if tx.send(Change::Lost(reason)).await.is_err() {
                    return;
                }
                // A connection succeeded: the outage is new, and the backoff starts over.
                if listened {
                    backoff = FIRST_BACKOFF;
                    Duration::ZERO
                } else {
                    let wait = backoff;
                    backoff = (backoff * 2).min(MAX_BACKOFF);
                    wait
                }
            }
        };
        tokio::select! {
            () = tx.closed() => return,
            () = tokio::time::sleep(wait) => {}
        }
    }
}

/// One listening session, from its connection to its loss: run on a thread of its own, watched
/// from here. Returning drops the handle that keeps that thread's runtime, and with it the
/// connection, without waiting.
async fn session(options: &PgConnectOptions, tx: &mpsc::Sender<Change>) -> Ended {
    let (heard_tx, mut heard) = mpsc::channel::<Result<Change, String>>(QUEUE);
    let (stop, stopped) = oneshot::channel::<()>();
    let options = options.clone();
    let thread = std::thread::Builder::new()
        .name("gyrocal-feed".into())
        .spawn(move || listen_on_own_runtime(options, heard_tx, stopped));
    if let Err(e) = thread {
        return Ended::Lost {
            reason: format!("starting the listening thread: {e}"),
            listened: false,
        };
    }
    let _stop = stop;
    // Resynced, and then heard a ping of its own back: only a session that did both counts as
    // a connection that worked (one failing right after its resync backs off like a failed
    // attempt, rather than reconnecting in a loop).
    let (mut resynced, mut listened) = (false, false);
    // Until when something must be heard: the resync, then each ping.
    let mut due = tokio::time::Instant::now() + CONNECT_TIMEOUT + RESYNC_TIMEOUT;
    loop {
        tokio::select! {
            () = tx.closed() => return Ended::Closed,
            () = tokio::time::sleep_until(due) => {
                let reason = if resynced {
                    format!(
                        "no ping of its own heard back within {} s: the connection is given up",
                        BOUND.as_secs()
                    )
                } else {
                    format!(
                        "not listening and resynced within {} s",
                        (CONNECT_TIMEOUT + RESYNC_TIMEOUT).as_secs()
                    )
                };
                return Ended::Lost { reason, listened };
            }
            next = heard.recv() => match next {
                Some(Ok(change)) => {
                    match &change {
                        Change::Resync { as_of, .. } => {
                            resynced = true;
                            due = tokio::time::Instant::from_std(*as_of + BOUND);
                        }
                        Change::Heard { as_of } => {
                            listened = true;
                            due = tokio::time::Instant::from_std(*as_of + BOUND);
                        }
                        _ => {}
                    }
                    if tx.send(change).await.is_err() {
                        return Ended::Closed;
                    }
                }
                Some(Err(reason)) => return Ended::Lost { reason, listened },
                None => {
                    return Ended::Lost { reason: "the listener stopped".into(), listened };
                }
            },
        }
    }
}

/// The listening thread: a runtime of its own for the session, until it ends or `stopped`;
/// then the runtime is dropped without waiting for its tasks (see the module's comment).
fn listen_on_own_runtime(
    options: PgConnectOptions,
    heard: mpsc::Sender<Result<Change, String>>,
    stopped: oneshot::Receiver<()>,
) {
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(runtime) => runtime,
        Err(e) => {
            let _ = heard.try_send(Err(format!("starting the listening runtime: {e}")));
            return;
        }
    };
    runtime.block_on(async {
        tokio::select! {
            ended = listen(options, &heard) => {
                let _ = heard.send(Err(ended)).await;
            }
            _ = stopped => {}
        }
    });
    runtime.shutdown_background();
}

/// Listens until the connection fails; returns why.
async fn listen(options: PgConnectOptions, heard: &mpsc::Sender<Result<Change, String>>) -> String {
    let pool = PgPoolOptions::new()
        .max_connections(1)
        .acquire_timeout(CONNECT_TIMEOUT)
        .idle_timeout(None)
        .max_lifetime(None)
        .connect_lazy_with(options);
    let connecting = async {
        let mut listener = PgListener::connect_with(&pool)
            .await
            .map_err(|e| format!("connecting: {e}"))?;
        listener.ignore_pool_close_event(true);
        // A lost connection ends this session: the next one reads the state afresh.
        listener.eager_reconnect(false);
        listener
            .listen(CHANNEL)
            .await
            .map_err(|e| format!("LISTEN: {e}"))?;
        Ok::<_, String>(listener)
    };
    let mut listener = match tokio::time::timeout(CONNECT_TIMEOUT, connecting).await {
        Ok(Ok(listener)) => listener,
        Ok(Err(e)) => return e,
        Err(_) => return format!("not listening within {} s", CONNECT_TIMEOUT.as_secs()),
    };
    // Listening from here on: what committed before is in this read, what commits after is
    // announced (both, for what commits in between: a change applied twice is applied once).
    // Read on the listening connection, so the pool's load does not delay it.
    let as_of = Instant::now();
    let read =
        sqlx::query_as("SELECT serial, generation FROM active_versions").fetch_all(&mut listener);
    let generations: Vec<(String, i64)> = match tokio::time::timeout(RESYNC_TIMEOUT, read).await {
        Ok(Ok(rows)) => rows,
        Ok(Err(e)) => return format!("reading the active generations: {e}"),
        Err(_) => {
            return format!(
                "reading the active generations took over {} s",
                RESYNC_TIMEOUT.as_secs()
            );
        }
    };
    if heard
        .send(Ok(Change::Resync { generations, as_of }))
        .await
        .is_err()
    {
        return "the feed stopped".into();
    }
    let mut token = [0u8; 8];
    if let Err(e) = getrandom::fill(&mut token) {
        return format!("a ping token: {e}");
    }
    let token = crate::hex::encode(&token);
    let mut pings: VecDeque<(u64, Instant)> = VecDeque::new();
    let mut sequence = 0u64;
    let mut heartbeat = tokio::time::interval(HEARTBEAT);
    heartbeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            biased;
            _ = heartbeat.tick() => {
                sequence += 1;
                let sent = Instant::now();
                pings.push_back((sequence, sent));
                if pings.len() > PINGS {
                    pings.pop_front();
                }
                // On the listening connection itself: its own round trip is what is checked.
                // What arrives meanwhile is buffered for `try_recv`.
                let ping = sqlx::query("SELECT pg_notify($1, $2)")
                    .bind(CHANNEL)
                    .bind(format!("ping {token} {sequence}"))
                    .execute(&mut listener);
                match tokio::time::timeout(BOUND, ping).await {
                    Ok(Ok(_)) => {}
                    Ok(Err(e)) => return format!("ping: {e}"),
                    Err(_) => return format!("ping unanswered for {} s", BOUND.as_secs()),
                }
            }
            // Cancel-safe: sqlx reads a message whole or leaves it buffered.
            next = listener.try_recv() => {
                let payload = match next {
                    Ok(Some(n)) => n.payload().to_string(),
                    Ok(None) => return "the connection closed".into(),
                    Err(e) => return e.to_string(),
                };
                let change = match own_ping(&payload, &token) {
                    Some(n) => pings
                        .iter()
                        .find(|(sent, _)| *sent == n)
                        .map(|(_, at)| Change::Heard { as_of: *at }),
                    None => Change::parse(&payload),
                };
                if let Some(change) = change
                    && heard.send(Ok(change)).await.is_err()
                {
                    return "the feed stopped".into();
                }
            }
        }
    }
}

/// The sequence number of a ping of this session's (`ping <token> <n>`).
fn own_ping(payload: &str, token: &str) -> Option<u64> {
    let rest = payload.strip_prefix("ping ")?;
    let (from, n) = rest.split_once(' ')?;
    if from != token {
        return None;
    }
    n.parse().ok()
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
        assert_eq!(Change::parse("ping 00ff 3"), None);
        assert_eq!(own_ping("ping 00ff 3", "00ff"), Some(3));
        assert_eq!(own_ping("ping 00fe 3", "00ff"), None);
        assert_eq!(own_ping("ping", "00ff"), None);
    }
}
