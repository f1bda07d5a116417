//! Sign-in with a token (once), sign-out.

use super::super::UiState;
use super::super::layout;
use super::super::session::{self, Viewer, cookie};
use crate::auth::Role;
use axum::Form;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Redirect, Response};
use maud::html;
use serde::Deserialize;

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
    token: String,
}

pub async fn sign_in(
    State(ui): State<UiState>,
    headers: HeaderMap,
    Form(form): Form<SignIn>,
) -> Response {
    if !session::same_origin(&headers) {
        return render(
            StatusCode::FORBIDDEN,
            Some("The form came from another site."),
        );
    }
    let token = form.token.trim();
    let caller = match ui.app.service.authenticate(token).await {
        Ok(c) => c,
        Err(e) => return super::super::error_page(e.into()),
    };
    let Some(caller) = caller else {
        return render(
            StatusCode::UNAUTHORIZED,
            Some("That token is unknown or revoked."),
        );
    };
    if !matches!(caller.role, Role::Qa | Role::Admin) {
        return render(
            StatusCode::FORBIDDEN,
            Some(&format!(
                "A {} token cannot sign in to the dashboard; use a qa or admin token.",
                caller.role
            )),
        );
    }
    let (id, _csrf) = match ui.app.service.open_dashboard_session(&caller).await {
        Ok(session) => session,
        Err(e) => return super::super::error_page(e.into()),
    };
    tracing::info!(actor = %caller.name, "dashboard sign-in");
    (
        [(header::SET_COOKIE, cookie(Some(&id), &headers))],
        Redirect::to("/ui/"),
    )
        .into_response()
}

#[derive(Deserialize)]
pub struct SignOut {
    csrf: String,
}

pub async fn sign_out(
    State(ui): State<UiState>,
    viewer: Viewer,
    headers: HeaderMap,
    Form(form): Form<SignOut>,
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
