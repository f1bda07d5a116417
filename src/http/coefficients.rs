//! Coefficient sets: the active one (the device fetch, cached, with a strong ETag), all
//! versions, one version, activation.

use super::AppState;
use super::auth::Caller;
use super::error::{ApiError, Problem};
use super::extract::{AppPath, VersionPath, serial};
use super::types::{SignedVersionDoc, VersionBody, VersionDoc, VersionSummary};
use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(active))
        .routes(routes!(list_versions))
        .routes(routes!(get_version))
        .routes(routes!(activate))
}

fn etag_matches(headers: &HeaderMap, etag: &str) -> bool {
    headers
        .get_all(header::IF_NONE_MATCH)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(str::trim)
        .any(|tag| tag == "*" || tag.strip_prefix("W/").unwrap_or(tag) == etag)
}

/// Get the active coefficient set: what a device fetches at provisioning.
///
/// Signed with the server's Ed25519 key (public key at `/api/v1/signing-key`). JSON by default,
/// with the signature in `signature`; `Accept: application/octet-stream` gives the signed binary
/// form of docs/firmware-format.md. Each representation has its own ETag (`Vary: Accept`).
#[utoipa::path(get, path = "/devices/{serial}/coefficients", tag = "coefficients",
    params(
        ("serial" = String, Path, description = "Device serial number"),
        ("If-None-Match" = Option<String>, Header, description = "ETag of the set the device has"),
        ("Accept" = Option<String>, Header, description = "`application/octet-stream` for the binary form; JSON otherwise")
    ),
    responses(
        (status = 200, description = "The active version with its coefficient set, signed",
            content((SignedVersionDoc = "application/json"), (Vec<u8> = "application/octet-stream")),
            headers(("ETag" = String, description = "Strong validator of this representation"),
                    ("Vary" = String, description = "`accept`"))),
        (status = 304, description = "The device already has this set (If-None-Match matched)"),
        (status = 400, description = "Invalid serial number", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown device", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn active(
    State(app): State<AppState>,
    AppPath(raw): AppPath<String>,
    // The whole request rather than a `HeaderMap`, which would be a copy of every header.
    request: axum::extract::Request,
) -> Result<Response, ApiError> {
    let headers = request.headers();
    let entry = app.service.active_set(&serial(&raw)?).await?;
    let (rendered, content_type) = super::negotiate::representation(&entry, headers);
    let etag = rendered.etag.to_str().unwrap_or("");
    let vary = (header::VARY, axum::http::HeaderValue::from_static("accept"));
    // A device may keep the set, but asks again each time (If-None-Match): never a stale one
    // from a cache.
    let revalidate = (
        header::CACHE_CONTROL,
        axum::http::HeaderValue::from_static("private, no-cache"),
    );
    if etag_matches(headers, etag) {
        return Ok((
            StatusCode::NOT_MODIFIED,
            [(header::ETAG, rendered.etag.clone()), vary, revalidate],
        )
            .into_response());
    }
    Ok((
        [
            (
                header::CONTENT_TYPE,
                axum::http::HeaderValue::from_static(content_type),
            ),
            (header::ETAG, rendered.etag.clone()),
            vary,
            revalidate,
        ],
        rendered.body.clone(),
    )
        .into_response())
}

/// List all versions of a device with their metrics and status.
#[utoipa::path(get, path = "/devices/{serial}/coefficients/versions", tag = "coefficients",
    params(("serial" = String, Path, description = "Device serial number")),
    responses(
        (status = 200, description = "All versions, oldest first", body = Vec<VersionSummary>),
        (status = 400, description = "Invalid serial number", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown device", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn list_versions(
    State(app): State<AppState>,
    AppPath(raw): AppPath<String>,
) -> Result<Json<Vec<VersionSummary>>, ApiError> {
    let versions = app.service.versions(&serial(&raw)?).await?;
    Ok(Json(versions.iter().map(VersionSummary::from).collect()))
}

/// Get one version with its coefficient set.
#[utoipa::path(get, path = "/devices/{serial}/coefficients/versions/{version}", tag = "coefficients",
    params(
        ("serial" = String, Path, description = "Device serial number"),
        ("version" = i64, Path, description = "Version number, from 1")
    ),
    responses(
        (status = 200, description = "The version with its coefficient set", body = VersionDoc),
        (status = 400, description = "Invalid serial number or version", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown device or version", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn get_version(
    State(app): State<AppState>,
    AppPath(VersionPath {
        serial: raw,
        version,
    }): AppPath<VersionPath>,
) -> Result<Response, ApiError> {
    let v = app.service.version(&serial(&raw)?, version).await?;
    Ok(Json(VersionBody::of(&v)?).into_response())
}

/// Make a version the active one (roll back or forward). Audited.
#[utoipa::path(post, path = "/devices/{serial}/coefficients/versions/{version}/activate", tag = "coefficients",
    params(
        ("serial" = String, Path, description = "Device serial number"),
        ("version" = i64, Path, description = "Version number, from 1")
    ),
    responses(
        (status = 200, description = "The version, now active", body = VersionSummary),
        (status = 400, description = "Invalid serial number or version", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown device or version", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The version was rejected by the acceptance limits and cannot be activated", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn activate(
    State(app): State<AppState>,
    AppPath(VersionPath {
        serial: raw,
        version,
    }): AppPath<VersionPath>,
    caller: Caller,
) -> Result<Json<VersionSummary>, ApiError> {
    let active = app
        .service
        .activate(&caller, &serial(&raw)?, version)
        .await?;
    Ok(Json(VersionSummary::from(&active.version)))
}
