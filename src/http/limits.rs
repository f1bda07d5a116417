//! Acceptance limits per device model: set by admins, read by QA. Uploads and refits are judged
//! against the limits of the device's model ([`crate::calib::acceptance`]).

use super::AppState;
use super::auth::Caller;
use super::error::{ApiError, Problem};
use super::extract::{AppJson, AppPath};
use crate::calib::acceptance::Limits;
use crate::service::Label;
use crate::service::limits::StoredLimits;
use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(get_limits, put_limits))
        .routes(routes!(limits_history))
}

/// Acceptance limits; each optional, each applied to every axis. A fit outside any of them is
/// stored as a `rejected` version and never served to a device.
#[derive(Clone, Debug, Default, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields, expecting = "an object of acceptance limits")]
#[schema(example = json!({"max_rms_stage2_dps": 0.2, "max_abs_bias_dps": 1.0,
    "min_scale_factor": 0.98, "max_scale_factor": 1.02, "max_nonlinearity_ppm": 2000.0,
    "min_reduction_pct": 20.0}))]
pub struct LimitsDoc {
    /// Largest stage-2 RMS error, deg/s.
    #[schema(minimum = 0.0)]
    pub max_rms_stage2_dps: Option<f64>,
    /// Largest |bias|, deg/s.
    #[schema(minimum = 0.0)]
    pub max_abs_bias_dps: Option<f64>,
    /// Smallest scale factor.
    #[schema(minimum = 0.0)]
    pub min_scale_factor: Option<f64>,
    /// Largest scale factor.
    #[schema(minimum = 0.0)]
    pub max_scale_factor: Option<f64>,
    /// Largest stage-2 scale-factor nonlinearity, ppm of full scale.
    #[schema(minimum = 0.0)]
    pub max_nonlinearity_ppm: Option<f64>,
    /// Smallest reduction of the RMS error by stage 2, percent.
    pub min_reduction_pct: Option<f64>,
}

impl From<LimitsDoc> for Limits {
    fn from(d: LimitsDoc) -> Self {
        Limits {
            max_rms_stage2_dps: d.max_rms_stage2_dps,
            max_abs_bias_dps: d.max_abs_bias_dps,
            min_scale_factor: d.min_scale_factor,
            max_scale_factor: d.max_scale_factor,
            max_nonlinearity_ppm: d.max_nonlinearity_ppm,
            min_reduction_pct: d.min_reduction_pct,
        }
    }
}

impl From<Limits> for LimitsDoc {
    fn from(l: Limits) -> Self {
        LimitsDoc {
            max_rms_stage2_dps: l.max_rms_stage2_dps,
            max_abs_bias_dps: l.max_abs_bias_dps,
            min_scale_factor: l.min_scale_factor,
            max_scale_factor: l.max_scale_factor,
            max_nonlinearity_ppm: l.max_nonlinearity_ppm,
            min_reduction_pct: l.min_reduction_pct,
        }
    }
}

/// A model's limits with who set them when.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct ModelLimitsDoc {
    pub model: String,
    pub limits: LimitsDoc,
    pub updated_at: String,
    /// The name of the token that set them.
    pub updated_by: String,
}

fn doc(stored: StoredLimits) -> ModelLimitsDoc {
    ModelLimitsDoc {
        model: stored.record.model,
        limits: stored.limits.into(),
        updated_at: stored.record.updated_at,
        updated_by: stored.record.updated_by,
    }
}

/// Get a model's acceptance limits.
#[utoipa::path(get, path = "/models/{model}/limits", tag = "limits",
    params(("model" = String, Path, min_length = 1, max_length = 128, description = "Device model or part number")),
    responses(
        (status = 200, description = "The model's limits", body = ModelLimitsDoc),
        (status = 400, description = "Invalid model name", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No limits are set for this model (every fit passes)", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn get_limits(
    State(app): State<AppState>,
    AppPath(raw): AppPath<String>,
) -> Result<Json<ModelLimitsDoc>, ApiError> {
    let model = Label::required("model", raw)?;
    Ok(Json(doc(app.service.limits(&model).await?)))
}

/// Set (replace) a model's acceptance limits. Later uploads and refits are judged by them. A
/// model not registered yet is registered with them, unless its name looks like a registered
/// model's.
#[utoipa::path(put, path = "/models/{model}/limits", tag = "limits",
    params(("model" = String, Path, min_length = 1, max_length = 128, description = "Device model or part number")),
    request_body(content = LimitsDoc, content_type = "application/json"),
    responses(
        (status = 200, description = "The limits, now in force", body = ModelLimitsDoc),
        (status = 400, description = "Invalid model name or limits", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Body is not application/json", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "A new model whose name looks like a registered model's (the same confusable skeleton, or the same when lower-cased; the detail names it)", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Body is not a limits object", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn put_limits(
    State(app): State<AppState>,
    AppPath(raw): AppPath<String>,
    caller: Caller,
    AppJson(body): AppJson<LimitsDoc>,
) -> Result<Json<ModelLimitsDoc>, ApiError> {
    let model = Label::required("model", raw)?;
    let stored = app
        .service
        .set_limits(model, Limits::from(body), &caller.name)
        .await?;
    Ok(Json(doc(stored)))
}

/// Every change of a model's acceptance limits, newest first (the first is in force): who set
/// which limits when. At most 1,000; empty if none were ever set.
#[utoipa::path(get, path = "/models/{model}/limits/history", tag = "limits",
    params(("model" = String, Path, min_length = 1, max_length = 128, description = "Device model or part number")),
    responses(
        (status = 200, description = "The changes, newest first", body = Vec<ModelLimitsDoc>),
        (status = 400, description = "Invalid model name", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn limits_history(
    State(app): State<AppState>,
    AppPath(raw): AppPath<String>,
) -> Result<Json<Vec<ModelLimitsDoc>>, ApiError> {
    let model = Label::required("model", raw)?;
    let changes = app.service.limits_history(&model).await?;
    Ok(Json(changes.into_iter().map(doc).collect()))
}
