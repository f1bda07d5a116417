//! QA queries: the RMS history of versions (JSON or CSV) and per model and station summaries.

use super::AppState;
use super::error::{ApiError, Problem};
use super::extract::{AppQuery, serial};
use super::types::{AxisRmsDoc, VerdictDoc, VersionStatus};
use crate::service::qa::{Page, QaQuery, wanted_axes};
use crate::service::{Label, QaTime};
use crate::store::{HistoryRow, Verdict};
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

pub use crate::service::qa::Axis as AxisParam;
pub use crate::service::qa::{AxisSummary, Stats, SummaryGroup};

/// Filters of the QA queries. Times are RFC 3339 UTC (`2026-12-12T00:00:00Z`) or dates
/// (`2026-12-12`), compared with the version's creation time; `to` is exclusive. `model` is the
/// model a version was judged by.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct QaFilter {
    pub serial: Option<String>,
    #[param(max_length = 128)]
    pub model: Option<String>,
    #[param(max_length = 128)]
    pub station: Option<String>,
    #[param(
        pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])(T([01][0-9]|2[0-3]):[0-5][0-9]:[0-5][0-9](\\.[0-9]{1,9})?(Z|[+-]([01][0-9]|2[0-3]):[0-5][0-9]))?$"
    )]
    pub from: Option<String>,
    #[param(
        pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])(T([01][0-9]|2[0-3]):[0-5][0-9]:[0-5][0-9](\\.[0-9]{1,9})?(Z|[+-]([01][0-9]|2[0-3]):[0-5][0-9]))?$"
    )]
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
    /// `passed`, `rejected`, or `not_judged` (no model: no limits judged it).
    pub verdict: VerdictDoc,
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

/// The query's filters in the service's terms, each parsed once.
fn query(q: QaFilter) -> Result<QaQuery, ApiError> {
    let time = |name: &str, v: Option<String>| -> Result<Option<QaTime>, ApiError> {
        Ok(v.map(|v| QaTime::parse(name, &v)).transpose()?)
    };
    Ok(QaQuery {
        serial: q.serial.as_deref().map(serial).transpose()?,
        model: Label::parse("model", q.model)?,
        station: Label::parse("station", q.station)?,
        from: time("from", q.from)?,
        to: time("to", q.to)?,
    })
}

fn axes_of(row: &HistoryRow, axis: Option<AxisParam>) -> BTreeMap<String, AxisRmsDoc> {
    wanted_axes(axis)
        .map(|(i, name)| (name.to_string(), row.rms[i].into()))
        .collect()
}

/// A text cell of a CSV export as a spreadsheet must read it: as text. OWASP's rule against
/// CSV injection: a cell that begins with `=`, `+`, `-`, `@`, a tab or a carriage return is
/// read as a formula (`=cmd|' /C calc'!A0` as a station's name), so unless it is a number
/// (`-1.5` stays one) it gets a leading `'`, which spreadsheets show as text and do not
/// display. Quoting is the `csv` crate's.
pub fn neutralised(cell: &str) -> std::borrow::Cow<'_, str> {
    let formula_like = cell.starts_with(['=', '+', '-', '@', '\t', '\r']);
    if formula_like && !cell.parse::<f64>().is_ok_and(f64::is_finite) {
        std::borrow::Cow::Owned(format!("'{cell}"))
    } else {
        std::borrow::Cow::Borrowed(cell)
    }
}

/// The history rows as CSV, one line per version and axis.
fn history_csv(rows: &[HistoryRow], axis: Option<AxisParam>) -> Result<Vec<u8>, ApiError> {
    let mut out = csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new());
    let failed = |e: csv::Error| ApiError::Internal(Box::new(e));
    out.write_record(HISTORY_CSV_HEADER.split(','))
        .map_err(failed)?;
    for row in rows {
        let status = match VersionStatus::of(row.active, row.rejected) {
            VersionStatus::Active => "active",
            VersionStatus::Inactive => "inactive",
            VersionStatus::Rejected => "rejected",
        };
        for (name, rms) in axes_of(row, axis) {
            let text = |s: Option<&str>| neutralised(s.unwrap_or("")).into_owned();
            out.write_record([
                text(Some(&row.serial)),
                text(row.model.as_deref()),
                text(row.station.as_deref()),
                text(row.operator.as_deref()),
                row.version.to_string(),
                row.session_id.to_string(),
                row.created_at.clone(),
                status.to_string(),
                name,
                rms.rms_raw_dps.to_string(),
                rms.rms_stage1_dps.to_string(),
                rms.rms_stage2_dps.to_string(),
                rms.reduction_pct.to_string(),
            ])
            .map_err(failed)?;
        }
    }
    out.into_inner()
        .map_err(|e| ApiError::Internal(Box::new(e.into_error())))
}

const HISTORY_CSV_HEADER: &str = "serial,model,station,operator,version,session_id,created_at,\
    status,axis,rms_raw_dps,rms_stage1_dps,rms_stage2_dps,reduction_pct";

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
    let page = Page::new(page.limit, page.offset)?;
    let (limit, offset) = (page.limit, page.offset);
    let axis = q.axis;
    let (rows, total) = app.service.rms_history(&query(q)?, page).await?;
    let total_header = [("x-total-count", total.to_string())];
    if super::negotiate::wants_csv(&headers) {
        let out = history_csv(&rows, axis)?;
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
            verdict: Verdict::of(row.model.as_deref(), row.rejected).into(),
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
    Ok(Json(app.service.qa_summary(&query(q)?, axis).await?))
}

#[cfg(test)]
mod tests {
    use super::neutralised;

    #[test]
    fn formula_cells_are_text_and_numbers_stay_numbers() {
        for (cell, written) in [
            ("=cmd|' /C calc'!A0", "'=cmd|' /C calc'!A0"),
            ("@SUM(A1)", "'@SUM(A1)"),
            ("+x", "'+x"),
            ("-x", "'-x"),
            ("\tx", "'\tx"),
            ("\rx", "'\rx"),
            ("-inf", "'-inf"),
            ("-NaN", "'-NaN"),
            ("-5", "-5"),
            ("+1.5", "+1.5"),
            ("-2e-3", "-2e-3"),
            ("st1", "st1"),
            ("", ""),
        ] {
            assert_eq!(neutralised(cell), written, "{cell:?}");
        }
    }
}
