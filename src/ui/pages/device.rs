//! Device: versions, sessions, RMS trend, audit trail; activation and rollback (admin, with a
//! confirmation page and a CSRF token).

use super::super::chart::{self, Chart, Series};
use super::super::layout::{self, num};
use super::super::session::Viewer;
use super::super::{UiState, error_page};
use super::PageForm;
use super::{
    admin_only, device_href, escape_path, form_from_session, limits_href, serial, station_href,
    version_href,
};
use crate::http::ApiError;
use crate::service::dashboard::{device::device, no_version};
use crate::store::{Verdict, Version};
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Redirect, Response};
use maud::{Markup, html};
use serde::Deserialize;

#[derive(Deserialize, Default)]
pub struct Params {
    activated: Option<i64>,
}

pub async fn page(
    State(ui): State<UiState>,
    viewer: Viewer,
    Path(raw): Path<String>,
    Query(p): Query<Params>,
) -> Response {
    match render(&ui, &viewer, &raw, p).await {
        Ok(r) => r,
        Err(e) => error_page(e),
    }
}

fn status(v: &Version) -> Markup {
    html! {
        @if v.rejected_reasons.is_some() { span.status-rejected { "rejected" } }
        @else if v.active { span.status-active { "active" } }
        @else { "inactive" }
    }
}

async fn render(ui: &UiState, viewer: &Viewer, raw: &str, p: Params) -> Result<Response, ApiError> {
    let serial = serial(raw)?;
    let view = device(&ui.app.service, serial.as_str()).await?;
    let d = &view.device;
    let x: Vec<f64> = view.versions.iter().map(|v| v.version as f64).collect();
    let trend = Chart {
        id: "rms-trend".into(),
        title: "Stage-2 RMS across versions".into(),
        x_label: "version".into(),
        y_label: "stage-2 RMS, deg/s".into(),
        x_kind: None,
        y2_label: None,
        x,
        series: ["x", "y", "z"]
            .iter()
            .zip(["#0b4f8a", "#a4161a", "#1b5e20"])
            .enumerate()
            .map(|(i, (axis, color))| {
                let values: Vec<f64> = view
                    .versions
                    .iter()
                    .map(|v| v.rms[i].rms_stage2_dps)
                    .collect();
                Series::line(&format!("axis {axis}"), &values, color)
            })
            .collect(),
        markers: vec![],
        bands: vec![],
    };
    let active = d.active_version;
    let body = html! {
        h1 { "Device " (d.serial) }
        @if let Some(v) = p.activated { p.notice role="status" { "Version " (v) " is now active." } }
        dl.facts {
            dt { "Model" } dd { @if let Some(m) = &d.model { (m) " (" a href=(limits_href(m)) { "acceptance limits" } ")" } @else { "—" } }
            dt { "Revision" } dd { (d.revision.as_deref().unwrap_or("—")) }
            dt { "First seen" } dd { (d.first_seen) }
            dt { "Active version" } dd #active-version { @if let Some(a) = active { "v" (a) } @else { "none" } }
        }
        h2 { "Versions" }
        div.scroll { table #versions {
            thead { tr { th { "Version" } th { "Status" } th { "Created" } th { "By" } th { "Session" } th.num { "Stage-2 RMS x / y / z, deg/s" } th.num { "Reduction x / y / z, %" } th { "Acceptance" } th { "Action" } } }
            tbody { @for v in view.versions.iter().rev() { tr data-version=(v.version) {
                td { a href=(version_href(&d.serial, v.version)) { "v" (v.version) } }
                td { (status(v)) }
                td { (v.created_at) }
                td { (v.created_by) }
                td { (v.session_id) }
                td.num { (num(v.rms[0].rms_stage2_dps, 3)) " / " (num(v.rms[1].rms_stage2_dps, 3)) " / " (num(v.rms[2].rms_stage2_dps, 3)) }
                td.num { (format!("{:.1} / {:.1} / {:.1}", v.rms[0].reduction_pct, v.rms[1].reduction_pct, v.rms[2].reduction_pct)) }
                td { @match &v.rejected_reasons {
                    Some(r) => { ul { @for reason in r { li { (reason) } } } },
                    None => { @if v.verdict() == Verdict::NotJudged { span.not-judged { (Verdict::NotJudged.label()) } } @else { span.pass { (Verdict::Passed.label()) } } },
                } }
                td { @if viewer.is_admin() && !v.active && v.rejected_reasons.is_none() {
                    a href={(version_href(&d.serial, v.version)) "/activate"} {
                        @if active.is_some_and(|a| v.version < a) { "Roll back to v" (v.version) } @else { "Activate v" (v.version) }
                    }
                } }
            } } }
        } }
        (chart::render(&trend))
        h2 { "Sessions" }
        div.scroll { table #sessions {
            thead { tr { th { "Id" } th { "Uploaded" } th { "Station" } th { "Operator" } th.num { "Rows" } th.num { "Bytes" } th { "Raw" } } }
            tbody { @for s in &view.sessions { tr {
                td { (s.id) } td { (s.uploaded_at) }
                td { @if let Some(st) = &s.station { a href=(station_href(st)) { (st) } } @else { "—" } }
                td { (s.operator.as_deref().unwrap_or("—")) }
                td.num { (s.row_count) } td.num { (s.size_bytes) }
                td { a href={(device_href(&d.serial)) "/sessions/" (s.id) "/raw"} download { "download (gzip)" } }
            } } }
        } }
        h2 { "Audit trail" }
        div.scroll { table #audit {
            thead { tr { th { "When" } th { "Who" } th { "Action" } th { "Session" } th { "Version" } th { "Detail" } } }
            tbody { @for e in &view.audit { tr {
                td { (e.at) } td { (e.actor) } td { (e.action) }
                td { @if let Some(s) = e.session_id { (s) } }
                td { @if let Some(v) = e.version { "v" (v) } }
                td { (e.detail.as_deref().unwrap_or("")) }
            } } }
        } }
    };
    Ok(layout::page(viewer, &format!("Device {}", d.serial), body))
}

const ACTIVATING: &str = "activating a version";

/// The confirmation page of an activation.
pub async fn confirm(
    State(ui): State<UiState>,
    viewer: Viewer,
    Path((raw, number)): Path<(String, i64)>,
) -> Response {
    let result = async {
        admin_only(&viewer, ACTIVATING)?;
        let serial = serial(&raw)?;
        let view = device(&ui.app.service, serial.as_str()).await?;
        let v = view
            .versions
            .iter()
            .find(|v| v.version == number)
            .ok_or_else(|| no_version(serial.as_str(), number))?;
        let body = html! {
            h1 { "Activate version " (number) " of " (view.device.serial) "?" }
            p { "Devices fetching their coefficients will get version " (number)
                " (created " (v.created_at) ") instead of "
                @if let Some(a) = view.device.active_version { "version " (a) } @else { "none" } "." }
            form method="post" action={(version_href(&view.device.serial, number)) "/activate"} {
                input type="hidden" name="csrf" value=(viewer.csrf);
                button type="submit" { "Yes, activate version " (number) }
                " "
                a href=(device_href(&view.device.serial)) { "Cancel" }
            }
        };
        Ok::<_, ApiError>(layout::page(&viewer, "Confirm activation", body))
    }
    .await;
    result.unwrap_or_else(error_page)
}

#[derive(Deserialize)]
pub struct Confirmed {
    #[serde(default)]
    csrf: String,
}

/// Activates after the confirmation: the same use case as `POST .../activate` of the API.
pub async fn activate(
    State(ui): State<UiState>,
    viewer: Viewer,
    headers: HeaderMap,
    Path((raw, number)): Path<(String, i64)>,
    PageForm(form): PageForm<Confirmed>,
) -> Response {
    let result = async {
        form_from_session(&viewer, &headers, &form.csrf)?;
        admin_only(&viewer, ACTIVATING)?;
        let serial = serial(&raw)?;
        ui.app
            .service
            .activate(&viewer.caller, &serial, number)
            .await?;
        Ok(Redirect::to(&format!(
            "/ui/devices/{}?activated={number}",
            escape_path(serial.as_str())
        ))
        .into_response())
    }
    .await;
    result.unwrap_or_else(|e: ApiError| {
        let mut r = error_page(e);
        if r.status() == StatusCode::OK {
            *r.status_mut() = StatusCode::INTERNAL_SERVER_ERROR;
        }
        r
    })
}
