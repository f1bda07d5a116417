//! The accept loop of one serving thread, and the connection limit shared by all of them.
//!
//! The limit counts open connections across the serving threads. At the limit a new connection
//! takes the place of the connection of its thread that has been idle (kept alive, or waiting for
//! a head) the longest, which is closed, as nginx reuses its idle keep-alive connections; a
//! connection with a request in flight is never closed for another. Only when every connection
//! of the thread is busy is the new one refused: accepted and closed at once, which costs the
//! server a file descriptor for a moment and the client an immediate end of stream, instead of a
//! queue of connections that the kernel holds unanswered. So a flood of idle sockets cannot keep
//! a health probe, or a device, out.

use super::ConnectionLimits;
use super::connection::{ConnService, ConnState, Driver, EVICT, End, Phase, SHUT_DOWN, Watched};
use crate::http::Application;
use hyper::server::conn::http1;
use hyper_util::rt::TokioIo;
use std::collections::HashMap;
use std::future::Future;
use std::io;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;
use tokio::sync::Notify;

/// hyper's read buffer holds at least this much (a body is read through it in pieces this size).
const MIN_READ_BUFFER: usize = 64 * 1024;

/// Open connections across all serving threads, against the limit.
pub(super) struct OpenConnections {
    open: AtomicUsize,
    max: usize,
}

impl OpenConnections {
    pub(super) fn new(max: usize) -> Arc<Self> {
        Arc::new(OpenConnections {
            open: AtomicUsize::new(0),
            max: max.max(1),
        })
    }

    /// Counts one more open connection; returns how many are open.
    fn open_one(&self) -> usize {
        metrics::gauge!("gyrocal_http_connections_open").increment(1.0);
        self.open.fetch_add(1, Ordering::AcqRel) + 1
    }

    fn close_one(&self) {
        self.open.fetch_sub(1, Ordering::AcqRel);
        metrics::gauge!("gyrocal_http_connections_open").decrement(1.0);
    }
}

/// The connections of one serving thread.
#[derive(Default)]
struct Registry {
    connections: Mutex<HashMap<u64, Arc<ConnState>>>,
    next_id: AtomicUsize,
    emptied: Notify,
}

impl Registry {
    fn insert(&self, state: Arc<ConnState>) -> u64 {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed) as u64;
        self.lock().insert(id, state);
        id
    }

    fn remove(&self, id: u64) {
        let mut connections = self.lock();
        connections.remove(&id);
        if connections.is_empty() {
            self.emptied.notify_waiters();
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<u64, Arc<ConnState>>> {
        self.connections
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    }

    /// Orders the connection idle the longest to close; false if every one is busy.
    fn evict_longest_idle(&self) -> bool {
        let connections = self.lock();
        let oldest = connections
            .values()
            .filter_map(|c| match c.phase() {
                (Phase::Busy, _) => None,
                (_, since) => Some((since, c)),
            })
            .min_by_key(|(since, _)| *since);
        match oldest {
            Some((_, c)) => {
                c.order(EVICT);
                true
            }
            None => false,
        }
    }

    fn order_all(&self, order: u8) {
        for c in self.lock().values() {
            c.order(order);
        }
    }

    async fn wait_empty(&self) {
        loop {
            let emptied = self.emptied.notified();
            tokio::pin!(emptied);
            emptied.as_mut().enable();
            if self.lock().is_empty() {
                return;
            }
            emptied.await;
        }
    }
}

/// A connection's place in the count and in its thread's registry, given back when dropped.
struct Slot {
    id: u64,
    registry: Arc<Registry>,
    open: Arc<OpenConnections>,
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.registry.remove(self.id);
        self.open.close_one();
    }
}

/// hyper's HTTP/1.1 settings for `limits`.
fn http1_builder(limits: &ConnectionLimits) -> http1::Builder {
    let mut builder = http1::Builder::new();
    builder
        .header_read_timeout(None)
        .max_header_size(limits.max_header_bytes)
        .max_buf_size(limits.max_header_bytes.max(MIN_READ_BUFFER));
    // hyper's default (100) keeps the parser's header array on the stack.
    if limits.max_headers != 100 {
        builder.max_headers(limits.max_headers);
    }
    builder
}

/// Accept errors that concern one connection (it was reset while queued): the next accept is fine.
fn concerns_one_connection(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::ConnectionAborted
            | io::ErrorKind::ConnectionReset
            | io::ErrorKind::ConnectionRefused
            | io::ErrorKind::Interrupted
    )
}

/// Serves `app` on one listening socket, on the current runtime, until `stop` completes; then
/// stops accepting (the socket is closed), closes idle connections, lets the requests in flight
/// finish, and returns when this thread's connections are all closed.
pub(super) async fn serve_on(
    socket: std::net::TcpListener,
    app: Application,
    limits: ConnectionLimits,
    open: Arc<OpenConnections>,
    stop: impl Future<Output = ()>,
) -> io::Result<()> {
    let listener = tokio::net::TcpListener::from_std(socket)?;
    let registry = Arc::new(Registry::default());
    let builder = http1_builder(&limits);
    let accepted = metrics::counter!("gyrocal_http_connections_accepted_total");
    let refused = metrics::counter!("gyrocal_http_connections_refused_total");
    tokio::pin!(stop);
    loop {
        let stream = tokio::select! {
            () = &mut stop => break,
            result = listener.accept() => match result {
                Ok((stream, _)) => stream,
                Err(e) if concerns_one_connection(&e) => continue,
                Err(e) => {
                    // Out of file descriptors or memory: wait, rather than spin on the error.
                    tracing::warn!(error = %e, "accepting a connection failed; retrying in 100 ms");
                    tokio::select! {
                        () = &mut stop => break,
                        () = tokio::time::sleep(Duration::from_millis(100)) => continue,
                    }
                }
            },
        };
        // Past the limit the new connection takes an idle one's place, or is closed at once.
        if open.open_one() > open.max && !registry.evict_longest_idle() {
            open.close_one();
            refused.increment(1);
            drop(stream);
            continue;
        }
        accepted.increment(1);
        let state = ConnState::new();
        let slot = Slot {
            id: registry.insert(state.clone()),
            registry: registry.clone(),
            open: open.clone(),
        };
        let io = TokioIo::new(Watched::new(stream, state.clone(), limits.clone()));
        let conn = builder.serve_connection(io, ConnService::new(app.clone(), state.clone()));
        let driver = Driver::new(conn, state, limits.clone());
        tokio::spawn(async move {
            let end = driver.await;
            if let Some(reason) = End::label(end) {
                metrics::counter!("gyrocal_http_connections_closed_total", "reason" => reason)
                    .increment(1);
            }
            drop(slot);
        });
    }
    drop(listener);
    registry.order_all(SHUT_DOWN);
    registry.wait_empty().await;
    Ok(())
}
