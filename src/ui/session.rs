//! Dashboard sign-in: a token is given once, on the sign-in form; the server keeps the session
//! (caller, CSRF token, expiry) in memory and the browser a random id in a cookie that is
//! `HttpOnly`, `SameSite=Strict`, `Path=/ui` and `Secure` when the request came over TLS (as a
//! TLS-terminating proxy says with `X-Forwarded-Proto: https`).
//!
//! Only `qa` and `admin` tokens may sign in. A session lasts [`SESSION_TTL`] and ends at sign-out;
//! the token behind it is looked up again on every page (through the token cache), so revoking
//! it ends the session within the cache's TTL. At most [`MAX_SESSIONS`] sessions are kept: the
//! one closest to expiry is dropped for a new one.

use super::UiState;
use crate::auth::Role;
use crate::http::auth::Caller;
use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use axum::http::{HeaderMap, HeaderValue, header};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub const COOKIE: &str = "gyrocal_session";
/// How long a dashboard session lasts after sign-in.
pub const SESSION_TTL: Duration = Duration::from_secs(8 * 3600);
/// Sessions kept at once.
pub const MAX_SESSIONS: usize = 10_000;

#[derive(Clone)]
struct Entry {
    /// The token that signed in, kept only as a secret to look it up again (never shown).
    token: String,
    csrf: String,
    expires: Instant,
}

/// The signed-in user of a page.
#[derive(Clone, Debug)]
pub struct Viewer {
    pub caller: Arc<Caller>,
    pub csrf: String,
}

impl Viewer {
    pub fn is_admin(&self) -> bool {
        self.caller.role == Role::Admin
    }
}

#[derive(Default)]
pub struct Sessions {
    map: Mutex<HashMap<String, Entry>>,
}

fn random_hex() -> Option<String> {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes).ok()?;
    Some(crate::hex::encode(&bytes))
}

impl Sessions {
    /// A new session for `token`: its id and CSRF token (`None`: no OS random source).
    pub fn create(&self, token: &str) -> Option<(String, String)> {
        let id = random_hex()?;
        let csrf = random_hex()?;
        let now = Instant::now();
        if let Ok(mut map) = self.map.lock() {
            map.retain(|_, e| e.expires > now);
            if map.len() >= MAX_SESSIONS
                && let Some(oldest) = map
                    .iter()
                    .min_by_key(|(_, e)| e.expires)
                    .map(|(k, _)| k.clone())
            {
                map.remove(&oldest);
            }
            map.insert(
                id.clone(),
                Entry {
                    token: token.to_string(),
                    csrf: csrf.clone(),
                    expires: now + SESSION_TTL,
                },
            );
        }
        Some((id, csrf))
    }

    fn get(&self, id: &str) -> Option<Entry> {
        let map = self.map.lock().ok()?;
        map.get(id).filter(|e| e.expires > Instant::now()).cloned()
    }

    pub fn remove(&self, id: &str) {
        if let Ok(mut map) = self.map.lock() {
            map.remove(id);
        }
    }
}

/// The session id in the request's cookie.
pub fn session_id(headers: &HeaderMap) -> Option<String> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == COOKIE)
        .map(|(_, v)| v.to_string())
        .filter(|v| v.len() == 64 && v.bytes().all(|b| b.is_ascii_hexdigit()))
}

fn over_tls(headers: &HeaderMap) -> bool {
    headers
        .get("x-forwarded-proto")
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("https"))
}

/// The `Set-Cookie` value that keeps `id` (or, with `None`, clears the cookie).
pub fn cookie(id: Option<&str>, request: &HeaderMap) -> HeaderValue {
    let secure = if over_tls(request) { "; Secure" } else { "" };
    let text = match id {
        Some(id) => format!(
            "{COOKIE}={id}; Path=/ui; HttpOnly; SameSite=Strict; Max-Age={}{secure}",
            SESSION_TTL.as_secs()
        ),
        None => format!("{COOKIE}=; Path=/ui; HttpOnly; SameSite=Strict; Max-Age=0{secure}"),
    };
    HeaderValue::from_str(&text).unwrap_or(HeaderValue::from_static("gyrocal_session="))
}

/// Why a page has no viewer.
pub enum NotSignedIn {
    /// Send the browser to the sign-in page.
    SignIn,
    /// The store failed while checking the token.
    Failed(crate::http::ApiError),
}

impl FromRequestParts<UiState> for Viewer {
    type Rejection = NotSignedIn;

    async fn from_request_parts(parts: &mut Parts, ui: &UiState) -> Result<Self, Self::Rejection> {
        let id = session_id(&parts.headers).ok_or(NotSignedIn::SignIn)?;
        let entry = ui.sessions.get(&id).ok_or(NotSignedIn::SignIn)?;
        let caller = ui
            .app
            .service
            .authenticate(&entry.token)
            .await
            .map_err(|e| NotSignedIn::Failed(e.into()))?
            .filter(|c| matches!(c.role, Role::Qa | Role::Admin));
        let Some(caller) = caller else {
            ui.sessions.remove(&id);
            return Err(NotSignedIn::SignIn);
        };
        Ok(Viewer {
            caller,
            csrf: entry.csrf,
        })
    }
}

/// Constant-time comparison of a form's CSRF token with the session's.
pub fn csrf_ok(viewer: &Viewer, sent: &str) -> bool {
    let (a, b) = (viewer.csrf.as_bytes(), sent.as_bytes());
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// A state-changing request must come from our own pages: an `Origin` header, when the browser
/// sends one, names this host.
pub fn same_origin(headers: &HeaderMap) -> bool {
    let Some(origin) = headers.get(header::ORIGIN).and_then(|v| v.to_str().ok()) else {
        return true;
    };
    let host = headers
        .get(header::HOST)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    origin
        .split_once("://")
        .is_some_and(|(_, rest)| rest.eq_ignore_ascii_case(host))
}

impl axum::response::IntoResponse for NotSignedIn {
    fn into_response(self) -> axum::response::Response {
        match self {
            NotSignedIn::SignIn => axum::response::Redirect::to("/ui/login").into_response(),
            NotSignedIn::Failed(e) => super::error_page(e),
        }
    }
}
