//! QA queries: the RMS history of versions (JSON or CSV) and per model and station summaries.

use super::AppState;
use super::error::{ApiError, Problem};
use super::extract::{AppQuery, label, serial};
use super::types::{AxisRmsDoc, VersionStatus};
use crate::store::{HistoryFilter, HistoryRow};
use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(rms_history))
        .routes(routes!(summary))
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum AxisParam {
    X,
    Y,
    Z,
}

/// Filters of the QA queries. Times are RFC 3339 UTC (`2026-12-12T00:00:00Z`) or dates
/// (`2026-12-12`), compared with the version's creation time; `to` is exclusive. `model` is the
/// model a version was judged by.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct QaFilter {
    #[param(pattern = "^[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}$")]
    pub serial: Option<String>,
    #[param(
        max_length = 128,
        pattern = "^[^\\u0000-\\u001F\\u007F-\\u009F\\u061C\\u200E\\u200F\\u202A-\\u202E\\u2066-\\u2069]*$"
    )]
    pub model: Option<String>,
    #[param(
        max_length = 128,
        pattern = "^[^\\u0000-\\u001F\\u007F-\\u009F\\u061C\\u200E\\u200F\\u202A-\\u202E\\u2066-\\u2069]*$"
    )]
    pub station: Option<String>,
    #[param(pattern = "^[0-9]{4}-[0-9]{2}-[0-9]{2}[0-9T:.Z]{0,20}$")]
    pub from: Option<String>,
    #[param(pattern = "^[0-9]{4}-[0-9]{2}-[0-9]{2}[0-9T:.Z]{0,20}$")]
    pub to: Option<String>,
    /// Only this axis (default: all three).
    #[param(inline)]
    pub axis: Option<AxisParam>,
}

/// Paging of the history, read from the same query string as its [`QaFilter`].
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct Paging {
    /// Page size, 1 to 1000 (default 100).
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<i64>,
    /// Rows to skip (default 0).
    #[param(minimum = 0)]
    pub offset: Option<i64>,
}

/// One version in the history.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct HistoryItem {
    pub serial: String,
    /// The model whose acceptance limits judged the version (the device's model then, which
    /// may differ from its model now).
    pub model: Option<String>,
    pub station: Option<String>,
    pub operator: Option<String>,
    pub version: i64,
    pub session_id: i64,
    pub created_at: String,
    pub status: VersionStatus,
    /// Per axis (`x`, `y`, `z`; only the requested one with `axis`).
    pub axes: BTreeMap<String, AxisRmsDoc>,
}

/// A page of the history.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct HistoryPage {
    /// Rows matching the filters, over all pages.
    pub total: i64,
    pub limit: i64,
    pub offset: i64,
    pub items: Vec<HistoryItem>,
}

fn check_time(name: &str, v: Option<String>) -> Result<Option<String>, ApiError> {
    let Some(v) = v else { return Ok(None) };
    let b = v.as_bytes();
    let date_ok = b.len() >= 10
        && b[..4].iter().all(u8::is_ascii_digit)
        && b[4] == b'-'
        && b[5..7].iter().all(u8::is_ascii_digit)
        && b[7] == b'-'
        && b[8..10].iter().all(u8::is_ascii_digit);
    let rest_ok = b.len() <= 30
        && b[10.min(b.len())..]
            .iter()
            .all(|c| c.is_ascii_digit() || matches!(c, b'T' | b':' | b'.' | b'Z'));
    if date_ok && rest_ok {
        Ok(Some(v))
    } else {
        Err(ApiError::BadRequest(format!(
            "{name} must be an RFC 3339 UTC time like 2026-12-12T00:00:00Z or a date like 2026-12-12"
        )))
    }
}

fn filter(q: QaFilter, limit: i64, offset: i64) -> Result<HistoryFilter, ApiError> {
    Ok(HistoryFilter {
        serial: match q.serial {
            Some(s) => Some(serial(&s)?.as_str().to_string()),
            None => None,
        },
        model: label("model", q.model)?,
        station: label("station", q.station)?,
        from: check_time("from", q.from)?,
        to: check_time("to", q.to)?,
        limit,
        offset,
    })
}

/// The axes a query asks for (all three, or only `axis`): each one's index in `[x, y, z]` and
/// its name.
fn wanted_axes(axis: Option<AxisParam>) -> impl Iterator<Item = (usize, &'static str)> {
    [
        ("x", AxisParam::X),
        ("y", AxisParam::Y),
        ("z", AxisParam::Z),
    ]
    .into_iter()
    .enumerate()
    .filter(move |(_, (_, a))| axis.is_none_or(|want| want == *a))
    .map(|(i, (name, _))| (i, name))
}

fn axes_of(row: &HistoryRow, axis: Option<AxisParam>) -> BTreeMap<String, AxisRmsDoc> {
    wanted_axes(axis)
        .map(|(i, name)| (name.to_string(), row.rms[i].into()))
        .collect()
}

fn wants_csv(headers: &HeaderMap) -> bool {
    headers
        .get(header::ACCEPT)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.to_ascii_lowercase().contains("text/csv"))
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// RMS history of coefficient-set versions, paginated; CSV with `Accept: text/csv`.
#[utoipa::path(get, path = "/qa/rms-history", tag = "qa",
    params(QaFilter, Paging),
    responses(
        (status = 200, description = "A page of versions with their per-axis RMS, oldest first; as CSV (one line per version and axis) with Accept: text/csv",
            content(
                (HistoryPage = "application/json"),
                (String = "text/csv", example = "serial,model,station,operator,version,session_id,created_at,status,axis,rms_raw_dps,rms_stage1_dps,rms_stage2_dps,reduction_pct\n")
            ),
            headers(("X-Total-Count" = i64, description = "Rows matching the filters"))),
        (status = 400, description = "Invalid filter", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn rms_history(
    State(app): State<AppState>,
    AppQuery(q): AppQuery<QaFilter>,
    AppQuery(page): AppQuery<Paging>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let limit = page.limit.unwrap_or(100);
    let offset = page.offset.unwrap_or(0);
    if !(1..=1000).contains(&limit) {
        return Err(ApiError::BadRequest("limit must be from 1 to 1000".into()));
    }
    if offset < 0 {
        return Err(ApiError::BadRequest("offset must be 0 or more".into()));
    }
    let axis = q.axis;
    let (rows, total) = app.repo.history(&filter(q, limit, offset)?).await?;
    let total_header = [("x-total-count", total.to_string())];
    if wants_csv(&headers) {
        let mut out = String::from(
            "serial,model,station,operator,version,session_id,created_at,status,axis,rms_raw_dps,rms_stage1_dps,rms_stage2_dps,reduction_pct\n",
        );
        for row in &rows {
            let status = match VersionStatus::of(row.active, row.rejected) {
                VersionStatus::Active => "active",
                VersionStatus::Inactive => "inactive",
                VersionStatus::Rejected => "rejected",
            };
            for (name, rms) in axes_of(row, axis) {
                out.push_str(&format!(
                    "{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
                    csv_field(&row.serial),
                    csv_field(row.model.as_deref().unwrap_or("")),
                    csv_field(row.station.as_deref().unwrap_or("")),
                    csv_field(row.operator.as_deref().unwrap_or("")),
                    row.version,
                    row.session_id,
                    row.created_at,
                    status,
                    name,
                    rms.rms_raw_dps,
                    rms.rms_stage1_dps,
                    rms.rms_stage2_dps,
                    rms.reduction_pct
                ));
            }
        }
        return Ok((
            [(header::CONTENT_TYPE, "text/csv; charset=utf-8".to_string())],
            total_header,
            out,
        )
            .into_response());
    }
    let items = rows
        .iter()
        .map(|row| HistoryItem {
            serial: row.serial.clone(),
            model: row.model.clone(),
            station: row.station.clone(),
            operator: row.operator.clone(),
            version: row.version,
            session_id: row.session_id,
            created_at: row.created_at.clone(),
            status: VersionStatus::of(row.active, row.rejected),
            axes: axes_of(row, axis),
        })
        .collect();
    Ok((
        total_header,
        Json(HistoryPage {
            total,
            limit,
            offset,
            items,
        }),
    )
        .into_response())
}

/// Mean, median and 95th percentile (nearest rank) of a figure.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct Stats {
    pub mean: f64,
    pub median: f64,
    pub p95: f64,
}

/// Statistics of one axis over a group's versions.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct AxisSummary {
    pub rms_stage1_dps: Stats,
    pub rms_stage2_dps: Stats,
    pub reduction_pct: Stats,
}

/// One model and station.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct SummaryGroup {
    /// The model the group's versions were judged by.
    pub model: Option<String>,
    pub station: Option<String>,
    /// Coefficient-set versions in the group.
    pub versions: usize,
    /// Distinct devices in the group.
    pub devices: usize,
    /// Versions within the model's acceptance limits (yield = passed / versions).
    pub passed: usize,
    /// Versions rejected by the acceptance limits.
    pub failed: usize,
    pub axes: BTreeMap<String, AxisSummary>,
}

fn stats(mut v: Vec<f64>) -> Stats {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return Stats {
            mean: 0.0,
            median: 0.0,
            p95: 0.0,
        };
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    };
    let rank = ((0.95 * n as f64).ceil() as usize).clamp(1, n);
    Stats {
        mean,
        median,
        p95: v[rank - 1],
    }
}

/// Per model and station: counts, yield and the mean, median and 95th percentile of stage-1 and
/// stage-2 RMS and of the reduction, per axis, over all versions matching the filters.
///
/// Yield: `passed` versions were within the model's acceptance limits, `failed` were rejected.
#[utoipa::path(get, path = "/qa/summary", tag = "qa",
    params(QaFilter),
    responses(
        (status = 200, description = "One group per model and station", body = Vec<SummaryGroup>),
        (status = 400, description = "Invalid filter", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn summary(
    State(app): State<AppState>,
    AppQuery(q): AppQuery<QaFilter>,
) -> Result<Json<Vec<SummaryGroup>>, ApiError> {
    let axis = q.axis;
    let (rows, _) = app.repo.history(&filter(q, i64::MAX, 0)?).await?;
    let mut groups: BTreeMap<(Option<String>, Option<String>), Vec<&HistoryRow>> = BTreeMap::new();
    for row in &rows {
        groups
            .entry((row.model.clone(), row.station.clone()))
            .or_default()
            .push(row);
    }
    let out = groups
        .into_iter()
        .map(|((model, station), rows)| {
            let devices = rows
                .iter()
                .map(|r| r.serial.as_str())
                .collect::<std::collections::BTreeSet<_>>()
                .len();
            let axes = wanted_axes(axis)
                .map(|(i, name)| {
                    let col = |f: fn(&crate::store::AxisRms) -> f64| {
                        stats(rows.iter().map(|r| f(&r.rms[i])).collect())
                    };
                    (
                        name.to_string(),
                        AxisSummary {
                            rms_stage1_dps: col(|r| r.rms_stage1_dps),
                            rms_stage2_dps: col(|r| r.rms_stage2_dps),
                            reduction_pct: col(|r| r.reduction_pct),
                        },
                    )
                })
                .collect();
            SummaryGroup {
                model,
                station,
                versions: rows.len(),
                devices,
                passed: rows.iter().filter(|r| !r.rejected).count(),
                failed: rows.iter().filter(|r| r.rejected).count(),
                axes,
            }
        })
        .collect();
    Ok(Json(out))
}
