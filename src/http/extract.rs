//! Extractors whose rejections are [`ApiError`]s, and request-level domain types.

use super::AppState;
use super::error::ApiError;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::request::Parts;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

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

/// A query string read into `T`, with problem+json rejections (400) naming the parameter. A
/// parameter whose percent-decoded bytes are not UTF-8 (`station=%FF`) is refused here, before
/// the form decoder would replace them with U+FFFD.
#[derive(Debug, Clone, Copy, Default)]
pub struct AppQuery<T>(pub T);

impl<T, S> FromRequestParts<S> for AppQuery<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        check_query_utf8(parts.uri.query().unwrap_or_default())?;
        match axum::extract::Query::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Query(value)) => Ok(AppQuery(value)),
            Err(rejection) => {
                let text = rejection.body_text();
                let what = text
                    .strip_prefix("Failed to deserialize query string: ")
                    .unwrap_or(&text);
                Err(ApiError::BadRequest(format!(
                    "invalid query parameter {}",
                    domain_words(what)
                )))
            }
        }
    }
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
        use axum::extract::path::ErrorKind;
        use axum::extract::rejection::PathRejection;
        match axum::extract::Path::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Path(value)) => Ok(AppPath(value)),
            // axum's own text names the Rust type (`to a \`i64\``): say it in the API's words.
            Err(PathRejection::FailedToDeserializePathParams(e)) => {
                let (key, value, expected_type) = match e.kind() {
                    ErrorKind::ParseErrorAtKey {
                        key,
                        value,
                        expected_type,
                    } => (Some(key.clone()), value, expected_type),
                    ErrorKind::ParseError {
                        value,
                        expected_type,
                    }
                    | ErrorKind::ParseErrorAtIndex {
                        value,
                        expected_type,
                        ..
                    } => (param_named_by(parts, value).await, value, expected_type),
                    _ => {
                        return Err(ApiError::BadRequest(format!(
                            "invalid path parameters: {}",
                            domain_words(&e.body_text())
                        )));
                    }
                };
                let key = key.map(|k| format!(" `{k}`")).unwrap_or_default();
                Err(ApiError::BadRequest(format!(
                    "path parameter{key}: `{value}` is not {}",
                    path_type_words(expected_type)
                )))
            }
            Err(other) => Err(other.into()),
        }
    }
}

/// The name of the path parameter holding `value` (a single parameter's rejection names none).
async fn param_named_by(parts: &mut Parts, value: &str) -> Option<String> {
    let params = axum::extract::RawPathParams::from_request_parts(parts, &())
        .await
        .ok()?;
    params
        .iter()
        .find(|(_, v)| *v == value)
        .map(|(k, _)| k.to_string())
}

/// A path parameter's Rust type as the API describes it.
fn path_type_words(rust_type: &str) -> &'static str {
    match rust_type {
        "i64" | "i32" | "u64" | "u32" | "usize" => "an integer (e.g. 7)",
        _ => "of the expected form",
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

/// The JSON Schema pattern of a [`label`]: no control characters (C0, DEL, C1) and no
/// bidirectional controls ([`is_bidi_control`]).
pub const LABEL_PATTERN: &str =
    "^[^\\u0000-\\u001F\\u007F-\\u009F\\u061C\\u200E\\u200F\\u202A-\\u202E\\u2066-\\u2069]*$";

/// Unicode's Bidi_Control characters: the marks ALM, LRM and RLM (U+061C, U+200E, U+200F), the
/// embeddings and overrides LRE, RLE, PDF, LRO, RLO (U+202A-U+202E) and the isolates LRI, RLI,
/// FSI, PDI (U+2066-U+2069). In a label they make text display as other text (`st1` + RLO +
/// `7` looks like another station in a report), and no station, operator or model name needs
/// them.
pub fn is_bidi_control(c: char) -> bool {
    matches!(c, '\u{061C}' | '\u{200E}' | '\u{200F}' | '\u{202A}'..='\u{202E}' | '\u{2066}'..='\u{2069}')
}

/// A free-text label (station, operator, model, revision): at most 128 characters, no control
/// characters, no bidirectional controls.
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
        Some(v) => match v.chars().find(|&c| is_bidi_control(c)) {
            Some(c) => Err(ApiError::BadRequest(format!(
                "{name} contains U+{:04X}, a bidirectional control character, which can make \
                 it display as other text",
                c as u32
            ))),
            None => Ok(Some(v)),
        },
    }
}
