//! The QA dashboard: server-rendered pages (maud templates, checked at compile time) under
//! `/ui/`, with charts drawn in the browser by the vendored uPlot. Every asset is embedded in the
//! binary. Pages get their data from [`crate::service::dashboard`], never from the repository.
//!
//! docs/dashboard.md describes the pages, sign-in and the choices made.

mod assets;
mod chart;
mod layout;
mod pages;
mod session;

use crate::http::{ApiError, AppState};
use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::response::Redirect;
use axum::routing::get;

pub use session::{COOKIE, MAX_SESSIONS, SESSION_TTL};

/// The largest form the dashboard accepts (sign-in, activation, limits): 16 KiB.
pub const FORM_LIMIT: usize = 16 * 1024;

/// What the dashboard's handlers reach: the application (whose service keeps the sign-in
/// sessions).
#[derive(Clone)]
pub struct UiState {
    pub app: AppState,
}

/// The dashboard's routes (`/` and `/ui/...`), ready to merge into the application's router.
pub fn router(app: AppState) -> Router<AppState> {
    let ui = UiState { app };
    let pages = Router::new()
        .route("/ui/", get(pages::fleet::page))
        .route(
            "/ui/login",
            get(pages::signin::form).post(pages::signin::sign_in),
        )
        .route("/ui/logout", axum::routing::post(pages::signin::sign_out))
        .route("/ui/assets/{name}", get(assets::asset))
        .route("/ui/devices/{serial}", get(pages::device::page))
        .route(
            "/ui/devices/{serial}/versions/{version}",
            get(pages::version::page),
        )
        .route(
            "/ui/devices/{serial}/versions/{version}/activate",
            get(pages::device::confirm).post(pages::device::activate),
        )
        .route(
            "/ui/devices/{serial}/versions/{version}/certificate",
            get(pages::certificate::page),
        )
        .route(
            "/ui/devices/{serial}/versions/{version}/compare",
            get(pages::version::compare),
        )
        // coefficients.json, coefficients.bin (the static routes above take precedence)
        .route(
            "/ui/devices/{serial}/versions/{version}/{file}",
            get(pages::downloads::coefficients),
        )
        .route(
            "/ui/devices/{serial}/sessions/{id}/raw",
            get(pages::downloads::raw),
        )
        .route("/ui/stations/{station}", get(pages::station::page))
        .route(
            "/ui/models/{model}/limits",
            get(pages::limits::page).post(pages::limits::save),
        )
        .layer(DefaultBodyLimit::max(FORM_LIMIT))
        .with_state(ui);
    pages
        .route("/", get(|| async { Redirect::to("/ui/") }))
        .route("/ui", get(|| async { Redirect::to("/ui/") }))
}

/// An error as a page: its status, title and detail (internal details logged, not shown).
pub(crate) fn error_page(error: ApiError) -> axum::response::Response {
    if let ApiError::Internal(detail) = &error {
        tracing::error!(error = %detail, "dashboard page failed");
    }
    let problem = error.problem();
    layout::error(&problem)
}
