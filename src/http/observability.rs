//! Request ids, structured request logs and Prometheus metrics.
//!
//! - Every request gets an `x-request-id` (the caller's, if it sent a usable one, else a new
//!   UUID: [`request_id`]); it is echoed in the response and recorded on the request's span, so
//!   every log line of the request carries it (`request_id`), with its `route` template.
//! - All of it runs in one service around the whole application ([`EdgeLayer`]), not in layers
//!   repeated on every route: the device fetch is the hot path of the service.
//! - `/metrics` (Prometheus text format, no authentication) exposes:
//!   - `gyrocal_http_requests_total{method, route, status}` and
//!     `gyrocal_http_request_duration_seconds{method, route, status}` (histogram), `route` being
//!     the matched route template (`/api/v1/devices/{serial}/coefficients`), or `unmatched`;
//!   - `gyrocal_uploads_total{status}`: session uploads (POST `/api/v1/devices/{serial}/sessions`)
//!     by response status;
//!   - `gyrocal_fits_total{outcome}` (`ok`, `failed`) and `gyrocal_fit_duration_seconds`;
//!   - `gyrocal_fits_rejected_total`: fits outside the acceptance limits, counted by
//!     [`record_fit_rejected`] where the upload outcome is known;
//!   - `gyrocal_db_errors_total`: storage errors that reached a handler.
//!
//! The metrics recorder is process-global (the `metrics` facade): servers in one process share it.

use super::request_id;
use axum::Router;
use axum::extract::{MatchedPath, Request};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use metrics::{Counter, Histogram};
use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle};
use std::cell::RefCell;
use std::collections::HashMap;
use std::convert::Infallible;
use std::fmt::Write;
use std::future::Future;
use std::pin::Pin;
use std::rc::Rc;
use std::sync::OnceLock;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tower::{Layer, Service};
use tracing::{Instrument, Span};

/// The route label of requests that matched no route (404, 405 fallbacks).
const UNMATCHED: &str = "unmatched";

/// Request targets (path and query) longer than this are answered `414` before routing: no route
/// of this API comes near it, and it is nginx's default for a request line (8 KiB buffers).
/// Heads over the connection's head limit never get here (`server::head_errors`).
pub const MAX_URI_BYTES: usize = 8 * 1024;

/// The route of session uploads, whose requests also count as uploads.
const UPLOAD_ROUTE: &str = "/api/v1/devices/{serial}/sessions";

/// Latency buckets, seconds: 0.5 ms to 30 s (an upload of a large session fits in seconds).
const BUCKETS: &[f64] = &[
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
];

/// The process's Prometheus recorder, installed on first use.
pub fn metrics_handle() -> Option<&'static PrometheusHandle> {
    static HANDLE: OnceLock<Option<PrometheusHandle>> = OnceLock::new();
    HANDLE
        .get_or_init(|| {
            let handle = PrometheusBuilder::new()
                .set_buckets(BUCKETS)
                .and_then(PrometheusBuilder::install_recorder);
            match handle {
                Ok(handle) => {
                    // Present from the start, at zero.
                    metrics::counter!("gyrocal_fits_rejected_total").increment(0);
                    metrics::counter!("gyrocal_db_errors_total").increment(0);
                    Some(handle)
                }
                Err(e) => {
                    tracing::warn!(error = %e, "metrics recorder not installed");
                    None
                }
            }
        })
        .as_ref()
}

pub use crate::service::metrics::{record_fit, record_fit_rejected};

/// A storage error reached a handler.
pub fn record_db_error() {
    metrics::counter!("gyrocal_db_errors_total").increment(1);
}

async fn render_metrics() -> Response {
    let body = metrics_handle()
        .map(|h| {
            h.run_upkeep();
            h.render()
        })
        .unwrap_or_default();
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
        )],
        body,
    )
        .into_response()
}

/// `/metrics`, outside the API spec like `/healthz`.
pub fn router<S: Clone + Send + Sync + 'static>() -> Router<S> {
    Router::new().route("/metrics", get(render_metrics))
}

/// The matched route template, put on the response by the per-route layer so that the edge
/// (outside the router, where routing has not happened yet) can label logs and metrics with it.
#[derive(Clone)]
pub struct RouteTemplate(pub MatchedPath);

/// Runs `handle` on a matched request with its route template recorded on the request span and
/// put on the response (per-route layers call it).
pub async fn with_route<F>(req: Request, handle: impl FnOnce(Request) -> F) -> Response
where
    F: Future<Output = Response>,
{
    let route = req.extensions().get::<MatchedPath>().cloned();
    if let Some(route) = &route {
        Span::current().record("route", route.as_str());
    }
    let mut response = handle(req).await;
    if let Some(route) = route {
        response.extensions_mut().insert(RouteTemplate(route));
    }
    response
}

/// A route layer for routes without access control: [`with_route`] only.
pub async fn marked(req: Request, next: Next) -> Response {
    with_route(req, |req| next.run(req)).await
}

/// The handles of one `(method, route, status)` series, so that a request costs a map lookup
/// and atomic increments rather than building and hashing a labelled key each time.
struct Series {
    requests: Counter,
    duration: Histogram,
    uploads: Option<Counter>,
}

/// Methods other than the standard ones are counted as `other`: an unmatched request may carry
/// any token as its method, and labels must stay a bounded set.
fn method_label(method: &Method) -> &'static str {
    match *method {
        Method::GET => "GET",
        Method::HEAD => "HEAD",
        Method::POST => "POST",
        Method::PUT => "PUT",
        Method::DELETE => "DELETE",
        Method::PATCH => "PATCH",
        Method::OPTIONS => "OPTIONS",
        Method::TRACE => "TRACE",
        Method::CONNECT => "CONNECT",
        _ => "other",
    }
}

/// The series handles, per serving thread (no lock shared between threads on the hot path; the
/// handles of one series on different threads update the same registered metric).
#[derive(Default)]
struct SeriesCache {
    key: String,
    series: HashMap<String, Rc<Series>>,
}

fn count_request(method: &Method, route: &str, status: StatusCode, elapsed: Duration) {
    thread_local! {
        static CACHE: RefCell<SeriesCache> = RefCell::default();
    }
    let method = method_label(method);
    let series = CACHE.with_borrow_mut(|cache| {
        let SeriesCache { key, series } = cache;
        key.clear();
        let _ = write!(key, "{method} {} {route}", status.as_str());
        if let Some(found) = series.get(key.as_str()) {
            return found.clone();
        }
        let labels = [
            ("method", method.to_string()),
            ("route", route.to_string()),
            ("status", status.as_str().to_string()),
        ];
        let created = Rc::new(Series {
            requests: metrics::counter!("gyrocal_http_requests_total", &labels),
            duration: metrics::histogram!("gyrocal_http_request_duration_seconds", &labels),
            uploads: (method == "POST" && route == UPLOAD_ROUTE).then(|| {
                metrics::counter!("gyrocal_uploads_total", "status" => status.as_str().to_string())
            }),
        });
        series.insert(key.clone(), created.clone());
        created
    });
    series.requests.increment(1);
    series.duration.record(elapsed.as_secs_f64());
    if let Some(uploads) = &series.uploads {
        uploads.increment(1);
    }
}

/// Histograms accumulate samples until upkeep folds them into their buckets; without it their
/// memory grows with every request between scrapes. Runs upkeep every few seconds.
pub fn spawn_metrics_upkeep() {
    if let Some(handle) = metrics_handle() {
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs(5));
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                tick.tick().await;
                handle.run_upkeep();
            }
        });
    }
}

/// The edge: wraps the whole application (once, not per route) with the request id (the
/// caller's if usable, else a new UUID, on the request and echoed on the response), the request
/// span and its log line, the metrics, and the `instance` of problem documents.
#[derive(Clone)]
pub struct EdgeLayer;

impl<S> Layer<S> for EdgeLayer {
    type Service = Edge<S>;
    fn layer(&self, inner: S) -> Edge<S> {
        metrics_handle();
        Edge { inner }
    }
}

#[derive(Clone)]
pub struct Edge<S> {
    inner: S,
}

impl<S> Service<Request> for Edge<S>
where
    S: Service<Request, Response = Response, Error = Infallible> + Clone + Send + 'static,
    S::Future: Send + 'static,
{
    type Response = Response;
    type Error = Infallible;
    type Future = Pin<Box<dyn Future<Output = Result<Response, Infallible>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Infallible>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut req: Request) -> Self::Future {
        let started = Instant::now();
        let id = match req.headers().get(request_id::HEADER) {
            Some(id) if request_id::usable(id.as_bytes()) => id.clone(),
            _ => {
                let id = request_id::new_uuid();
                req.headers_mut().insert(request_id::HEADER, id.clone());
                id
            }
        };
        let req = super::drain::drain_unread_body(req);
        let method = req.method().clone();
        let uri = req.uri().clone();
        let target = target_length(&uri);
        let span = tracing::info_span!(
            "request",
            request_id = %id.to_str().unwrap_or(""),
            method = %method,
            route = tracing::field::Empty,
            path = %logged_path(uri.path(), target),
        );
        let ready = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, ready);
        Box::pin(async move {
            let mut response = if target > MAX_URI_BYTES {
                uri_too_long(target)
            } else {
                let Ok(response) = inner.call(req).instrument(span.clone()).await;
                super::error::with_instance(response, uri.path())
            };
            let elapsed = started.elapsed();
            let route = match response.extensions().get::<RouteTemplate>() {
                Some(route) => route.0.as_str(),
                None => {
                    span.record("route", UNMATCHED);
                    UNMATCHED
                }
            };
            span.in_scope(|| {
                tracing::info!(
                    status = response.status().as_u16(),
                    latency_us = u64::try_from(elapsed.as_micros()).unwrap_or(u64::MAX),
                    "response"
                );
            });
            count_request(&method, route, response.status(), elapsed);
            response.headers_mut().insert(request_id::HEADER, id);
            Ok(response)
        })
    }
}

/// The length of the request target as sent: path and query (and authority, in absolute form).
fn target_length(uri: &axum::http::Uri) -> usize {
    uri.path_and_query().map_or(0, |p| p.as_str().len())
        + uri.authority().map_or(0, |a| a.as_str().len())
}

/// The path for the request span: a target over the limit is logged by its start only.
fn logged_path(path: &str, target: usize) -> &str {
    if target <= MAX_URI_BYTES {
        return path;
    }
    let mut end = path.len().min(128);
    while !path.is_char_boundary(end) {
        end -= 1;
    }
    &path[..end]
}

/// `414`, as a problem document without `instance` (the path is what is too long to repeat),
/// and the connection closed after it, as nginx does: the client is not speaking this API.
fn uri_too_long(length: usize) -> Response {
    let mut response = super::error::problem_response(&super::Problem {
        kind: "urn:gyrocal:problem:uri-too-long".to_string(),
        title: "URI too long".to_string(),
        status: StatusCode::URI_TOO_LONG.as_u16(),
        detail: format!(
            "the request target (path and query) is {length} bytes; the limit is {MAX_URI_BYTES}"
        ),
        instance: None,
    });
    response
        .headers_mut()
        .insert(header::CONNECTION, HeaderValue::from_static("close"));
    response
}

/// How `serve` writes its logs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Text,
    /// One JSON object per line, with the request span's fields (`request_id`, `route`, ...).
    Json,
}

/// Installs the process's log subscriber (`RUST_LOG` filters; default `gyrocal=info`).
/// Lines the log writer holds for a slow reader before it drops new ones.
pub const LOG_BUFFER_LINES: usize = 128_000;

/// Installs the global subscriber, writing through a non-blocking writer: a serving thread hands
/// its line to a queue of at most [`LOG_BUFFER_LINES`] and goes on, and a thread of its own
/// writes them to stdout. A stalled log reader (a full pipe, a stopped collector) then costs
/// dropped lines, never a stalled request. Keep the guard until exit: dropping it flushes the
/// queue.
#[must_use = "dropping the guard stops the log writer; keep it until exit"]
pub fn init_logging(format: LogFormat) -> tracing_appender::non_blocking::WorkerGuard {
    let (writer, guard) = tracing_appender::non_blocking::NonBlockingBuilder::default()
        .lossy(true)
        .buffered_lines_limit(LOG_BUFFER_LINES)
        .thread_name("gyrocal-log")
        .finish(std::io::stdout());
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| "gyrocal=info".into());
    // Colour only on a terminal: escape codes in a log file or a collector are noise.
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stdout()));
    let _ = match format {
        LogFormat::Text => builder.try_init(),
        LogFormat::Json => builder
            .json()
            .flatten_event(true)
            .with_current_span(true)
            .with_span_list(false)
            .try_init(),
    };
    guard
}
