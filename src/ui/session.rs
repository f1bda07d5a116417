//! Dashboard sign-in: a token is given once, on the sign-in form; the session (caller, CSRF
//! token, expiry) is kept in the database ([`crate::service::signin`]), so every replica serves a
//! signed-in browser, and the browser keeps a random id in a cookie that is `HttpOnly`,
//! `SameSite=Strict`, `Path=/ui` and `Secure` when the request came over TLS (as a
//! TLS-terminating proxy says with `X-Forwarded-Proto: https`).
//!
//! Only `qa` and `admin` tokens may sign in. A session lasts [`SESSION_TTL`] and ends at sign-out;
//! the token behind it is read again with the session on every page, so revoking it ends the
//! session at once. Sessions are capped per token (a sign-in evicts only its own token's oldest)
//! and in all, and sign-in is rate-limited per address and per token
//! ([`crate::service::signin`]).

use super::UiState;
use crate::auth::Role;
use crate::http::auth::Caller;
use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use axum::http::{HeaderMap, HeaderValue, header};
use std::sync::Arc;

pub use crate::service::signin::{MAX_SESSIONS, SESSION_TTL};

pub const COOKIE: &str = "gyrocal_session";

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
        let signed_in = ui
            .app
            .service
            .dashboard_session(&id)
            .await
            .map_err(|e| NotSignedIn::Failed(e.into()))?
            .ok_or(NotSignedIn::SignIn)?;
        Ok(Viewer {
            caller: signed_in.caller,
            csrf: signed_in.csrf,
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
