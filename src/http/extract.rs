//! Extractors whose rejections are [`ApiError`]s, and request-level domain types.

use super::AppState;
use super::error::ApiError;
use super::inflight::{GROWTH_STEP, Reservation, UploadLimits};
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::request::Parts;
use bytes::BytesMut;
use http_body_util::BodyExt;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};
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

/// The request body as bytes, within the configured limit, with the bytes it holds reserved
/// from the server's budget of bodies in flight ([`super::inflight`]).
///
/// - Too large is 413, answered before any of the body is read when `Content-Length` already
///   says so (and so without inviting a client that sent `Expect: 100-continue` to send it).
/// - No room in the budget within `--inflight-wait` is 503 with `Retry-After`, before any of
///   the body is read.
/// - A pause between two pieces of the body longer than `--body-idle-timeout`, or a body slower
///   on average than `--body-min-rate` bytes/s once `--body-rate-grace` has passed, is 408 and
///   the connection is closed.
///
/// The body is gathered into one buffer of its declared size, so that it is held once, not as
/// its frames and then a copy of them.
pub struct AppBody(pub bytes::Bytes, pub Reservation);

impl FromRequest<AppState> for AppBody {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &AppState) -> Result<Self, Self::Rejection> {
        let limit = state.body_limit as u64;
        let declared = declared_length(req.headers());
        if let Some(length) = declared
            && length > limit
        {
            return Err(ApiError::PayloadTooLarge(format!(
                "the request body is {length} bytes; the server's body limit is {limit} bytes"
            )));
        }
        let mut reservation = Reservation::default();
        state
            .inflight
            .reserve(&mut reservation, declared.unwrap_or(GROWTH_STEP))
            .await?;
        let too_large = || {
            ApiError::PayloadTooLarge(format!(
                "the request body is larger than the server's body limit of {limit} bytes"
            ))
        };
        // At most the limit: the declared length is checked above.
        let mut buf = BytesMut::with_capacity(declared.unwrap_or(0) as usize);
        let mut body = req.into_body();
        let mut pace = BodyPace::new(&state.uploads);
        loop {
            let wait = pace.wait(buf.len() as u64);
            let frame = match tokio::time::timeout(wait, body.frame()).await {
                Ok(Some(Ok(frame))) => frame,
                Ok(None) => break,
                Ok(Some(Err(e))) => {
                    return Err(ApiError::BadRequest(format!(
                        "the request body could not be read: {e}"
                    )));
                }
                Err(_elapsed) => return Err(pace.timed_out(buf.len() as u64)),
            };
            let Ok(data) = frame.into_data() else {
                continue;
            };
            pace.arrived();
            let length = buf.len() as u64 + data.len() as u64;
            if length > limit {
                return Err(too_large());
            }
            if length > reservation.bytes() {
                let more = (length - reservation.bytes()).max(GROWTH_STEP);
                state.inflight.reserve(&mut reservation, more).await?;
            }
            buf.extend_from_slice(&data);
        }
        Ok(AppBody(buf.freeze(), reservation))
    }
}

/// How long the next piece of a body may take: the idle timeout, or less if the body is falling
/// behind its minimum rate. The rate is counted from the first piece: the wait before it (a
/// client that sent `Expect: 100-continue` and takes its time) is bounded by the idle timeout.
struct BodyPace {
    started: Option<Instant>,
    idle: Duration,
    min_rate: u64,
    grace: Duration,
}

impl BodyPace {
    fn new(limits: &UploadLimits) -> Self {
        BodyPace {
            started: None,
            idle: limits.body_idle_timeout,
            min_rate: limits.body_min_rate,
            grace: limits.body_rate_grace,
        }
    }

    fn arrived(&mut self) {
        self.started.get_or_insert_with(Instant::now);
    }

    /// When `received` bytes are late (`None`: no minimum rate, or no byte yet).
    fn rate_deadline(&self, received: u64) -> Option<Instant> {
        let started = self.started.filter(|_| self.min_rate > 0)?;
        let earned = Duration::from_secs_f64(received as f64 / self.min_rate as f64);
        Some(started + self.grace.saturating_add(earned))
    }

    fn wait(&self, received: u64) -> Duration {
        match self.rate_deadline(received) {
            Some(deadline) => self
                .idle
                .min(deadline.saturating_duration_since(Instant::now())),
            None => self.idle,
        }
    }

    fn timed_out(&self, received: u64) -> ApiError {
        let elapsed = self.started.map_or(Duration::ZERO, |s| s.elapsed());
        match self.rate_deadline(received) {
            Some(deadline) if Instant::now() >= deadline => ApiError::RequestTimeout(format!(
                "the request body arrived too slowly: {received} bytes in {} ms since its first \
                 byte, under the server's minimum of {} bytes/s after the first {} ms \
                 (--body-min-rate, --body-rate-grace)",
                elapsed.as_millis(),
                self.min_rate,
                self.grace.as_millis()
            )),
            _ => ApiError::RequestTimeout(format!(
                "the request body stalled: nothing arrived for {} ms after {received} bytes \
                 (--body-idle-timeout)",
                self.idle.as_millis()
            )),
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
