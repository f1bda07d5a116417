//! Request ids, structured request logs and Prometheus metrics.
//!
//! - Every request gets an `x-request-id` (the caller's, if it sent a usable one, else a new
//!   UUID: [`usable_request_id`]); it is echoed in the response and recorded on the request's
//!   span, so every log line of the request carries it (`request_id`).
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

use axum::Router;
use axum::extract::{MatchedPath, Request};
use axum::http::{HeaderValue, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle};
use std::sync::OnceLock;
use std::time::{Duration, Instant};
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;
use tracing::Span;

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

/// A fit ran (upload or refit): its outcome and duration.
pub fn record_fit(elapsed: Duration, ok: bool) {
    let outcome = if ok { "ok" } else { "failed" };
    metrics::counter!("gyrocal_fits_total", "outcome" => outcome).increment(1);
    metrics::histogram!("gyrocal_fit_duration_seconds").record(elapsed.as_secs_f64());
}

/// A fit was rejected by the acceptance limits (call where the upload outcome is known).
pub fn record_fit_rejected() {
    metrics::counter!("gyrocal_fits_rejected_total").increment(1);
}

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

fn route_of(req: &Request) -> String {
    req.extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string())
}

async fn count_request(req: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = req.method().as_str().to_string();
    let route = route_of(&req);
    let response = next.run(req).await;
    let status = response.status().as_u16().to_string();
    let elapsed = started.elapsed().as_secs_f64();
    if method == "POST" && route == UPLOAD_ROUTE {
        metrics::counter!("gyrocal_uploads_total", "status" => status.clone()).increment(1);
    }
    let labels = [("method", method), ("route", route), ("status", status)];
    metrics::counter!("gyrocal_http_requests_total", &labels).increment(1);
    metrics::histogram!("gyrocal_http_request_duration_seconds", &labels).record(elapsed);
    response
}

/// Wraps the application: request id (outermost, so every inner layer sees it), the request
/// span and log line, the metrics, and the request id copied onto the response.
pub fn layer(app: Router) -> Router {
    metrics_handle();
    app.layer(middleware::from_fn(count_request))
        .layer(PropagateRequestIdLayer::x_request_id())
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(|req: &Request| {
                    let request_id = req
                        .headers()
                        .get("x-request-id")
                        .and_then(|v| v.to_str().ok())
                        .unwrap_or("");
                    tracing::info_span!(
                        "request",
                        request_id = %request_id,
                        method = %req.method(),
                        route = %route_of(req),
                        path = %req.uri().path(),
                    )
                })
                .on_response(|res: &Response, latency: Duration, _span: &Span| {
                    tracing::info!(
                        status = res.status().as_u16(),
                        latency_ms = latency.as_secs_f64() * 1000.0,
                        "response"
                    );
                }),
        )
        .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
        .layer(middleware::from_fn(drop_unusable_request_id))
}

/// A caller's request id is kept if it is 1 to 128 of `A-Z a-z 0-9 - _ . : /`; anything else
/// (too long, spaces, quotes) is dropped so that a new UUID replaces it in logs and responses.
pub fn usable_request_id(value: &[u8]) -> bool {
    (1..=128).contains(&value.len())
        && value
            .iter()
            .all(|b| b.is_ascii_alphanumeric() || b"-_.:/".contains(b))
}

async fn drop_unusable_request_id(mut req: Request, next: Next) -> Response {
    if req
        .headers()
        .get("x-request-id")
        .is_some_and(|v| !usable_request_id(v.as_bytes()))
    {
        req.headers_mut().remove("x-request-id");
    }
    next.run(req).await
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
pub fn init_logging(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| "gyrocal=info,tower_http=warn".into());
    let builder = tracing_subscriber::fmt().with_env_filter(filter);
    let _ = match format {
        LogFormat::Text => builder.try_init(),
        LogFormat::Json => builder
            .json()
            .flatten_event(true)
            .with_current_span(true)
            .with_span_list(false)
            .try_init(),
    };
}
