//! The registry of device models (`service::models`): listed for QA, registered by admins. An
//! upload, or a device's model change, may name only a registered model; an unregistered one
//! is 422 naming the closest registered names.

use super::AppState;
use super::auth::Caller;
use super::error::{ApiError, Problem};
use super::extract::AppPath;
use crate::service::Label;
use crate::store::ModelRecord;
use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list_models))
        .routes(routes!(register_model))
}

/// A registered device model.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"name": "MG-300", "registered_at": "2026-12-24T09:00:00.000Z",
    "registered_by": "admin-1", "has_limits": true}))]
pub struct ModelInfo {
    pub name: String,
    pub registered_at: String,
    /// The name of the token that registered it (`migration`: in use when models came to be
    /// registered).
    pub registered_by: String,
    /// Acceptance limits are set for it (`GET /models/{model}/limits`); without them every
    /// successful fit of the model passes.
    pub has_limits: bool,
}

impl From<ModelRecord> for ModelInfo {
    fn from(m: ModelRecord) -> Self {
        ModelInfo {
            name: m.name,
            registered_at: m.registered_at,
            registered_by: m.registered_by,
            has_limits: m.has_limits,
        }
    }
}

/// Every registered device model, by name, with whether it has acceptance limits.
#[utoipa::path(get, path = "/models", tag = "limits",
    responses((status = 200, description = "The registered models, by name", body = Vec<ModelInfo>)))]
pub async fn list_models(State(app): State<AppState>) -> Result<Json<Vec<ModelInfo>>, ApiError> {
    let models = app.service.models().await?;
    Ok(Json(models.into_iter().map(ModelInfo::from).collect()))
}

/// Register a device model without acceptance limits (`PUT /models/{model}/limits` registers one
/// with them). Idempotent: a registered model is answered as it is. A name that looks like a
/// registered model's (the same UTS #39 confusable skeleton, or the same when lower-cased:
/// `LIM‐300` with U+2010 beside `LIM-300`, `mg-300` beside `MG-300`) is refused, naming it.
#[utoipa::path(put, path = "/models/{model}", tag = "limits",
    params(("model" = String, Path, min_length = 1, max_length = 128, description = "Device model or part number")),
    responses(
        (status = 201, description = "Registered now", body = ModelInfo),
        (status = 200, description = "Registered before; nothing changed", body = ModelInfo),
        (status = 400, description = "Invalid model name", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The name looks like a registered model's, which the detail names", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn register_model(
    State(app): State<AppState>,
    AppPath(raw): AppPath<String>,
    caller: Caller,
) -> Result<(StatusCode, Json<ModelInfo>), ApiError> {
    let model = Label::required("model", raw)?;
    let registration = app.service.register_model(&caller, &model).await?;
    let status = if registration.created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    Ok((status, Json(registration.record.into())))
}
