//! A station's control charts (per model): scale factor, bias and stage-2 RMS of each axis over
//! its sessions, with Shewhart limits from a baseline, Western Electric flags, and the drift of
//! its recent devices against the other stations' devices of the same model.
//!
//! One point per session (the version first fitted from it: refits do not add points), the
//! most recent [`CONTROL_POINTS`] of the station and of the other stations.

use super::{CONTROL_POINTS, coefficient_set};
use crate::calib::axis::Axis;
use crate::qa::control::{self, ControlLimits, Drift, Rule};
use crate::service::Service;
use crate::service::error::ServiceError;
use crate::service::values::Label;
use crate::store::{HistoryFilter, HistoryRow, Repository};
use serde::Serialize;
use std::collections::HashSet;
use utoipa::ToSchema;

/// Default and bounds of the baseline (the first points of the chart).
pub const DEFAULT_BASELINE: usize = 20;
/// Default and bounds of the recent window judged for drift.
pub const DEFAULT_WINDOW: usize = 30;
pub const MAX_WINDOW: usize = 200;

/// What a chart is asked for (already checked).
#[derive(Clone, Debug)]
pub struct ControlQuery {
    pub station: String,
    /// The model (default: the model of the station's most recent version).
    pub model: Option<String>,
    pub baseline: usize,
    pub window: usize,
}

/// One plotted session.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct ControlPoint {
    pub serial: String,
    pub version: i64,
    pub session_id: i64,
    pub created_at: String,
}

/// A point that breaks Western Electric rules.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct Flag {
    /// Index into `points` and `values`.
    pub index: usize,
    pub rules: Vec<Rule>,
}

/// One figure of one axis over the station's points.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct ControlSeries {
    /// `scale_factor` (`M[a][a]`), `bias_dps` or `rms_stage2_dps`.
    pub metric: String,
    /// `x`, `y` or `z`.
    pub axis: String,
    /// One value per point.
    pub values: Vec<f64>,
    /// From the first `baseline` points; `null` with fewer than 5.
    pub limits: Option<ControlLimits>,
    pub flags: Vec<Flag>,
    /// The last `window` points against the other stations' points of the model; `null` with
    /// fewer than 5 of either.
    pub drift: Option<Drift>,
}

/// The station's charts.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct ControlChart {
    pub station: String,
    pub model: Option<String>,
    /// Points the limits come from (the first ones).
    pub baseline: usize,
    /// Recent points judged for drift (the last ones).
    pub window: usize,
    /// Oldest first.
    pub points: Vec<ControlPoint>,
    pub series: Vec<ControlSeries>,
    /// Whether any series of the station drifts from the other stations.
    pub drifting: bool,
    /// Points of the other stations the drift is judged against.
    pub others_points: usize,
}

/// Figures of one point: per metric, per axis.
type Figures = [[f64; 3]; 3];
const METRICS: [&str; 3] = ["scale_factor", "bias_dps", "rms_stage2_dps"];

/// A point's figures: scale factor and bias from the version's columns, or, where a column is
/// empty (a set that did not hold the number as one), from its coefficient set, whose reading
/// names what is wrong with it.
async fn figures(repo: &dyn Repository, row: &HistoryRow) -> Result<Option<Figures>, ServiceError> {
    let stage2 = [0, 1, 2].map(|i| row.rms[i].rms_stage2_dps);
    if let (Some(sx), Some(sy), Some(sz), Some(bx), Some(by), Some(bz)) = (
        row.scale_factor[0],
        row.scale_factor[1],
        row.scale_factor[2],
        row.bias_dps[0],
        row.bias_dps[1],
        row.bias_dps[2],
    ) {
        return Ok(Some([[sx, sy, sz], [bx, by, bz], stage2]));
    }
    let Some(v) = repo.version(&row.serial, row.version).await? else {
        return Ok(None);
    };
    let set = coefficient_set(&v)?;
    let axes = [Axis::X, Axis::Y, Axis::Z];
    Ok(Some([
        axes.map(|a| set.metrics.axes[a].scale_factor),
        axes.map(|a| set.metrics.axes[a].bias_dps),
        stage2,
    ]))
}

/// One row per session: the first version fitted from it.
fn first_per_session(rows: Vec<HistoryRow>) -> Vec<HistoryRow> {
    let mut seen = HashSet::new();
    rows.into_iter()
        .filter(|r| seen.insert(r.session_id))
        .collect()
}

pub async fn control_chart(
    service: &Service,
    q: &ControlQuery,
) -> Result<ControlChart, ServiceError> {
    let repo = service.repository().as_ref();
    let by_station = |model: Option<String>, limit: i64| HistoryFilter {
        station: Some(q.station.clone()),
        model,
        limit,
        ..HistoryFilter::default()
    };
    let model = match &q.model {
        Some(m) => Some(m.clone()),
        None => {
            repo.latest_history(&by_station(None, 1))
                .await?
                .pop()
                .ok_or_else(|| {
                    ServiceError::NotFound(format!("no versions from station {:?}", q.station))
                })?
                .model
        }
    };
    let rows = first_per_session(
        repo.latest_history(&by_station(model.clone(), CONTROL_POINTS))
            .await?,
    );
    let mut points = Vec::with_capacity(rows.len());
    let mut values: Vec<Figures> = Vec::with_capacity(rows.len());
    for row in &rows {
        if let Some(f) = figures(repo, row).await? {
            values.push(f);
            points.push(ControlPoint {
                serial: row.serial.clone(),
                version: row.version,
                session_id: row.session_id,
                created_at: row.created_at.clone(),
            });
        }
    }
    // The other stations' devices of the model; twice the bound, since the station's own rows
    // are among the model's.
    let model_rows = repo
        .latest_history(&HistoryFilter {
            model: model.clone(),
            limit: 2 * CONTROL_POINTS,
            ..HistoryFilter::default()
        })
        .await?;
    let mut others: Vec<Figures> = Vec::new();
    let other_rows: Vec<HistoryRow> = first_per_session(model_rows)
        .into_iter()
        .filter(|r| r.station.as_deref() != Some(q.station.as_str()))
        .collect();
    let skip = other_rows.len().saturating_sub(CONTROL_POINTS as usize);
    for row in &other_rows[skip..] {
        if let Some(f) = figures(repo, row).await? {
            others.push(f);
        }
    }
    let mut series = Vec::with_capacity(9);
    for (m, metric) in METRICS.iter().enumerate() {
        for (a, axis) in ["x", "y", "z"].iter().enumerate() {
            let vals: Vec<f64> = values.iter().map(|f| f[m][a]).collect();
            let other: Vec<f64> = others.iter().map(|f| f[m][a]).collect();
            let limits = control::limits(&vals[..q.baseline.min(vals.len())]);
            let flags = limits
                .map(|l| {
                    control::western_electric(&vals, &l)
                        .into_iter()
                        .enumerate()
                        .filter(|(_, rules)| !rules.is_empty())
                        .map(|(index, rules)| Flag { index, rules })
                        .collect()
                })
                .unwrap_or_default();
            let recent = &vals[vals.len().saturating_sub(q.window)..];
            series.push(ControlSeries {
                metric: metric.to_string(),
                axis: axis.to_string(),
                drift: control::drift(recent, &other),
                values: vals,
                limits,
                flags,
            });
        }
    }
    Ok(ControlChart {
        station: q.station.clone(),
        model,
        baseline: q.baseline,
        window: q.window,
        points,
        drifting: series.iter().any(|s| s.drift.is_some_and(|d| d.drifting)),
        series,
        others_points: others.len(),
    })
}

impl ControlQuery {
    /// Checks a chart's parameters as a client sent them: `station` and `model` as labels of
    /// the API, `baseline` 5 to [`CONTROL_POINTS`] (default [`DEFAULT_BASELINE`]), `window` 5
    /// to [`MAX_WINDOW`] (default [`DEFAULT_WINDOW`]).
    pub fn parse(
        station: &str,
        model: Option<String>,
        baseline: Option<usize>,
        window: Option<usize>,
    ) -> Result<Self, ServiceError> {
        let station = Label::parse("station", Some(station.to_string()))?
            .ok_or_else(|| ServiceError::Invalid("the station is empty".into()))?
            .into_string();
        let model = Label::parse("model", model)?.map(Label::into_string);
        let baseline = baseline.unwrap_or(DEFAULT_BASELINE);
        if !(control::MIN_POINTS..=CONTROL_POINTS as usize).contains(&baseline) {
            return Err(ServiceError::Invalid(format!(
                "baseline must be from {} to {CONTROL_POINTS} points",
                control::MIN_POINTS
            )));
        }
        let window = window.unwrap_or(DEFAULT_WINDOW);
        if !(control::MIN_POINTS..=MAX_WINDOW).contains(&window) {
            return Err(ServiceError::Invalid(format!(
                "window must be from {} to {MAX_WINDOW} points",
                control::MIN_POINTS
            )));
        }
        Ok(ControlQuery {
            station,
            model,
            baseline,
            window,
        })
    }
}
