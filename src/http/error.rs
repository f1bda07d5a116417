//! The HTTP layer's one error type, rendered once as `application/problem+json` (RFC 9457).

use crate::service::ServiceError;
use crate::store::StoreError;
use axum::extract::rejection::{BytesRejection, JsonRejection, PathRejection, QueryRejection};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

pub const PROBLEM_JSON: &str = "application/problem+json";

/// The `Retry-After` of a 503 for a busy database, seconds.
pub const RETRY_AFTER_SECS: u64 = 2;

/// An RFC 9457 problem document; every error response of this API is one.
#[derive(Clone, Debug, Serialize, ToSchema)]
#[schema(example = json!({
    "type": "urn:gyrocal:problem:invalid-session",
    "title": "Invalid session",
    "status": 400,
    "detail": "line 17, column 3 (gx): \"12.3.4\" is not a number",
    "instance": "/api/v1/devices/GYRO-0001/sessions"
}))]
pub struct Problem {
    /// A URI naming the kind of problem.
    #[serde(rename = "type")]
    pub kind: String,
    /// A short summary of the kind of problem.
    pub title: String,
    /// The HTTP status code.
    pub status: u16,
    /// What went wrong with this request.
    pub detail: String,
    /// The request path.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instance: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("{0}")]
    BadRequest(String),
    #[error("{0}")]
    InvalidSession(String),
    /// No valid bearer token (answered with `WWW-Authenticate: Bearer`).
    #[error("{0}")]
    Unauthorized(String),
    /// A valid token whose role may not do this.
    #[error("{0}")]
    Forbidden(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    MethodNotAllowed(String),
    #[error("{0}")]
    PayloadTooLarge(String),
    #[error("{0}")]
    UnsupportedMediaType(String),
    #[error("{0}")]
    Unfittable(String),
    /// A model name no admin registered: 422, nothing written; the detail names the closest.
    #[error("{0}")]
    UnregisteredModel(String),
    #[error("{0}")]
    Unavailable(String),
    /// An `Idempotency-Key` this caller used before for other bytes: 422, nothing written.
    #[error("{0}")]
    IdempotencyKeyReused(String),
    /// A bound on work in flight is reached: 503 with `Retry-After`.
    #[error("{detail}")]
    Busy { detail: String, retry_after_s: u64 },
    /// The request body came too slowly: 408, and the connection is closed.
    #[error("{0}")]
    RequestTimeout(String),
    /// An extractor's rejection: its status and its text.
    #[error("{detail}")]
    Rejection { status: StatusCode, detail: String },
    /// The store's error, kept as it is: its kind decides the status (a conflict 409, a busy
    /// or unreachable database 503 with `Retry-After`, anything else 500).
    #[error("{0}")]
    Store(#[source] StoreError),
    /// Logged in full, shown as a generic message.
    #[error("internal error: {0}")]
    Internal(#[source] crate::service::error::BoxError),
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        ApiError::Store(e)
    }
}

/// The one mapping of the service's errors to the API's.
impl From<ServiceError> for ApiError {
    fn from(e: ServiceError) -> Self {
        match e {
            ServiceError::Invalid(m) => ApiError::BadRequest(m),
            ServiceError::InvalidSession(m) => ApiError::InvalidSession(m),
            ServiceError::SessionTooLarge(m) => ApiError::PayloadTooLarge(m),
            ServiceError::Unfittable(m) => ApiError::Unfittable(m),
            ServiceError::NotFound(m) => ApiError::NotFound(m),
            ServiceError::UnregisteredModel(m) => ApiError::UnregisteredModel(m),
            ServiceError::IdempotencyKeyReused(m) => ApiError::IdempotencyKeyReused(m),
            ServiceError::Busy {
                detail,
                retry_after_s,
            } => ApiError::Busy {
                detail,
                retry_after_s,
            },
            ServiceError::Cancelled(m) => ApiError::Unavailable(m),
            ServiceError::Store(e) => ApiError::Store(e),
            e @ ServiceError::Internal { .. } => ApiError::Internal(Box::new(e)),
        }
    }
}

/// How a store error is shown: its status, slug and title, and the detail.
fn store_parts(e: &StoreError) -> (StatusCode, &'static str, &'static str) {
    match e {
        StoreError::Conflict(_)
        | StoreError::ModelConflict { .. }
        | StoreError::LookAlike { .. } => (StatusCode::CONFLICT, "conflict", "Conflict"),
        StoreError::Busy(_) | StoreError::DeviceBusy { .. } | StoreError::Unreachable(_) => (
            StatusCode::SERVICE_UNAVAILABLE,
            "database-busy",
            "The database is busy",
        ),
        _ => (
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "Internal server error",
        ),
    }
}

fn store_detail(e: &StoreError) -> String {
    match e {
        StoreError::Conflict(m) => m.clone(),
        e @ (StoreError::ModelConflict { .. } | StoreError::LookAlike { .. }) => e.to_string(),
        // No connection of the pool came free, nor could a new one be made, in time: the
        // database server may be away as well as overloaded.
        StoreError::Busy(sqlx::Error::PoolTimedOut) => format!(
            "no database connection was to be had in time (the database server is overloaded \
             or not reachable); try again in {RETRY_AFTER_SECS} s"
        ),
        StoreError::Busy(_) => format!(
            "the database is locked by another connection and could not take the write within \
             {} s; try again in {RETRY_AFTER_SECS} s",
            crate::store::WRITE_BUSY_TIMEOUT.as_secs()
        ),
        StoreError::Unreachable(_) => {
            format!("the database server is not reachable now; try again in {RETRY_AFTER_SECS} s")
        }
        StoreError::DeviceBusy { serial, waited } => format!(
            "other uploads of device {serial} kept it busy for {} s; try again in \
             {RETRY_AFTER_SECS} s",
            waited.as_secs()
        ),
        _ => "an internal error occurred; it has been logged".to_string(),
    }
}

macro_rules! from_rejection {
    ($($t:ty),*) => {$(
        impl From<$t> for ApiError {
            fn from(r: $t) -> Self {
                ApiError::Rejection { status: r.status(), detail: r.body_text() }
            }
        }
    )*};
}
from_rejection!(JsonRejection, BytesRejection);

impl From<QueryRejection> for ApiError {
    fn from(r: QueryRejection) -> Self {
        super::extract::query_rejection(r)
    }
}

impl From<PathRejection> for ApiError {
    fn from(r: PathRejection) -> Self {
        super::extract::path_rejection(r)
    }
}

impl ApiError {
    fn parts(&self) -> (StatusCode, &'static str, &'static str) {
        use ApiError::*;
        match self {
            BadRequest(_) => (StatusCode::BAD_REQUEST, "bad-request", "Bad request"),
            InvalidSession(_) => (
                StatusCode::BAD_REQUEST,
                "invalid-session",
                "Invalid session",
            ),
            Unauthorized(_) => (
                StatusCode::UNAUTHORIZED,
                "unauthorized",
                "Authentication required",
            ),
            Forbidden(_) => (StatusCode::FORBIDDEN, "forbidden", "Forbidden"),
            NotFound(_) => (StatusCode::NOT_FOUND, "not-found", "Not found"),
            MethodNotAllowed(_) => (
                StatusCode::METHOD_NOT_ALLOWED,
                "method-not-allowed",
                "Method not allowed",
            ),
            PayloadTooLarge(_) => (
                StatusCode::PAYLOAD_TOO_LARGE,
                "payload-too-large",
                "Payload too large",
            ),
            UnsupportedMediaType(_) => (
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported-media-type",
                "Unsupported media type",
            ),
            Unfittable(_) => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "unfittable-session",
                "The session cannot be fitted",
            ),
            UnregisteredModel(_) => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "unregistered-model",
                "Unregistered model",
            ),
            Unavailable(_) => (
                StatusCode::SERVICE_UNAVAILABLE,
                "unavailable",
                "Service unavailable",
            ),
            IdempotencyKeyReused(_) => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "idempotency-key-reused",
                "Idempotency key reused with another body",
            ),
            Busy { .. } => (StatusCode::SERVICE_UNAVAILABLE, "busy", "Server busy"),
            RequestTimeout(_) => (
                StatusCode::REQUEST_TIMEOUT,
                "request-timeout",
                "Request body too slow",
            ),
            Rejection { status, .. } => match status.as_u16() {
                413 => (*status, "payload-too-large", "Payload too large"),
                415 => (*status, "unsupported-media-type", "Unsupported media type"),
                422 => (*status, "invalid-body", "Invalid request body"),
                _ => (*status, "bad-request", "Bad request"),
            },
            Store(e) => store_parts(e),
            Internal(_) => (
                StatusCode::INTERNAL_SERVER_ERROR,
                "internal",
                "Internal server error",
            ),
        }
    }

    pub fn problem(&self) -> Problem {
        let (status, slug, title) = self.parts();
        let detail = match self {
            ApiError::Internal(_) => "an internal error occurred; it has been logged".to_string(),
            ApiError::Store(e) => store_detail(e),
            other => other.to_string(),
        };
        Problem {
            kind: format!("urn:gyrocal:problem:{slug}"),
            title: title.to_string(),
            status: status.as_u16(),
            detail,
            instance: None,
        }
    }
}

/// Renders a problem document as a response.
pub fn problem_response(problem: &Problem) -> Response {
    let status = StatusCode::from_u16(problem.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
    let body = serde_json::to_vec(problem).unwrap_or_default();
    let mut response = (status, body).into_response();
    response
        .headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    response
}

/// Adds `instance` (the request path) to a problem document: the body is rendered again, the
/// status, headers and extensions stay. Other responses pass unchanged. Called once, at the edge,
/// where the path is known.
pub fn with_instance(response: Response, path: &str) -> Response {
    let (mut parts, body) = response.into_parts();
    let Some(mut problem) = parts.extensions.remove::<Problem>() else {
        return Response::from_parts(parts, body);
    };
    problem.instance = Some(path.to_string());
    parts.headers.remove(header::CONTENT_LENGTH);
    let body = serde_json::to_vec(&problem).unwrap_or_default();
    Response::from_parts(parts, axum::body::Body::from(body))
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        match &self {
            ApiError::Internal(e) => tracing::error!(error = %e, "internal error"),
            ApiError::Store(StoreError::Conflict(_) | StoreError::ModelConflict { .. }) => {}
            ApiError::Store(e) => {
                super::observability::record_db_error();
                match e {
                    StoreError::Busy(sqlx::Error::PoolTimedOut) => {
                        tracing::warn!("no database connection within the pool's acquire timeout")
                    }
                    StoreError::Busy(_) | StoreError::DeviceBusy { .. } => {
                        tracing::warn!(error = %e, "the database is busy")
                    }
                    StoreError::Unreachable(_) => {
                        tracing::warn!(error = %e, "the database server is not reachable")
                    }
                    _ => tracing::error!(error = %e, "storage error"),
                }
            }
            _ => {}
        }
        let problem = self.problem();
        let mut response = problem_response(&problem);
        match &self {
            ApiError::Unauthorized(_) => {
                response.headers_mut().insert(
                    header::WWW_AUTHENTICATE,
                    HeaderValue::from_static("Bearer realm=\"gyrocal\""),
                );
            }
            ApiError::Busy { retry_after_s, .. } => {
                response
                    .headers_mut()
                    .insert(header::RETRY_AFTER, HeaderValue::from(*retry_after_s));
            }
            ApiError::Store(
                StoreError::Busy(_) | StoreError::DeviceBusy { .. } | StoreError::Unreachable(_),
            ) => {
                response
                    .headers_mut()
                    .insert(header::RETRY_AFTER, HeaderValue::from(RETRY_AFTER_SECS));
            }
            ApiError::RequestTimeout(_) => {
                response
                    .headers_mut()
                    .insert(header::CONNECTION, HeaderValue::from_static("close"));
            }
            _ => {}
        }
        // The edge adds `instance` (the request path) and re-renders: see `with_instance`.
        response.extensions_mut().insert(problem);
        response
    }
}
