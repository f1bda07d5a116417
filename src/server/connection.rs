//! One HTTP/1.1 connection: hyper's state machine, driven with the timeouts hyper lacks.
//!
//! A connection is always in one of three phases ([`Phase`]):
//! - `Idle`: no request begun: a new connection from its accept, a kept-alive one between
//!   requests. Closed after the idle timeout.
//! - `Head`: reading a request head, from its first byte. Closed when the head is not complete
//!   within the head timeout: a client that sends its headers a byte at a time holds a socket and
//!   its buffer for no longer than that.
//! - `Busy`: a request was dispatched and its response is not yet written. No connection timeout
//!   runs here: the body reader bounds slow bodies, and a fit its own deadline.
//!
//! A new connection is idle, not waiting for a head, because HTTP clients open connections they
//! do not use at once: reqwest (hyper-util) and Go's transport race a new connection against one
//! that comes free, and pool the loser unused. Closing it after the head timeout, 10 s, would
//! have such a client send a request on a connection being closed far more often than the idle
//! timeout does (a fetch in the soak test failed so). Nothing is lost against a flood of silent
//! sockets: one request buys a kept-alive connection the same 75 s, and at the connection limit
//! the longest-idle connection makes room ([`super::accept`]).
//!
//! hyper's own `header_read_timeout` is not used: its clock starts as soon as a connection waits
//! for a head, idle or not, so it would close every kept-alive connection after the head timeout.
//!
//! The phase is kept in one atomic word with the instant it began, so that the accept loop can
//! pick the longest-idle connection to close when the connection limit is reached
//! ([`super::accept`]).

use super::ConnectionLimits;
use super::head_errors::Replacement;
use crate::http::Application;
use axum::body::Body;
use bytes::Bytes;
use http_body::{Frame, SizeHint};
use hyper::body::Incoming;
use hyper::server::conn::http1;
use hyper_util::rt::TokioIo;
use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use std::task::{Context, Poll, ready};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tokio::sync::Notify;
use tokio::sync::futures::OwnedNotified;
use tokio::time::{Instant, Sleep};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Phase {
    Head = 0,
    Busy = 1,
    Idle = 2,
}

/// Orders to a connection from its accept loop.
pub(super) const EVICT: u8 = 1;
pub(super) const SHUT_DOWN: u8 = 2;

/// What the connection's parts (its socket, its service, its response bodies) and its accept
/// loop share.
pub(super) struct ConnState {
    epoch: Instant,
    /// `milliseconds since epoch << 2 | phase`: one word, read whole by the evictor.
    phase: AtomicU64,
    /// Bytes of the current request head read so far (in `Head`).
    head_bytes: AtomicU64,
    /// Requests dispatched on this connection so far.
    requests: AtomicU64,
    /// Responses whose body hyper is done with.
    responses: AtomicU64,
    /// Parts of the request in progress still alive: its body, its response's body.
    parts: AtomicU8,
    orders: AtomicU8,
    wake: Arc<Notify>,
}

impl ConnState {
    pub(super) fn new() -> Arc<Self> {
        Arc::new(ConnState {
            epoch: Instant::now(),
            // Counted from the accept: idle, with no byte of a head yet (see the module's doc).
            phase: AtomicU64::new(Phase::Idle as u64),
            head_bytes: AtomicU64::new(0),
            requests: AtomicU64::new(0),
            responses: AtomicU64::new(0),
            parts: AtomicU8::new(0),
            orders: AtomicU8::new(0),
            wake: Arc::new(Notify::new()),
        })
    }

    fn enter(&self, phase: Phase) {
        let ms = u64::try_from(self.epoch.elapsed().as_millis()).unwrap_or(u64::MAX >> 2);
        self.phase.store(ms << 2 | phase as u64, Ordering::Relaxed);
    }

    /// The phase and when it began.
    pub(super) fn phase(&self) -> (Phase, Instant) {
        let word = self.phase.load(Ordering::Relaxed);
        let phase = match word & 3 {
            0 => Phase::Head,
            1 => Phase::Busy,
            _ => Phase::Idle,
        };
        (
            phase,
            self.epoch + std::time::Duration::from_millis(word >> 2),
        )
    }

    /// Nothing to lose by closing now: no byte of a request has come since the last response.
    fn is_quiet(&self) -> bool {
        self.phase().0 == Phase::Idle
    }

    pub(super) fn head_bytes(&self) -> u64 {
        self.head_bytes.load(Ordering::Relaxed)
    }

    fn bytes_read(&self, n: usize) {
        let n = n as u64;
        match self.phase().0 {
            Phase::Idle => {
                self.enter(Phase::Head);
                self.head_bytes.store(n, Ordering::Relaxed);
            }
            Phase::Head => {
                self.head_bytes.fetch_add(n, Ordering::Relaxed);
            }
            Phase::Busy => {}
        }
    }

    /// A request was dispatched: busy until its body and its response's body are both done.
    fn dispatched(&self) {
        self.requests.fetch_add(1, Ordering::Relaxed);
        self.parts.store(2, Ordering::Relaxed);
        self.enter(Phase::Busy);
    }

    fn part_done(&self) {
        if self.parts.fetch_sub(1, Ordering::Relaxed) == 1 {
            self.enter(Phase::Idle);
        }
    }

    /// Idle or waiting for a head, and not already ordered to make room.
    pub(super) fn evictable(&self) -> Option<Instant> {
        match self.phase() {
            (Phase::Busy, _) => None,
            _ if self.orders.load(Ordering::Acquire) & EVICT != 0 => None,
            (_, since) => Some(since),
        }
    }

    pub(super) fn order(&self, order: u8) {
        self.orders.fetch_or(order, Ordering::AcqRel);
        self.wake.notify_one();
    }
}

/// The socket, watched: the first byte of a head starts its clock, and an answer hyper writes on
/// its own (no request was dispatched: a head too large or malformed) is replaced by a problem
/// document ([`super::head_errors`]).
pub(super) struct Watched {
    stream: TcpStream,
    state: Arc<ConnState>,
    limits: ConnectionLimits,
    /// `state.responses` at the last flush: while it equals `state.requests`, every response
    /// has been written out, and whatever hyper writes is its own answer.
    flushed_responses: u64,
    replacement: Option<Replacement>,
}

impl Watched {
    pub(super) fn new(stream: TcpStream, state: Arc<ConnState>, limits: ConnectionLimits) -> Self {
        Watched {
            stream,
            state,
            limits,
            flushed_responses: 0,
            replacement: None,
        }
    }

    /// Starts replacing hyper's own answer if `first` is one.
    fn watch_write(&mut self, first: &[u8]) {
        if self.replacement.is_none()
            && self.state.requests.load(Ordering::Relaxed) == self.flushed_responses
        {
            self.replacement = Replacement::of(first, self.state.head_bytes(), &self.limits);
        }
    }

    /// Writes the rest of the replacement, if any.
    fn poll_replacement(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<bool>> {
        let Some(replacement) = self.replacement.as_mut() else {
            return Poll::Ready(Ok(false));
        };
        ready!(replacement.poll_write(Pin::new(&mut self.stream), cx))?;
        Poll::Ready(Ok(true))
    }
}

impl AsyncRead for Watched {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        ready!(Pin::new(&mut self.stream).poll_read(cx, buf))?;
        let read = buf.filled().len() - before;
        if read > 0 {
            self.state.bytes_read(read);
        }
        Poll::Ready(Ok(()))
    }
}

impl AsyncWrite for Watched {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        self.watch_write(buf);
        if ready!(self.poll_replacement(cx))? {
            // hyper's own bytes are dropped; it closes the connection after them.
            return Poll::Ready(Ok(buf.len()));
        }
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        if let Some(first) = bufs.iter().find(|b| !b.is_empty()) {
            self.watch_write(first);
        }
        if ready!(self.poll_replacement(cx))? {
            return Poll::Ready(Ok(bufs.iter().map(|b| b.len()).sum()));
        }
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        ready!(self.poll_replacement(cx))?;
        // Read before: hyper flushes the socket after writing its buffer, so a response whose
        // body it was done with by now is out when this flush is.
        let responses = self.state.responses.load(Ordering::Relaxed);
        ready!(Pin::new(&mut self.stream).poll_flush(cx))?;
        self.flushed_responses = responses;
        Poll::Ready(Ok(()))
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        ready!(self.poll_replacement(cx))?;
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }
}

/// The application as hyper calls it, marking the connection busy from the request's dispatch
/// until its response body has been written and its request body is done with. (A body that a
/// handler refused is read to its end in the background, `http::drain`, under caps of its own:
/// its bytes are not the next head's.)
pub(super) struct ConnService {
    app: Application,
    state: Arc<ConnState>,
    /// The client's address, given to every request as `ConnectInfo` (the dashboard's sign-in
    /// rate limit reads it).
    peer: std::net::SocketAddr,
}

impl ConnService {
    pub(super) fn new(app: Application, state: Arc<ConnState>, peer: std::net::SocketAddr) -> Self {
        ConnService { app, state, peer }
    }
}

impl hyper::service::Service<hyper::Request<Incoming>> for ConnService {
    type Response = hyper::Response<Tracked>;
    type Error = std::convert::Infallible;
    type Future = Dispatched;

    fn call(&self, mut req: hyper::Request<Incoming>) -> Dispatched {
        self.state.dispatched();
        req.extensions_mut()
            .insert(axum::extract::ConnectInfo(self.peer));
        let mut app = self.app.clone();
        // axum's router is always ready (its `poll_ready` returns `Ready` at once); asking keeps
        // the tower contract.
        let ready = tower::Service::poll_ready(
            &mut app,
            &mut Context::from_waker(std::task::Waker::noop()),
        );
        debug_assert!(ready.is_ready());
        Dispatched {
            response: tower::Service::call(
                &mut app,
                req.map(|body| {
                    Body::new(RequestBody {
                        body,
                        state: Some(self.state.clone()),
                    })
                }),
            ),
            state: Some(self.state.clone()),
        }
    }
}

type AppFuture = <Application as tower::Service<axum::extract::Request>>::Future;

pub(super) struct Dispatched {
    response: AppFuture,
    state: Option<Arc<ConnState>>,
}

impl Future for Dispatched {
    type Output = Result<hyper::Response<Tracked>, std::convert::Infallible>;

    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        let Ok(response) = ready!(Pin::new(&mut self.response).poll(cx));
        let state = self.state.take();
        Poll::Ready(Ok(response.map(|body| Tracked { body, state })))
    }
}

/// A response body; when hyper is done with it (written, or the connection failed), and with
/// the request's body, the connection is idle again.
pub(super) struct Tracked {
    body: Body,
    state: Option<Arc<ConnState>>,
}

impl http_body::Body for Tracked {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        Pin::new(&mut self.body).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.body.size_hint()
    }
}

impl Drop for Tracked {
    fn drop(&mut self) {
        if let Some(state) = self.state.take() {
            state.responses.fetch_add(1, Ordering::Relaxed);
            state.part_done();
        }
    }
}

/// A request body, which tells the connection when it is dropped.
struct RequestBody {
    body: Incoming,
    state: Option<Arc<ConnState>>,
}

impl http_body::Body for RequestBody {
    type Data = Bytes;
    type Error = hyper::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, hyper::Error>>> {
        Pin::new(&mut self.body).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.body.size_hint()
    }
}

impl Drop for RequestBody {
    fn drop(&mut self) {
        if let Some(state) = self.state.take() {
            state.part_done();
        }
    }
}

/// Why a connection ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum End {
    /// hyper finished it: the client closed, or a response said `connection: close`.
    Done,
    HeadTimeout,
    IdleTimeout,
    /// Closed, idle, to make room for a new connection at the limit.
    Evicted,
    /// Closed, idle, at shutdown.
    Shutdown,
}

impl End {
    pub(super) fn label(self) -> Option<&'static str> {
        match self {
            End::Done => None,
            End::HeadTimeout => Some("head_timeout"),
            End::IdleTimeout => Some("idle_timeout"),
            End::Evicted => Some("evicted"),
            End::Shutdown => Some("shutdown"),
        }
    }
}

type HyperConnection = http1::Connection<TokioIo<Watched>, ConnService>;

/// Drives one connection to its end: hyper's state machine, the head and idle timeouts, and the
/// orders of the accept loop (evict, shut down).
pub(super) struct Driver {
    conn: Pin<Box<HyperConnection>>,
    state: Arc<ConnState>,
    limits: ConnectionLimits,
    sleep: Pin<Box<Sleep>>,
    armed: Option<Instant>,
    woken: Pin<Box<OwnedNotified>>,
    shutting_down: bool,
}

impl Driver {
    pub(super) fn new(
        conn: HyperConnection,
        state: Arc<ConnState>,
        limits: ConnectionLimits,
    ) -> Self {
        let woken = Box::pin(state.wake.clone().notified_owned());
        Driver {
            conn: Box::pin(conn),
            sleep: Box::pin(tokio::time::sleep_until(
                Instant::now() + limits.idle_timeout,
            )),
            armed: None,
            woken,
            state,
            limits,
            shutting_down: false,
        }
    }

    /// When the current phase ends the connection, if nothing happens before.
    fn deadline(&self) -> Option<(Instant, End)> {
        match self.state.phase() {
            (Phase::Head, since) => Some((since + self.limits.header_timeout, End::HeadTimeout)),
            (Phase::Idle, since) => Some((since + self.limits.idle_timeout, End::IdleTimeout)),
            (Phase::Busy, _) => None,
        }
    }
}

impl Future for Driver {
    type Output = End;

    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<End> {
        let this = &mut *self;
        loop {
            // Orders stay set: an evicted connection is never picked again while it closes, and
            // one picked just as a request came in closes once that request is done.
            let orders = this.state.orders.load(Ordering::Acquire);
            if orders & SHUT_DOWN != 0 && !this.shutting_down {
                this.shutting_down = true;
                if this.state.is_quiet() {
                    return Poll::Ready(End::Shutdown);
                }
                // Finishes the request in progress, then closes.
                this.conn.as_mut().graceful_shutdown();
            }
            if orders & EVICT != 0 && this.state.phase().0 != Phase::Busy {
                return Poll::Ready(End::Evicted);
            }

            if let Poll::Ready(result) = this.conn.as_mut().poll(cx) {
                if let Err(e) = result {
                    tracing::debug!(error = %e, "connection ended with an error");
                }
                return Poll::Ready(End::Done);
            }
            // After hyper's turn, which is where the phase changes.
            if let Some((deadline, end)) = this.deadline() {
                if this.armed != Some(deadline) {
                    this.sleep.as_mut().reset(deadline);
                    this.armed = Some(deadline);
                }
                if this.sleep.as_mut().poll(cx).is_ready() {
                    return Poll::Ready(end);
                }
            }
            if this.woken.as_mut().poll(cx).is_ready() {
                this.woken.set(this.state.wake.clone().notified_owned());
                continue;
            }
            return Poll::Pending;
        }
    }
}
