//! Extractors whose rejections are [`ApiError`]s, and request-level domain types.

use super::AppState;
use super::error::ApiError;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::request::Parts;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// `axum::Json` with problem+json rejections.
#[derive(Debug, Clone, Copy, Default)]
pub struct AppJson<T>(pub T);

impl<T, S> FromRequest<S> for AppJson<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let axum::Json(value) = axum::Json::<T>::from_request(req, state).await?;
        Ok(AppJson(value))
    }
}

/// `axum::extract::Query` with problem+json rejections.
#[derive(Debug, Clone, Copy, Default)]
pub struct AppQuery<T>(pub T);

impl<T, S> FromRequestParts<S> for AppQuery<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        let axum::extract::Query(value) =
            axum::extract::Query::<T>::from_request_parts(parts, state).await?;
        Ok(AppQuery(value))
    }
}

/// `axum::extract::Path` with problem+json rejections.
#[derive(Debug, Clone, Copy, Default)]
pub struct AppPath<T>(pub T);

impl<T, S> FromRequestParts<S> for AppPath<T>
where
    T: DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        let axum::extract::Path(value) =
            axum::extract::Path::<T>::from_request_parts(parts, state).await?;
        Ok(AppPath(value))
    }
}

/// The request body as bytes, within the configured limit; too large is 413, answered before
/// any of the body is read when `Content-Length` already says so (and so without inviting a
/// client that sent `Expect: 100-continue` to send it).
pub struct AppBody(pub bytes::Bytes);

impl FromRequest<AppState> for AppBody {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &AppState) -> Result<Self, Self::Rejection> {
        if let Some(length) = declared_length(req.headers())
            && length > state.body_limit as u64
        {
            return Err(ApiError::PayloadTooLarge(format!(
                "the request body is {length} bytes; the server's body limit is {} bytes",
                state.body_limit
            )));
        }
        match bytes::Bytes::from_request(req, state).await {
            Ok(b) => Ok(AppBody(b)),
            Err(r) if r.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE => {
                Err(ApiError::PayloadTooLarge(format!(
                    "the request body is larger than the server's body limit of {} bytes",
                    state.body_limit
                )))
            }
            Err(r) => Err(r.into()),
        }
    }
}

/// The body length the request declares in `Content-Length` (hyper has refused a malformed one).
pub fn declared_length(headers: &axum::http::HeaderMap) -> Option<u64> {
    headers
        .get(axum::http::header::CONTENT_LENGTH)?
        .to_str()
        .ok()?
        .parse()
        .ok()
}

/// The longest serial number accepted.
pub const SERIAL_MAX_LEN: usize = 64;

/// A device serial number: 1 to 64 characters from `A-Z a-z 0-9 - _ .`, not starting with `.`.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(try_from = "String", into = "String")]
#[schema(value_type = String, example = "GYRO-0001", pattern = "^[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}$")]
pub struct Serial(String);

impl Serial {
    pub fn parse(s: &str) -> Result<Self, String> {
        if s.is_empty() {
            return Err("serial number is empty; it needs 1 to 64 characters".into());
        }
        if s.len() > SERIAL_MAX_LEN {
            return Err(format!(
                "serial number is {} bytes long; at most {SERIAL_MAX_LEN} are allowed",
                s.len()
            ));
        }
        if s.starts_with('.') {
            return Err("serial number must not start with '.'".into());
        }
        if let Some(c) = s
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
        {
            return Err(format!(
                "serial number contains {c:?}; only A-Z, a-z, 0-9, '-', '_' and '.' are allowed"
            ));
        }
        Ok(Serial(s.to_string()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl TryFrom<String> for Serial {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        Serial::parse(&s)
    }
}

impl From<Serial> for String {
    fn from(s: Serial) -> String {
        s.0
    }
}

/// Validates a path serial, reporting the rule broken as 400.
pub fn serial(raw: &str) -> Result<Serial, ApiError> {
    Serial::parse(raw).map_err(ApiError::BadRequest)
}

/// A free-text label (station, operator, model): at most 128 characters, no control characters.
pub fn label(name: &str, value: Option<String>) -> Result<Option<String>, ApiError> {
    match value {
        None => Ok(None),
        Some(v) if v.is_empty() => Ok(None),
        Some(v) if v.chars().count() > 128 => Err(ApiError::BadRequest(format!(
            "{name} is longer than 128 characters"
        ))),
        Some(v) if v.chars().any(char::is_control) => Err(ApiError::BadRequest(format!(
            "{name} contains a control character"
        ))),
        Some(v) => Ok(Some(v)),
    }
}
