//! Devices: listing, one device, its audit trail, and its model (set by an admin).
//!
//! A device's model decides which acceptance limits judge its fits. It is set when the device is
//! first seen (the `model` of its first upload that names one) or by an admin with
//! `PUT /devices/{serial}/model`; an upload never changes it. Model names are matched exactly,
//! case included: `MG-300` and `mg-300` are two models.

use super::AppState;
use super::auth::Caller;
use super::error::{ApiError, Problem};
use super::extract::{AppJson, AppPath, serial};
use crate::service::Label;
use crate::store::{AuditEvent, Device};
use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

#[derive(Serialize, ToSchema)]
#[schema(example = json!({"serial": "GYRO-0001", "model": "MG-300", "revision": "B",
    "first_seen": "2026-12-12T15:17:16.123Z", "active_version": 2, "versions": 2, "sessions": 2}))]
pub struct DeviceDoc {
    pub serial: String,
    /// Model or part number: whose acceptance limits judge the device's fits.
    pub model: Option<String>,
    pub revision: Option<String>,
    pub first_seen: String,
    /// The version the device gets.
    pub active_version: Option<i64>,
    /// Number of coefficient-set versions.
    pub versions: i64,
    /// Number of sessions uploaded.
    pub sessions: i64,
}

impl From<Device> for DeviceDoc {
    fn from(d: Device) -> Self {
        DeviceDoc {
            serial: d.serial,
            model: d.model,
            revision: d.revision,
            first_seen: d.first_seen,
            active_version: d.active_version,
            versions: d.versions,
            sessions: d.sessions,
        }
    }
}

/// Something that was uploaded, fitted or activated.
#[derive(Serialize, ToSchema)]
pub struct AuditEventDoc {
    pub id: i64,
    pub at: String,
    pub actor: String,
    /// `upload`, `fit`, `activate` or `model` (an admin set the device's model).
    pub action: String,
    pub serial: String,
    pub session_id: Option<i64>,
    pub version: Option<i64>,
    /// What changed, for `model`: e.g. `model "MG-300" -> "MG-400"`.
    pub detail: Option<String>,
}

impl From<AuditEvent> for AuditEventDoc {
    fn from(e: AuditEvent) -> Self {
        AuditEventDoc {
            id: e.id,
            at: e.at,
            actor: e.actor,
            action: e.action,
            serial: e.serial,
            session_id: e.session_id,
            version: e.version,
            detail: e.detail,
        }
    }
}

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list_devices))
        .routes(routes!(get_device))
        .routes(routes!(device_audit))
        .routes(routes!(put_model))
}

/// The body of `PUT /devices/{serial}/model`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields, expecting = "an object with the member `model`")]
#[schema(example = json!({"model": "MG-300"}))]
pub struct ModelDoc {
    /// The device's model or part number, a registered one (`GET /models`); matched exactly
    /// (after NFC).
    #[schema(min_length = 1, max_length = 128)]
    pub model: String,
}

/// Set (or change) a device's model: later uploads and refits are judged by that model's
/// acceptance limits, and an upload naming another model is refused (409).
///
/// A device not seen yet is created with it, so its model is fixed before its first upload.
/// Versions stored earlier keep the model they were judged by (QA counts them under it). A
/// change is audited (`model`, with the old and the new model).
#[utoipa::path(put, path = "/devices/{serial}/model", tag = "devices",
    params(("serial" = String, Path, description = "Device serial number")),
    request_body(content = ModelDoc, content_type = "application/json"),
    responses(
        (status = 200, description = "The device, with its model", body = DeviceDoc),
        (status = 400, description = "Invalid serial number, model or JSON", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Body is not application/json", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Body is not an object with a `model` string, or the model is not registered (`unregistered-model`, naming the closest registered models; nothing written)", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn put_model(
    State(app): State<AppState>,
    AppPath(raw): AppPath<String>,
    caller: Caller,
    AppJson(body): AppJson<ModelDoc>,
) -> Result<Json<DeviceDoc>, ApiError> {
    let serial = serial(&raw)?;
    let model = Label::required("model", body.model)?;
    let device = app.service.set_model(&caller, &serial, &model).await?;
    Ok(Json(device.into()))
}

/// List all devices.
#[utoipa::path(get, path = "/devices", tag = "devices",
    responses((status = 200, description = "All devices, by serial", body = Vec<DeviceDoc>)))]
pub async fn list_devices(State(app): State<AppState>) -> Result<Json<Vec<DeviceDoc>>, ApiError> {
    let devices = app.service.devices().await?;
    Ok(Json(devices.into_iter().map(DeviceDoc::from).collect()))
}

/// Get one device.
#[utoipa::path(get, path = "/devices/{serial}", tag = "devices",
    params(("serial" = String, Path, description = "Device serial number")),
    responses(
        (status = 200, description = "The device", body = DeviceDoc),
        (status = 400, description = "Invalid serial number", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown device", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn get_device(
    State(app): State<AppState>,
    AppPath(raw): AppPath<String>,
) -> Result<Json<DeviceDoc>, ApiError> {
    let device = app.service.device(&serial(&raw)?).await?;
    Ok(Json(device.into()))
}

/// The audit trail of one device: who uploaded, fitted and activated what, and when.
#[utoipa::path(get, path = "/devices/{serial}/audit", tag = "devices",
    params(("serial" = String, Path, description = "Device serial number")),
    responses(
        (status = 200, description = "Audit events, oldest first", body = Vec<AuditEventDoc>),
        (status = 400, description = "Invalid serial number", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown device", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn device_audit(
    State(app): State<AppState>,
    AppPath(raw): AppPath<String>,
) -> Result<Json<Vec<AuditEventDoc>>, ApiError> {
    let events = app.service.audit(&serial(&raw)?).await?;
    Ok(Json(events.into_iter().map(AuditEventDoc::from).collect()))
}
