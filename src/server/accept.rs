//! The accept loop of one serving thread, and the connection limit shared by all of them.
//!
//! The limit counts open connections across the serving threads. At the limit a new connection
//! takes the place of the connection, on whichever thread, that has been idle (kept alive, or
//! waiting for a head) the longest, which is closed, as nginx reuses its idle keep-alive
//! connections; a connection with a request in flight is never closed for another. Only when
//! every connection is busy is the new one refused: accepted and closed at once, which costs the
//! server a file descriptor for a moment and the client an immediate end of stream, instead of a
//! queue of connections that the kernel holds unanswered. So a flood of idle sockets cannot keep
//! a health probe, or a device, out.

use super::ConnectionLimits;
use super::connection::{ConnService, ConnState, Driver, EVICT, End, SHUT_DOWN, Watched};
use crate::http::Application;
use hyper::server::conn::http1;
use hyper_util::rt::TokioIo;
use std::collections::HashMap;
use std::future::Future;
use std::io;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;
use tokio::sync::Notify;

/// hyper's read buffer holds at least this much (a body is read through it in pieces this size).
const MIN_READ_BUFFER: usize = 64 * 1024;

/// The open connections of all serving threads, against the limit.
pub(super) struct Connections {
    open: Mutex<HashMap<u64, Arc<ConnState>>>,
    max: usize,
    next_id: AtomicU64,
    emptied: Notify,
}

impl Connections {
    pub(super) fn new(max: usize) -> Arc<Self> {
        Arc::new(Connections {
            open: Mutex::default(),
            max: max.max(1),
            next_id: AtomicU64::new(0),
            emptied: Notify::new(),
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<u64, Arc<ConnState>>> {
        self.open.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Counts a new connection in, unless it is past the limit and every connection is busy.
    /// Past the limit, the connection idle the longest, whichever thread serves it, is ordered
    /// to close (it is counted until its task has closed it); the flag says so.
    fn admit(self: &Arc<Self>, state: &Arc<ConnState>) -> Option<(Slot, bool)> {
        let mut open = self.lock();
        let full = open.len() >= self.max;
        if full {
            let (_, oldest) = open
                .values()
                .filter_map(|c| Some((c.evictable()?, c)))
                .min_by_key(|(since, _)| *since)?;
            oldest.order(EVICT);
        }
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        open.insert(id, state.clone());
        metrics::gauge!("gyrocal_http_connections_open").set(open.len() as f64);
        let slot = Slot {
            id,
            connections: self.clone(),
        };
        Some((slot, full))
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

/// A connection's place in the count, given back when dropped.
struct Slot {
    id: u64,
    connections: Arc<Connections>,
}

impl Drop for Slot {
    fn drop(&mut self) {
        let mut open = self.connections.lock();
        open.remove(&self.id);
        metrics::gauge!("gyrocal_http_connections_open").set(open.len() as f64);
        if open.is_empty() {
            self.connections.emptied.notify_waiters();
        }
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
/// finish, and returns when all connections are closed.
pub(super) async fn serve_on(
    socket: std::net::TcpListener,
    app: Application,
    limits: ConnectionLimits,
    connections: Arc<Connections>,
    stop: impl Future<Output = ()>,
) -> io::Result<()> {
    let listener = tokio::net::TcpListener::from_std(socket)?;
    let builder = http1_builder(&limits);
    let accepted = metrics::counter!("gyrocal_http_connections_accepted_total");
    let refused = metrics::counter!("gyrocal_http_connections_refused_total");
    tokio::pin!(stop);
    loop {
        let stream = tokio::select! {
            () = &mut stop => break,
            result = listener.accept() => match result {
                Ok((stream, peer)) => (stream, peer),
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
        let (stream, peer) = stream;
        let state = ConnState::new();
        // Past the limit the new connection takes an idle one's place, or is closed at once.
        let Some((slot, evicted)) = connections.admit(&state) else {
            refused.increment(1);
            drop(stream);
            continue;
        };
        accepted.increment(1);
        if evicted {
            // Let the evicted connection's task close it before the next accept, if it is on
            // this thread, so that the count stays near the limit, clear of the open-file limit.
            tokio::task::yield_now().await;
        }
        let io = TokioIo::new(Watched::new(stream, state.clone(), limits.clone()));
        let conn = builder.serve_connection(io, ConnService::new(app.clone(), state.clone(), peer));
        let mut driver = Driver::new(conn, state, limits.clone());
        tokio::spawn(async move {
            let end = (&mut driver).await;
            // Counted before the socket closes (with the driver), so that a client that sees
            // the close and then reads the metrics finds it counted.
            if let Some(reason) = End::label(end) {
                metrics::counter!("gyrocal_http_connections_closed_total", "reason" => reason)
                    .increment(1);
            }
            drop(driver);
            drop(slot);
        });
    }
    drop(listener);
    // Every thread orders all connections, so none accepted late on another thread is missed.
    connections.order_all(SHUT_DOWN);
    connections.wait_empty().await;
    Ok(())
}
