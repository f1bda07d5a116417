//! Sign-in with a token (once), sign-out.

use super::super::UiState;
use super::super::layout;
use super::super::session::{self, Viewer, cookie};
use super::PageForm;
use crate::service::signin::{FULL_RETRY_AFTER_S, LimitedBy, MAX_SESSIONS, SignInOutcome};
use axum::Extension;
use axum::extract::{ConnectInfo, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Redirect, Response};
use maud::html;
use serde::Deserialize;
use std::net::SocketAddr;

fn render(status: StatusCode, message: Option<&str>) -> Response {
    layout::public(
        status,
        "Sign in",
        html! {
            div.signin {
                h1 { "Sign in to the QA dashboard" }
                @if let Some(m) = message { p.error role="alert" { (m) } }
                form method="post" action="/ui/login" {
                    label for="token" { "API token (role qa or admin)" }
                    input #token type="password" name="token" required autocomplete="off" maxlength="200";
                    button type="submit" { "Sign in" }
                }
                p.muted { "The token is sent once; the browser then keeps only a session cookie." }
            }
        },
    )
}

pub async fn form() -> Response {
    render(StatusCode::OK, None)
}

#[derive(Deserialize)]
pub struct SignIn {
    /// Missing: an empty token, refused as unknown (not the form extractor's plain 422).
    #[serde(default)]
    token: String,
}

pub async fn sign_in(
    State(ui): State<UiState>,
    headers: HeaderMap,
    peer: Option<Extension<ConnectInfo<SocketAddr>>>,
    PageForm(form): PageForm<SignIn>,
) -> Response {
    if !session::same_origin(&headers) {
        return render(
            StatusCode::FORBIDDEN,
            Some("The form came from another site."),
        );
    }
    let client = peer.map(|Extension(ConnectInfo(addr))| addr.ip());
    let outcome = match ui.app.service.sign_in(form.token.trim(), client).await {
        Ok(outcome) => outcome,
        Err(e) => return super::super::error_page(e.into()),
    };
    let (id, caller) = match outcome {
        SignInOutcome::Opened { id, caller } => (id, caller),
        SignInOutcome::UnknownToken => {
            return render(
                StatusCode::UNAUTHORIZED,
                Some("That token is unknown or revoked."),
            );
        }
        SignInOutcome::RoleRefused(role) => {
            return render(
                StatusCode::FORBIDDEN,
                Some(&format!(
                    "A {role} token cannot sign in to the dashboard; use a qa or admin token."
                )),
            );
        }
        SignInOutcome::Limited { per, retry_after_s } => {
            let what = match per {
                LimitedBy::Address => "from this address",
                LimitedBy::Token => "with this token",
            };
            tracing::warn!(per = ?per, retry_after_s, "dashboard sign-in rate-limited");
            return with_retry_after(
                render(
                    StatusCode::TOO_MANY_REQUESTS,
                    Some(&format!(
                        "Too many sign-ins {what}; try again in {retry_after_s} s."
                    )),
                ),
                retry_after_s,
            );
        }
        SignInOutcome::Full => {
            tracing::warn!(
                max = MAX_SESSIONS,
                "dashboard sign-in refused: every session slot is taken"
            );
            return with_retry_after(
                render(
                    StatusCode::SERVICE_UNAVAILABLE,
                    Some(&format!(
                        "The dashboard keeps at most {MAX_SESSIONS} sessions and has them all; try again later."
                    )),
                ),
                FULL_RETRY_AFTER_S,
            );
        }
    };
    tracing::info!(actor = %caller.name, "dashboard sign-in");
    (
        [(header::SET_COOKIE, cookie(Some(&id), &headers))],
        Redirect::to("/ui/"),
    )
        .into_response()
}

fn with_retry_after(mut response: Response, seconds: u64) -> Response {
    response
        .headers_mut()
        .insert(header::RETRY_AFTER, HeaderValue::from(seconds));
    response
}

#[derive(Deserialize)]
pub struct SignOut {
    #[serde(default)]
    csrf: String,
}

pub async fn sign_out(
    State(ui): State<UiState>,
    viewer: Viewer,
    headers: HeaderMap,
    PageForm(form): PageForm<SignOut>,
) -> Response {
    if !session::csrf_ok(&viewer, &form.csrf) || !session::same_origin(&headers) {
        return super::super::error_page(crate::http::ApiError::Forbidden(
            "the form's CSRF token does not match this session".into(),
        ));
    }
    if let Some(id) = session::session_id(&headers)
        && let Err(e) = ui.app.service.close_dashboard_session(&id).await
    {
        return super::super::error_page(e.into());
    }
    (
        [(header::SET_COOKIE, cookie(None, &headers))],
        Redirect::to("/ui/login"),
    )
        .into_response()
}
