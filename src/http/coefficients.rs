//! Coefficient sets: the active one (the device fetch, cached, with a strong ETag), all
//! versions, one version, activation.

use super::AppState;
use super::auth::Caller;
use super::cache::CachedActive;
use super::devices::unknown;
use super::error::{ApiError, Problem};
use super::extract::{AppPath, serial};
use super::types::{SignedVersionDoc, VersionDoc, VersionSummary, version_json};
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
        ("serial" = String, Path, pattern = "^[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}$", description = "Device serial number"),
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
    let serial = serial(&raw)?;
    let entry = match app.cache.get(serial.as_str()) {
        Some(entry) => entry,
        None => {
            let active = app
                .repo
                .active_version(serial.as_str())
                .await?
                .ok_or_else(|| unknown(serial.as_str()))?;
            app.cache.put(
                serial.as_str(),
                CachedActive::render(&active, &app.signing_key)?,
            )
        }
    };
    let (rendered, content_type) = super::negotiate::representation(&entry, headers);
    let etag = rendered.etag.to_str().unwrap_or("");
    let vary = (header::VARY, axum::http::HeaderValue::from_static("accept"));
    if etag_matches(headers, etag) {
        return Ok((
            StatusCode::NOT_MODIFIED,
            [(header::ETAG, rendered.etag.clone()), vary],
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
        ],
        rendered.body.clone(),
    )
        .into_response())
}

/// List all versions of a device with their metrics and status.
#[utoipa::path(get, path = "/devices/{serial}/coefficients/versions", tag = "coefficients",
    params(("serial" = String, Path, pattern = "^[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}$", description = "Device serial number")),
    responses(
        (status = 200, description = "All versions, oldest first", body = Vec<VersionSummary>),
        (status = 400, description = "Invalid serial number", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown device", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn list_versions(
    State(app): State<AppState>,
    AppPath(raw): AppPath<String>,
) -> Result<Json<Vec<VersionSummary>>, ApiError> {
    let serial = serial(&raw)?;
    let versions = app.repo.versions(serial.as_str()).await?;
    if versions.is_empty() && app.repo.device(serial.as_str()).await?.is_none() {
        return Err(unknown(serial.as_str()));
    }
    Ok(Json(versions.iter().map(VersionSummary::from).collect()))
}

/// Get one version with its coefficient set.
#[utoipa::path(get, path = "/devices/{serial}/coefficients/versions/{version}", tag = "coefficients",
    params(
        ("serial" = String, Path, pattern = "^[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}$", description = "Device serial number"),
        ("version" = i64, Path, description = "Version number, from 1")
    ),
    responses(
        (status = 200, description = "The version with its coefficient set", body = VersionDoc),
        (status = 400, description = "Invalid serial number or version", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown device or version", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn get_version(
    State(app): State<AppState>,
    AppPath((raw, version)): AppPath<(String, i64)>,
) -> Result<Response, ApiError> {
    let serial = serial(&raw)?;
    let v = app
        .repo
        .version(serial.as_str(), version)
        .await?
        .ok_or_else(|| no_version(serial.as_str(), version))?;
    Ok((
        [(header::CONTENT_TYPE, "application/json")],
        version_json(&v),
    )
        .into_response())
}

fn no_version(serial: &str, version: i64) -> ApiError {
    ApiError::NotFound(format!("device {serial:?} has no version {version}"))
}

/// Make a version the active one (roll back or forward). Audited.
#[utoipa::path(post, path = "/devices/{serial}/coefficients/versions/{version}/activate", tag = "coefficients",
    params(
        ("serial" = String, Path, pattern = "^[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}$", description = "Device serial number"),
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
    AppPath((raw, version)): AppPath<(String, i64)>,
    caller: Caller,
) -> Result<Json<VersionSummary>, ApiError> {
    let serial = serial(&raw)?;
    let active = crate::service::dashboard::activation::activate(
        app.repo.as_ref(),
        &app.cache,
        &app.signing_key,
        serial.as_str(),
        version,
        &caller.name,
    )
    .await?;
    Ok(Json(VersionSummary::from(&active.version)))
}
