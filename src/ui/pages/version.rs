//! Version: per axis the error-against-rate plot (raw, stage 1, stage 2, the noise band of a
//! step mean, segment boundaries and jumps), the residual table, the coefficients, pass or fail
//! against the model's limits, and downloads. Compare: the set judged on another session.

use super::super::chart::{self, Chart, Marker, Series};
use super::super::layout::{self, num};
use super::super::session::Viewer;
use super::super::{UiState, error_page};
use super::{device_href, limits_href, serial, station_href, version_href};
use crate::calib::axis::Axis;
use crate::http::ApiError;
use crate::service::dashboard::version::{
    AxisCurves, VersionView, compare as compare_view, version,
};
use axum::extract::{Path, Query, State};
use axum::response::Response;
use maud::{Markup, html};
use serde::Deserialize;

const AXES: [Axis; 3] = [Axis::X, Axis::Y, Axis::Z];

fn markers(c: &AxisCurves) -> Vec<Marker> {
    let mut m: Vec<Marker> = c
        .boundaries_dps
        .iter()
        .map(|&at| Marker {
            at,
            label: format!("segment boundary at {} deg/s", num(at, 4)),
        })
        .collect();
    m.extend(c.jumps.iter().map(|&(at, size)| Marker {
        at,
        label: format!("jump of {} deg/s at {} deg/s", num(size, 3), num(at, 4)),
    }));
    m
}

fn error_chart(id: &str, axis: Axis, c: &AxisCurves) -> Chart {
    let minus: Vec<f64> = c.noise_dps.iter().map(|n| -n).collect();
    Chart {
        id: id.into(),
        title: format!("Axis {axis}: error against rate"),
        x_label: "commanded rate, deg/s".into(),
        y_label: "raw error, deg/s".into(),
        x_kind: None,
        y2_label: Some("error after stage 1 and 2, deg/s".into()),
        x: c.rate_dps.clone(),
        series: vec![
            Series::line("raw", &c.raw_dps, "#6a3d9a"),
            Series::line("after stage 1", &c.stage1_dps, "#a4161a").right(),
            Series::line("after stage 2", &c.stage2_dps, "#0b4f8a").right(),
            Series::line("+1σ of a step mean", &c.noise_dps, "#5f5f5f")
                .dashed()
                .right(),
            Series::line("−1σ of a step mean", &minus, "#5f5f5f")
                .dashed()
                .right(),
        ],
        markers: markers(c),
        bands: vec![],
    }
}

fn residual_table(axis: Axis, c: &AxisCurves) -> Markup {
    html! {
        details {
            summary { "Residuals of axis " (axis) " (" (c.rate_dps.len()) " steps)" }
            div.scroll { table.residuals data-axis=(axis.name()) {
                thead { tr { th.num { "Rate, deg/s" } th.num { "Raw error" } th.num { "Stage 1" } th.num { "Stage 2" } th.num { "σ of step mean" } } }
                tbody { @for i in 0..c.rate_dps.len() { tr {
                    td.num { (num(c.rate_dps[i], 6)) }
                    td.num { (num(c.raw_dps[i], 4)) }
                    td.num { (num(c.stage1_dps[i], 4)) }
                    td.num { (num(c.stage2_dps[i], 4)) }
                    td.num { (num(c.noise_dps[i], 3)) }
                } } }
            } }
        }
    }
}

/// Coefficients, metrics and limits: shared with the certificate.
pub fn coefficients(view: &VersionView) -> Markup {
    let set = &view.set;
    html! {
        h2 { "Coefficients" }
        div.scroll { table #coefficients {
            thead { tr { th { "Axis" } th.num { "Bias, deg/s" } th.num { "M[a][x]" } th.num { "M[a][y]" } th.num { "M[a][z]" } th.num { "Segments" } } }
            tbody { @for a in AXES { tr {
                th scope="row" { (a) }
                td.num { (num(set.bias[a.index()], 6)) }
                @for j in 0..3 { td.num { (num(set.matrix[a.index()][j], 7)) } }
                td.num { (set.segments[a].len()) }
            } } }
        } }
        h2 { "Metrics" }
        div.scroll { table #metrics {
            thead { tr { th { "Axis" } th.num { "Scale factor" } th.num { "RMS raw" } th.num { "RMS stage 1" } th.num { "RMS stage 2" } th.num { "Noise floor" } th.num { "Reduction %" } th.num { "Nonlinearity stage 2, ppm" } th.num { "Max jump, deg/s" } } }
            tbody { @for a in AXES { @let m = &set.metrics.axes[a]; tr {
                th scope="row" { (a) }
                td.num { (num(m.scale_factor, 7)) }
                td.num { (num(m.errors.rms_raw_dps, 4)) }
                td.num { (num(m.errors.rms_stage1_dps, 4)) }
                td.num { (num(m.errors.rms_stage2_dps, 4)) }
                td.num { (num(m.errors.noise_floor_dps, 3)) }
                td.num { (format!("{:.1}", m.errors.reduction_pct)) }
                td.num { (num(m.errors.nonlinearity_stage2_ppm, 4)) }
                td.num { (num(m.max_jump_dps, 3)) }
            } } }
        } }
        h2 { "Acceptance" }
        @match &view.limits {
            None if view.model.is_none() => { p #verdict { span.not-judged { (crate::store::Verdict::NotJudged.label()) } ": the device has no model, so no acceptance limits judged this version." } }
            None => { p { "No acceptance limits are set for " (view.model.as_deref().unwrap_or_default()) "."
                @if let Some(m) = &view.model { " " a.noprint href=(limits_href(m)) { "Set limits for " (m) } } } }
            Some(l) => {
                p #verdict {
                    "Limits of model "
                    @if let Some(m) = &view.model { a href=(limits_href(m)) { (m) } }
                    ": "
                    @if view.violations.is_empty() { span.pass { "PASS" } } @else { span.fail { "FAIL" } }
                }
                table #limits {
                    thead { tr { th { "Limit" } th.num { "Value" } } }
                    tbody {
                        @for (name, v) in [("max stage-2 RMS, deg/s", l.max_rms_stage2_dps), ("max |bias|, deg/s", l.max_abs_bias_dps), ("min scale factor", l.min_scale_factor), ("max scale factor", l.max_scale_factor), ("max nonlinearity, ppm", l.max_nonlinearity_ppm), ("min reduction, %", l.min_reduction_pct)] {
                            @if let Some(v) = v { tr { td { (name) } td.num { (num(v, 6)) } } }
                        }
                    }
                }
                @if !view.violations.is_empty() { ul { @for v in &view.violations { li.fail { (v.reason) } } } }
            }
        }
    }
}

#[derive(Deserialize, Default)]
pub struct CompareParams {
    session: Option<i64>,
}

pub async fn page(
    State(ui): State<UiState>,
    viewer: Viewer,
    Path((raw, number)): Path<(String, i64)>,
) -> Response {
    let result = async {
        let serial = serial(&raw)?;
        let view = version(&ui.app.service, serial.as_str(), number).await?;
        let v = &view.version;
        let base = version_href(&v.serial, v.version);
        let session = &view.own.session;
        let body = html! {
            h1 { "Version " (v.version) " of " a href=(device_href(&v.serial)) { (v.serial) } }
            dl.facts {
                dt { "Status" } dd #status { @if v.rejected_reasons.is_some() { span.status-rejected { "rejected" } } @else if v.active { span.status-active { "active" } } @else { "inactive" } }
                dt { "Created" } dd { (v.created_at) " by " (v.created_by) }
                dt { "Session" } dd { (session.id) ", uploaded " (session.uploaded_at) }
                dt { "Station" } dd { @if let Some(s) = &session.station { a href=(station_href(s)) { (s) } } @else { "—" } }
                dt { "Operator" } dd { (session.operator.as_deref().unwrap_or("—")) }
                dt { "Algorithm" } dd { (v.algorithm_version) }
            }
            @if let Some(reasons) = &v.rejected_reasons {
                p.rejected-banner #rejected-banner { "REJECTED by the acceptance limits: never served to a device, and downloadable for QA only unsigned." }
                ul #reasons { @for r in reasons { li.fail { (r) } } }
            }
            p.noprint {
                @if v.rejected_reasons.is_some() {
                    a href={(base) "/certificate"} { "Rejection report" } " · "
                    a href={(base) "/coefficients.json"} download { "JSON (unsigned)" } " · "
                    a href={(base) "/coefficients.bin"} download { "unsigned binary (rejected: no device accepts it)" } " · "
                } @else {
                    a href={(base) "/certificate"} { "Certificate" } " · "
                    a href={(base) "/coefficients.json"} download { "JSON" } " · "
                    a href={(base) "/coefficients.bin"} download { "signed binary" } " · "
                }
                a href={(device_href(&v.serial)) "/sessions/" (session.id) "/raw"} download { "raw session (gzip)" }
            }
            @if !view.other_sessions.is_empty() {
                form.noprint method="get" action={(base) "/compare"} {
                    label for="session" { "Judge on another session" }
                    select #session name="session" { @for s in &view.other_sessions { option value=(s.id) { "session " (s.id) " (" (s.uploaded_at) ")" } } }
                    button type="submit" { "Compare" }
                }
            }
            h2 { "Error against rate" }
            p.muted { "Errors of the step means on the excited axis: raw on the left scale, after stage 1 and 2 on the right one; the dashed lines are ±1σ of a step mean after stage 1; dotted vertical lines mark segment boundaries and jumps." }
            div.grid { @for a in AXES { (chart::render(&error_chart(&format!("error-{}", a.name()), a, &view.own.curves[a.index()]))) } }
            @for a in AXES { (residual_table(a, &view.own.curves[a.index()])) }
            (coefficients(&view))
        };
        Ok::<_, ApiError>(layout::page(&viewer, &format!("{} v{}", v.serial, v.version), body))
    }
    .await;
    result.unwrap_or_else(error_page)
}

pub async fn compare(
    State(ui): State<UiState>,
    viewer: Viewer,
    Path((raw, number)): Path<(String, i64)>,
    Query(p): Query<CompareParams>,
) -> Response {
    let result = async {
        let serial = serial(&raw)?;
        let session = p
            .session
            .ok_or_else(|| ApiError::BadRequest("choose a session to compare on".into()))?;
        let c = compare_view(&ui.app.service, serial.as_str(), number, session).await?;
        let v = &c.version.version;
        let body = html! {
            h1 { "Version " (v.version) " of " a href=(device_href(&v.serial)) { (v.serial) } " on session " (session) }
            p { "The set fitted on session " (c.version.own.session.id) " judged on session " (session) ", which it was not fitted to: the held-out figure." }
            table #compare-rms {
                thead { tr { th { "Axis" } th.num { "Stage-2 RMS, fitted session" } th.num { "Stage-2 RMS, held-out session" } th.num { "Stage-1 RMS, held-out" } } }
                tbody { @for a in AXES { tr {
                    th scope="row" { (a) }
                    td.num { (num(c.version.own.metrics.axes[a].rms_stage2_dps, 4)) }
                    td.num { (num(c.held_out.metrics.axes[a].rms_stage2_dps, 4)) }
                    td.num { (num(c.held_out.metrics.axes[a].rms_stage1_dps, 4)) }
                } } }
            }
            div.grid { @for a in AXES {
                @let own = &c.version.own.curves[a.index()];
                @let held = &c.held_out.curves[a.index()];
                (chart::render(&compare_chart(a, own, held)))
            } }
        };
        Ok::<_, ApiError>(layout::page(&viewer, "Compare", body))
    }
    .await;
    result.unwrap_or_else(error_page)
}

/// Both sessions' stage-2 errors on one rate axis (the union of their rates; a session without
/// a rate has a gap there).
fn compare_chart(axis: Axis, own: &AxisCurves, held: &AxisCurves) -> Chart {
    let mut x: Vec<f64> = own.rate_dps.iter().chain(&held.rate_dps).copied().collect();
    x.sort_by(f64::total_cmp);
    x.dedup();
    let at = |c: &AxisCurves, values: &[f64]| -> Vec<Option<f64>> {
        x.iter()
            .map(|r| c.rate_dps.iter().position(|q| q == r).map(|i| values[i]))
            .collect()
    };
    let series = vec![
        Series {
            values: at(own, &own.stage2_dps),
            ..Series::line("stage 2, fitted session", &[], "#0b4f8a")
        },
        Series {
            values: at(held, &held.stage2_dps),
            ..Series::line("stage 2, held-out session", &[], "#a4161a")
        },
        Series {
            values: at(held, &held.noise_dps),
            ..Series::line("+1σ of a step mean (held-out)", &[], "#5f5f5f").dashed()
        },
    ];
    Chart {
        id: format!("compare-{}", axis.name()),
        title: format!("Axis {axis}: stage-2 error, fitted and held-out"),
        x_label: "commanded rate, deg/s".into(),
        y_label: "stage-2 error, deg/s".into(),
        x_kind: None,
        y2_label: None,
        x,
        series,
        markers: markers(own),
        bands: vec![],
    }
}
