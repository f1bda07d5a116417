//! Extractors whose rejections are [`ApiError`]s, and request-level domain types.

use super::AppState;
use super::error::ApiError;
use crate::service::inflight::{GROWTH_STEP, Reservation, UploadLimits};
use axum::extract::{FromRequest, FromRequestParts, Request};
use bytes::BytesMut;
use http_body_util::BodyExt;
use serde::Deserialize;
use serde::de::DeserializeOwned;
use std::time::{Duration, Instant};

/// A JSON body (`application/json` or `application/*+json`) with problem+json rejections whose
/// text is in this API's words: where in the document (a path like `limits.max_rms_stage2_dps`)
/// and what was expected there, never a Rust type ([`domain_words`]). A body that is not JSON is
/// 400, JSON of the wrong shape 422, another content type 415.
#[derive(Debug, Clone, Copy, Default)]
pub struct AppJson<T>(pub T);

impl<T, S> FromRequest<S> for AppJson<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        if !json_content_type(req.headers()) {
            return Err(ApiError::UnsupportedMediaType(
                "the body must be JSON, sent with Content-Type: application/json".into(),
            ));
        }
        let bytes = bytes::Bytes::from_request(req, state).await?;
        json_body(&bytes).map(AppJson)
    }
}

/// `application/json`, or another `application/...+json` type, parameters aside.
fn json_content_type(headers: &axum::http::HeaderMap) -> bool {
    let Some(value) = headers
        .get(axum::http::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
    else {
        return false;
    };
    let essence = value.split(';').next().unwrap_or("").trim();
    let essence = essence.to_ascii_lowercase();
    essence == "application/json"
        || essence
            .strip_prefix("application/")
            .is_some_and(|sub| sub.len() > "+json".len() && sub.ends_with("+json"))
}

/// Reads a JSON document into `T`, naming the place and the expectation of a mismatch.
fn json_body<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    use serde_json::error::Category;
    let mut deserializer = serde_json::Deserializer::from_slice(bytes);
    let value = serde_path_to_error::deserialize(&mut deserializer).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let at = if path == "." {
            String::new()
        } else {
            format!(" at {path}")
        };
        let misfit = |message: String| ApiError::Rejection {
            status: axum::http::StatusCode::UNPROCESSABLE_ENTITY,
            detail: format!("the JSON body does not fit{at}: {message}"),
        };
        match inner.classify() {
            Category::Data => misfit(domain_words(&inner.to_string())),
            // serde_json reports a value of the wrong kind where an enum's string is expected
            // (`{"joins": 3}`) as a syntax error; the document is JSON all the same.
            _ if serde_json::from_slice::<serde::de::IgnoredAny>(bytes).is_ok() => misfit(format!(
                "a value of the wrong type at line {} column {}",
                inner.line(),
                inner.column()
            )),
            Category::Syntax | Category::Eof | Category::Io => {
                ApiError::BadRequest(format!("the body is not valid JSON: {inner}"))
            }
        }
    })?;
    deserializer
        .end()
        .map_err(|e| ApiError::BadRequest(format!("the body is not valid JSON: {e}")))?;
    Ok(value)
}

/// Rewrites serde's message for a value of the wrong type into the words of a JSON document:
/// serde names the Rust type it wanted (`expected struct LimitsDoc`, `expected f64`, `expected
/// u64`) and calls an object a `map`, an array a `sequence` and null a `unit value`.
pub fn domain_words(message: &str) -> String {
    let (head, tail) = match message.split_once(", expected ") {
        Some((head, tail)) => (head, Some(tail)),
        None => (message, None),
    };
    let head = match head.strip_prefix("invalid type: ") {
        Some(found) => format!("invalid type: {}", json_kind(found)),
        None => head.to_string(),
    };
    let Some(tail) = tail else { return head };
    // The expectation runs to serde_json's position (` at line L column C`), if any.
    let (expected, position) = match tail.find(" at line ") {
        Some(i) => tail.split_at(i),
        None => (tail, ""),
    };
    format!("{head}, expected {}{position}", expected_words(expected))
}

fn json_kind(found: &str) -> String {
    match found {
        "map" => "an object".into(),
        "sequence" => "an array".into(),
        "unit value" => "null".into(),
        other => other.to_string(),
    }
}

fn expected_words(expected: &str) -> String {
    let word = expected.split_whitespace().next().unwrap_or("");
    match word {
        "struct" | "map" | "a map" => "a JSON object".into(),
        "enum" => "one of the values the documentation lists".into(),
        "tuple" | "sequence" => "a JSON array".into(),
        "f32" | "f64" => "a number".into(),
        "u8" | "u16" | "u32" | "u64" | "u128" | "usize" => "a non-negative integer".into(),
        "i8" | "i16" | "i32" | "i64" | "i128" | "isize" => "an integer".into(),
        "char" => "a single character".into(),
        "option" => "a value or null".into(),
        _ if expected == "a sequence" => "a JSON array".into(),
        _ if expected == "a map" => "a JSON object".into(),
        _ => expected.to_string(),
    }
}

/// A query string read into `T`, with problem+json rejections (400) naming the parameter
/// ([`query_rejection`]). A parameter whose percent-decoded bytes are not UTF-8 (`station=%FF`)
/// never gets here: [`utf8_query`] refuses it before any handler, where the form decoder would
/// replace them with U+FFFD.
#[derive(Debug, Clone, Copy, Default, FromRequestParts)]
#[from_request(via(axum::extract::Query), rejection(ApiError))]
pub struct AppQuery<T>(pub T);

/// axum's query rejection in the API's words.
pub fn query_rejection(rejection: axum::extract::rejection::QueryRejection) -> ApiError {
    let text = rejection.body_text();
    let what = text
        .strip_prefix("Failed to deserialize query string: ")
        .unwrap_or(&text);
    ApiError::BadRequest(format!("invalid query parameter {}", domain_words(what)))
}

/// The route layer that refuses, with a 400 naming the parameter, a query string with a name
/// or value that does not percent-decode to UTF-8: every query parameter of the API is text.
pub async fn utf8_query(
    req: Request,
    next: axum::middleware::Next,
) -> Result<axum::response::Response, ApiError> {
    check_query_utf8(req.uri().query().unwrap_or_default())?;
    Ok(next.run(req).await)
}

/// Every name and value of a query string percent-decodes to UTF-8.
fn check_query_utf8(query: &str) -> Result<(), ApiError> {
    for pair in query.split('&').filter(|p| !p.is_empty()) {
        let (name, value) = pair.split_once('=').unwrap_or((pair, ""));
        let name_bytes = percent_decode(name);
        let Ok(name_text) = std::str::from_utf8(&name_bytes) else {
            return Err(ApiError::BadRequest(format!(
                "the query parameter name {name:?} is not UTF-8 once percent-decoded"
            )));
        };
        if std::str::from_utf8(&percent_decode(value)).is_err() {
            return Err(ApiError::BadRequest(format!(
                "query parameter {name_text}: the value {value:?} is not UTF-8 once percent-decoded"
            )));
        }
    }
    Ok(())
}

/// `%XX` to the byte XX (a `%` without two hex digits stays as it is, as the form decoder does).
fn percent_decode(text: &str) -> Vec<u8> {
    let bytes = text.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        let hex = |b: u8| (b as char).to_digit(16);
        if bytes[i] == b'%'
            && let (Some(hi), Some(lo)) = (
                bytes.get(i + 1).copied().and_then(hex),
                bytes.get(i + 2).copied().and_then(hex),
            )
        {
            out.push((hi * 16 + lo) as u8);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    out
}

/// `axum::extract::Path` with problem+json rejections in the API's words
/// ([`path_rejection`]). A numeric parameter is read as a named field of a struct (e.g.
/// [`SessionPath`]), so that a rejection can name it.
#[derive(Debug, Clone, Copy, Default, FromRequestParts)]
#[from_request(via(axum::extract::Path), rejection(ApiError))]
pub struct AppPath<T>(pub T);

/// `/sessions/{id}...`.
#[derive(Debug, Deserialize)]
pub struct SessionPath {
    pub id: i64,
}

/// `/devices/{serial}/coefficients/versions/{version}...`.
#[derive(Debug, Deserialize)]
pub struct VersionPath {
    pub serial: String,
    pub version: i64,
}

/// axum's path rejection, whose own text names the Rust type (`to a \`i64\``), in the API's
/// words.
pub fn path_rejection(rejection: axum::extract::rejection::PathRejection) -> ApiError {
    use axum::extract::path::ErrorKind;
    use axum::extract::rejection::PathRejection;
    let PathRejection::FailedToDeserializePathParams(e) = rejection else {
        return ApiError::Rejection {
            status: rejection.status(),
            detail: rejection.body_text(),
        };
    };
    let (key, value, expected_type) = match e.kind() {
        ErrorKind::ParseErrorAtKey {
            key,
            value,
            expected_type,
        } => (Some(key.as_str()), value, expected_type),
        ErrorKind::ParseError {
            value,
            expected_type,
        }
        | ErrorKind::ParseErrorAtIndex {
            value,
            expected_type,
            ..
        } => (None, value, expected_type),
        _ => {
            return ApiError::BadRequest(format!(
                "invalid path parameters: {}",
                domain_words(&e.body_text())
            ));
        }
    };
    let key = key.map(|k| format!(" `{k}`")).unwrap_or_default();
    ApiError::BadRequest(format!(
        "path parameter{key}: `{value}` is not {}",
        path_type_words(expected_type)
    ))
}

/// A path parameter's Rust type as the API describes it.
fn path_type_words(rust_type: &str) -> &'static str {
    match rust_type {
        "i64" | "i32" | "u64" | "u32" | "usize" => "an integer (e.g. 7)",
        _ => "of the expected form",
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
            .service
            .inflight()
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
                state
                    .service
                    .inflight()
                    .reserve(&mut reservation, more)
                    .await?;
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

pub use crate::service::values::{SERIAL_PATTERN, Serial, label_pattern};

/// Parses a path serial, reporting the rule broken as 400.
pub fn serial(raw: &str) -> Result<Serial, ApiError> {
    Serial::parse(raw).map_err(ApiError::BadRequest)
}
