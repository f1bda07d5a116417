//! The page shell: navigation, the signed-in user, sign-out, and the headers every page gets.

use super::session::Viewer;
use crate::http::Problem;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use maud::{DOCTYPE, Markup, html};

/// Scripts and styles from this server only; no framing; forms post only here.
const CSP: &str = "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; \
                   object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'self'";

fn shell(viewer: Option<&Viewer>, title: &str, body: Markup) -> Markup {
    html! {
        (DOCTYPE)
        html lang="en" {
            head {
                meta charset="utf-8";
                meta name="viewport" content="width=device-width, initial-scale=1";
                title { (title) " · gyrocal" }
                link rel="icon" href="data:,";
                link rel="stylesheet" href="/ui/assets/uPlot-1.6.32.min.css";
                link rel="stylesheet" href="/ui/assets/dashboard.css";
                script src="/ui/assets/uPlot-1.6.32.min.js" defer {}
                script src="/ui/assets/dashboard.js" defer {}
            }
            body {
                a.skip href="#main" { "Skip to content" }
                header.top {
                    strong { "gyrocal QA" }
                    @if let Some(v) = viewer {
                        nav aria-label="Main" {
                            ul {
                                li { a href="/ui/" { "Fleet" } }
                            }
                        }
                        form.inline role="search" method="get" action="/ui/" {
                            label for="nav-search" { "Serial" }
                            input #nav-search type="search" name="search" placeholder="serial or prefix" maxlength="64";
                            button type="submit" { "Search" }
                        }
                        div.who {
                            span { (v.caller.name) " (" (v.caller.role) ")" }
                            form method="post" action="/ui/logout" {
                                input type="hidden" name="csrf" value=(v.csrf);
                                button.secondary type="submit" { "Sign out" }
                            }
                        }
                    }
                }
                main #main tabindex="-1" { (body) }
            }
        }
    }
}

fn with_headers(status: StatusCode, markup: Markup) -> Response {
    let mut response = (status, markup.into_string()).into_response();
    let h = response.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/html; charset=utf-8"),
    );
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("same-origin"),
    );
    response
}

/// A page for a signed-in viewer.
pub fn page(viewer: &Viewer, title: &str, body: Markup) -> Response {
    with_headers(StatusCode::OK, shell(Some(viewer), title, body))
}

/// A page without a viewer (sign-in), with its status.
pub fn public(status: StatusCode, title: &str, body: Markup) -> Response {
    with_headers(status, shell(None, title, body))
}

pub fn error(problem: &Problem) -> Response {
    let status = StatusCode::from_u16(problem.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
    with_headers(
        status,
        shell(
            None,
            &problem.title,
            html! {
                h1 { (problem.title) }
                p.error { (problem.detail) }
                p { a href="/ui/" { "Back to the fleet" } }
            },
        ),
    )
}

/// Formats a number for tables: up to `digits` significant digits, no exponent for ordinary
/// magnitudes.
pub fn num(v: f64, digits: usize) -> String {
    if !v.is_finite() {
        return "—".into();
    }
    if v == 0.0 {
        return "0".into();
    }
    let magnitude = v.abs().log10().floor() as i32;
    if !(-4..=6).contains(&magnitude) {
        return format!("{v:.*e}", digits.saturating_sub(1));
    }
    let decimals = (digits as i32 - 1 - magnitude).max(0) as usize;
    format!("{v:.decimals$}")
}
