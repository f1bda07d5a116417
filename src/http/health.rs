//! Liveness and readiness.

use super::AppState;
use super::error::{ApiError, Problem};
use crate::store::StoreError;
use axum::Json;
use axum::extract::State;
use axum::routing::get;
use serde::Serialize;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

#[derive(Serialize, ToSchema)]
#[schema(example = json!({"status": "ok"}))]
pub struct Health {
    /// `ok`.
    pub status: String,
}

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(healthz))
        .routes(routes!(readyz))
}

/// The same two checks at the root, for orchestrators (not in the spec).
pub fn plain_router() -> axum::Router<AppState> {
    axum::Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
}

/// Liveness: the process answers.
#[utoipa::path(get, path = "/healthz", tag = "health",
    responses((status = 200, description = "The server is running", body = Health)))]
pub async fn healthz() -> Json<Health> {
    Json(Health {
        status: "ok".into(),
    })
}

/// Readiness: the database answers and can take a write now.
///
/// The write check takes the locks a write takes and lets them go (SQLite: `BEGIN IMMEDIATE;
/// ROLLBACK`; PostgreSQL: `LOCK TABLE ... IN ROW EXCLUSIVE MODE` rolled back, on a server not in
/// recovery), so a database another process holds locked (or a read-only one) makes the server
/// not ready: the uploads it would take would fail. It waits at most the write busy timeout
/// (2 s).
#[utoipa::path(get, path = "/readyz", tag = "health",
    responses(
        (status = 200, description = "The database is reachable and takes writes", body = Health),
        (status = 503, description = "The database is not reachable, or cannot take a write (locked by another process, read-only); `detail` says which", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn readyz(State(app): State<AppState>) -> Result<Json<Health>, ApiError> {
    match app.service.repository().ping().await {
        Ok(()) => {}
        // The path is the operator's own configuration, not an internal detail.
        Err(e @ (StoreError::FileGone { .. } | StoreError::FileReplaced(_))) => {
            tracing::error!(error = %e, "readiness check failed: the database file");
            return Err(ApiError::Unavailable(format!(
                "{e}; the server still holds the old file open, but a restart would not find the data"
            )));
        }
        Err(e) => {
            tracing::error!(error = %e, "readiness check failed: reading");
            return Err(ApiError::Unavailable(
                "the database is not reachable".into(),
            ));
        }
    }
    match app.service.repository().writable().await {
        Ok(()) => Ok(Json(Health {
            status: "ok".into(),
        })),
        Err(StoreError::Busy(e)) => {
            tracing::warn!(error = %e, "readiness check failed: the database is locked");
            Err(ApiError::Unavailable(format!(
                "the database cannot take a write: another connection has held it locked for \
                 more than {} s, so uploads would fail",
                crate::store::WRITE_BUSY_TIMEOUT.as_secs()
            )))
        }
        Err(e) => {
            tracing::error!(error = %e, "readiness check failed: writing");
            Err(ApiError::Unavailable(
                "the database cannot take a write (e.g. it is read-only); uploads would fail"
                    .into(),
            ))
        }
    }
}
