//! Fleet: recent uploads, yield per model and station over a period, the stage-2 RMS
//! distribution, and the serial-number search.

use super::super::chart::{self, Chart, Series};
use super::super::layout::{self, num};
use super::super::session::Viewer;
use super::super::{UiState, error_page};
use super::{device_href, limits_href, station_href, version_href};
use crate::http::ApiError;
use crate::service::dashboard::fleet::{FleetQuery, fleet};
use axum::extract::{Query, State};
use axum::response::{IntoResponse, Redirect, Response};
use maud::html;
use serde::Deserialize;

#[derive(Deserialize, Default)]
pub struct Params {
    from: Option<String>,
    to: Option<String>,
    search: Option<String>,
}

/// A date `YYYY-MM-DD` (the form's date input), or nothing.
fn date(name: &str, v: Option<String>) -> Result<Option<String>, ApiError> {
    match v.as_deref().map(str::trim) {
        None | Some("") => Ok(None),
        Some(d)
            if d.len() == 10
                && d.bytes().enumerate().all(|(i, b)| {
                    if i == 4 || i == 7 {
                        b == b'-'
                    } else {
                        b.is_ascii_digit()
                    }
                }) =>
        {
            Ok(Some(d.to_string()))
        }
        Some(_) => Err(ApiError::BadRequest(format!(
            "{name} must be a date like 2026-12-12"
        ))),
    }
}

pub async fn page(State(ui): State<UiState>, viewer: Viewer, Query(p): Query<Params>) -> Response {
    match render(&ui, &viewer, p).await {
        Ok(r) => r,
        Err(e) => error_page(e),
    }
}

async fn render(ui: &UiState, viewer: &Viewer, p: Params) -> Result<Response, ApiError> {
    let search = p
        .search
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty());
    if let Some(s) = &search
        && (s.len() > 64
            || !s
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b)))
    {
        return Err(ApiError::BadRequest(
            "a serial number or prefix has up to 64 letters, digits, '.', '_' or '-'".into(),
        ));
    }
    let q = FleetQuery {
        from: date("from", p.from)?,
        to: date("to", p.to)?,
        search,
    };
    let view = fleet(&ui.app.service, &q).await?;
    if let (Some(exact), Some(matches)) = (&view.exact, &view.matches)
        && matches.len() == 1
    {
        return Ok(Redirect::to(&device_href(exact)).into_response());
    }
    let hist = Chart {
        id: "rms-distribution".into(),
        title: "Distribution of stage-2 RMS (worst axis of each version)".into(),
        x_label: "stage-2 RMS, deg/s (bin start)".into(),
        y_label: "versions".into(),
        x_kind: None,
        y2_label: None,
        x: view.rms.lower_dps.clone(),
        series: vec![Series::line(
            "versions",
            &view
                .rms
                .counts
                .iter()
                .map(|&c| c as f64)
                .collect::<Vec<_>>(),
            "#0b4f8a",
        )],
        markers: vec![],
        bands: vec![],
    };
    let body = html! {
        h1 { "Fleet" }
        form method="get" action="/ui/" aria-label="Period" {
            label for="from" { "From" }
            input #from type="date" name="from" value=[q.from.as_deref()];
            label for="to" { "To (exclusive)" }
            input #to type="date" name="to" value=[q.to.as_deref()];
            button type="submit" { "Show" }
        }
        @if let Some(matches) = &view.matches {
            h2 { "Devices matching " (q.search.as_deref().unwrap_or("")) }
            @if matches.is_empty() { p { "No device has a serial number starting with that." } }
            ul { @for d in matches { li { a href=(device_href(&d.serial)) { (d.serial) } " " span.muted { (d.model.as_deref().unwrap_or("no model")) } } } }
        }
        p { "Yield over all " (view.versions) " versions of the period; distribution over "
            @if view.distributed < view.versions { "its latest " (view.distributed) " (at most " (crate::service::dashboard::FLEET_DISTRIBUTION_ROWS) ")." } @else { "all of them." } }
        h2 { "Yield per model and station" }
        div.scroll { table #yield {
            thead { tr { th { "Model" } th { "Station" } th.num { "Versions" } th.num { "Passed" } th.num { "Failed" } th.num { "Not judged" } th.num { "Yield %" } } }
            tbody { @for y in &view.yields { tr {
                td { @if let Some(m) = &y.model { (m) " (" a href=(limits_href(m)) aria-label={"acceptance limits of " (m)} { "limits" } ")" } @else { span.not-judged { (crate::store::Verdict::NotJudged.label()) } } }
                td { @if let Some(s) = &y.station { a href=(station_href(s)) { (s) } } @else { "—" } }
                td.num { (y.versions) } td.num { (y.passed) } td.num { (y.failed) } td.num { (y.not_judged) }
                td.num { @match y.yield_pct { Some(pct) => { (format!("{pct:.1}")) }, None => { "not judged" } } }
            } } }
        } }
        (chart::render(&hist))
        h2 { "Recent uploads" }
        div.scroll { table #recent {
            thead { tr { th { "When" } th { "Serial" } th { "Version" } th { "Station" } th { "Operator" } th { "Status" } th.num { "Stage-2 RMS x / y / z, deg/s" } } }
            tbody { @for r in &view.recent { tr {
                td { (r.created_at) }
                td { a href=(device_href(&r.serial)) { (r.serial) } }
                td { a href=(version_href(&r.serial, r.version)) { "v" (r.version) } }
                td { @if let Some(s) = &r.station { a href=(station_href(s)) { (s) } } @else { "—" } }
                td { (r.operator.as_deref().unwrap_or("—")) }
                td { @if r.rejected { span.status-rejected { "rejected" } } @else if r.active { span.status-active { "active" } } @else { "inactive" } }
                td.num { (num(r.rms[0].rms_stage2_dps, 3)) " / " (num(r.rms[1].rms_stage2_dps, 3)) " / " (num(r.rms[2].rms_stage2_dps, 3)) }
            } } }
        } }
    };
    Ok(layout::page(viewer, "Fleet", body))
}
