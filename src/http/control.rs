//! The control charts of a station as JSON (the dashboard draws the same data).

use super::AppState;
use super::error::{ApiError, Problem};
use super::extract::{AppPath, AppQuery};
use crate::service::dashboard::control::{ControlChart, ControlQuery, control_chart};
use axum::Json;
use axum::extract::State;
use serde::Deserialize;
use utoipa::IntoParams;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(station_control))
}

#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ControlParams {
    /// The model charted (default: the model of the station's most recent version).
    #[param(max_length = 128)]
    pub model: Option<String>,
    /// Points (the first ones) the centre line and limits come from: 5 to 200, default 20.
    #[param(minimum = 5, maximum = 200)]
    pub baseline: Option<usize>,
    /// Recent points judged for drift against the other stations: 5 to 200, default 30.
    #[param(minimum = 5, maximum = 200)]
    pub window: Option<usize>,
}

/// Shewhart control charts of a station for one model: the scale factor (`M[a][a]`), bias and
/// stage-2 RMS of each axis over its sessions (one point per session, the version first fitted
/// from it; the last 200), with the centre line and ±3σ limits from the first `baseline` points
/// (σ from the mean moving range), the points breaking Western Electric rules 1 to 4, and the
/// drift of the last `window` points from the other stations' devices of the model (their last 200; medians,
/// z above 4 is drifting).
#[utoipa::path(get, path = "/qa/stations/{station}/control", tag = "qa",
    params(
        ("station" = String, Path, max_length = 128, description = "Station name, as uploads give it"),
        ControlParams
    ),
    responses(
        (status = 200, description = "The station's control charts, with flags and the drift verdict", body = ControlChart),
        (status = 400, description = "Invalid station, model, baseline or window", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "The station has no versions", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn station_control(
    State(app): State<AppState>,
    AppPath(station): AppPath<String>,
    AppQuery(p): AppQuery<ControlParams>,
) -> Result<Json<ControlChart>, ApiError> {
    let q = ControlQuery::parse(&station, p.model, p.baseline, p.window)?;
    Ok(Json(control_chart(&app.service, &q).await?))
}
