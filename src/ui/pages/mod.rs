//! One module per page.

pub mod certificate;
pub mod device;
pub mod downloads;
pub mod fleet;
pub mod limits;
pub mod signin;
pub mod station;
pub mod version;

use super::session::{self, Viewer};
use crate::http::ApiError;
use crate::http::extract::Serial;
use axum::http::HeaderMap;

/// A dashboard form body. A body that is not such a form is answered with the error page of
/// its status (415, 422, ...), never axum's plain-text rejection; every form's `csrf` field is
/// `#[serde(default)]`, so a post without it reaches [`form_from_session`] and gets the 403
/// page.
pub struct PageForm<T>(pub T);

impl<T, S> axum::extract::FromRequest<S> for PageForm<T>
where
    T: serde::de::DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = axum::response::Response;

    async fn from_request(req: axum::extract::Request, state: &S) -> Result<Self, Self::Rejection> {
        match axum::Form::<T>::from_request(req, state).await {
            Ok(axum::Form(value)) => Ok(PageForm(value)),
            Err(rejection) => Err(super::error_page(ApiError::Rejection {
                status: rejection.status(),
                detail: rejection.body_text(),
            })),
        }
    }
}

/// A serial number from the path, checked as the API checks it.
pub fn serial(raw: &str) -> Result<Serial, ApiError> {
    crate::http::extract::serial(raw)
}

/// `/ui/devices/{serial}`, with the serial escaped for a URL path.
pub fn device_href(serial: &str) -> String {
    format!("/ui/devices/{}", escape_path(serial))
}

pub fn version_href(serial: &str, version: i64) -> String {
    format!("{}/versions/{version}", device_href(serial))
}

/// `/ui/models/{model}/limits`: the model's acceptance limits.
pub fn limits_href(model: &str) -> String {
    format!("/ui/models/{}/limits", escape_path(model))
}

/// A state-changing form must carry the session's CSRF token and come from our own pages.
pub fn form_from_session(viewer: &Viewer, headers: &HeaderMap, csrf: &str) -> Result<(), ApiError> {
    if session::csrf_ok(viewer, csrf) && session::same_origin(headers) {
        Ok(())
    } else {
        Err(ApiError::Forbidden(
            "the form's CSRF token does not match this session; reload the page".into(),
        ))
    }
}

/// Refuses a viewer without the role admin; `what` says what they tried ("activating a version").
pub fn admin_only(viewer: &Viewer, what: &str) -> Result<(), ApiError> {
    if viewer.is_admin() {
        Ok(())
    } else {
        Err(ApiError::Forbidden(format!(
            "{what} needs the role admin; you are signed in as {} with the role {}",
            viewer.caller.name, viewer.caller.role
        )))
    }
}

pub fn station_href(station: &str) -> String {
    format!("/ui/stations/{}", escape_path(station))
}

/// Percent-encodes everything but unreserved characters (RFC 3986).
pub fn escape_path(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'.' | b'_' | b'~') {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}
