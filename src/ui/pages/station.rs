//! Station control charts: per model, the scale factor, bias and stage-2 RMS of each axis, with
//! limits, Western Electric flags, and a warning when the station drifts from the others.

use super::super::chart::{self, Band, Chart, Series};
use super::super::layout::{self, num};
use super::super::session::Viewer;
use super::super::{UiState, error_page};
use super::{device_href, limits_href};
use crate::http::ApiError;
use crate::service::dashboard::control::{
    ControlChart, ControlQuery, ControlSeries, control_chart,
};
use axum::extract::{Path, Query, State};
use axum::response::Response;
use maud::html;
use serde::Deserialize;

#[derive(Deserialize, Default)]
pub struct Params {
    model: Option<String>,
    baseline: Option<usize>,
    window: Option<usize>,
}

fn title(s: &ControlSeries) -> String {
    let what = match s.metric.as_str() {
        "scale_factor" => "scale factor",
        "bias_dps" => "bias, deg/s",
        _ => "stage-2 RMS, deg/s",
    };
    format!("Axis {}: {what}", s.axis)
}

/// The upload time of each point, Unix seconds (the time of the version first fitted from the
/// session, stored when the session was uploaded), and the baseline period: the first
/// `baseline` points.
struct TimeAxis {
    x: Vec<f64>,
    baseline: Option<Band>,
}

fn time_axis(c: &ControlChart) -> Result<TimeAxis, ApiError> {
    let x = c
        .points
        .iter()
        .map(|p| {
            p.created_at
                .parse::<jiff::Timestamp>()
                .map(|t| t.as_millisecond() as f64 / 1000.0)
                .map_err(|e| {
                    ApiError::Internal(
                        format!(
                            "version {} of {} has the creation time {:?}: {e}",
                            p.version, p.serial, p.created_at
                        )
                        .into(),
                    )
                })
        })
        .collect::<Result<Vec<f64>, _>>()?;
    let last = c.baseline.min(x.len());
    let baseline = (last > 0).then(|| Band {
        from: x[0],
        to: x[last - 1],
        label: format!("baseline: the first {last} sessions"),
    });
    Ok(TimeAxis { x, baseline })
}

fn series_chart(s: &ControlSeries, time: &TimeAxis) -> Chart {
    let n = s.values.len();
    let mut series = vec![Series::line("value", &s.values, "#0b4f8a")];
    if let Some(l) = s.limits {
        series.push(Series::line("centre line", &vec![l.mean; n], "#1b5e20"));
        series.push(Series::line("UCL (+3σ)", &vec![l.ucl; n], "#a4161a").dashed());
        series.push(Series::line("LCL (−3σ)", &vec![l.lcl; n], "#a4161a").dashed());
    }
    let mut flagged = vec![None; n];
    for f in &s.flags {
        flagged[f.index] = Some(s.values[f.index]);
    }
    series.push(Series {
        values: flagged,
        ..Series::line("Western Electric flag", &[], "#d00000").points()
    });
    Chart {
        id: format!("control-{}-{}", s.metric, s.axis),
        title: title(s),
        x_label: "upload time (local)".into(),
        y_label: title(s),
        x_kind: Some("time"),
        y2_label: None,
        x: time.x.clone(),
        series,
        markers: vec![],
        bands: time.baseline.iter().cloned().collect(),
    }
}

pub async fn page(
    State(ui): State<UiState>,
    viewer: Viewer,
    Path(station): Path<String>,
    Query(p): Query<Params>,
) -> Response {
    let result = async {
        let q = ControlQuery::parse(
            &station,
            p.model.filter(|m| !m.is_empty()),
            p.baseline,
            p.window,
        )?;
        let c = control_chart(&ui.app.service, &q).await?;
        let time = time_axis(&c)?;
        let drifting: Vec<&ControlSeries> = c
            .series
            .iter()
            .filter(|s| s.drift.is_some_and(|d| d.drifting))
            .collect();
        let body = html! {
            h1 { "Station " (c.station) " · model " (c.model.as_deref().unwrap_or("none")) }
            @if let Some(m) = &c.model { p { a href=(limits_href(m)) { "Acceptance limits of model " (m) } } }
            form method="get" action="" aria-label="Chart settings" {
                label for="model" { "Model" }
                input #model name="model" value=[c.model.as_deref()] maxlength="128";
                label for="baseline" { "Baseline points" }
                input #baseline type="number" name="baseline" min="5" max="200" value=(c.baseline);
                label for="window" { "Recent window" }
                input #window type="number" name="window" min="5" max="200" value=(c.window);
                button type="submit" { "Show" }
            }
            @if drifting.is_empty() {
                p #drift-status .notice role="status" { "No drift: the last " (c.window) " sessions agree with the other stations' " (c.others_points) " sessions of this model." }
            } @else {
                div #drift-status .warning role="alert" {
                    strong { "Drift warning: " }
                    "the recent devices of station " (c.station) " differ from the other stations' in "
                    @for (i, s) in drifting.iter().enumerate() { @if i > 0 { ", " } (title(s)) }
                    ". Check the rate table and its encoder."
                }
            }
            p #chart-summary { (c.points.len()) " sessions"
                @if let (Some(first), Some(last)) = (c.points.first(), c.points.last()) { ", uploaded " (first.created_at) " to " (last.created_at) }
                "; limits from the first " (c.baseline)
                @if let Some(b) = c.points.get(c.baseline.min(c.points.len()).saturating_sub(1)) { " (to " (b.created_at) ", shaded on the charts)" }
                ", drift judged on the last " (c.window) ". Times are UTC here and local on the charts." }
            div.grid { @for s in &c.series { (chart::render(&series_chart(s, &time))) } }
            h2 { "Drift against the other stations" }
            div.scroll { table #drift {
                thead { tr { th { "Series" } th.num { "Recent median" } th.num { "Others' median" } th.num { "z" } th { "Verdict" } th.num { "Flags" } } }
                tbody { @for s in &c.series { tr {
                    td { (title(s)) }
                    @match s.drift {
                        Some(d) => {
                            td.num { (num(d.recent_median, 7)) } td.num { (num(d.others_median, 7)) } td.num { (format!("{:.1}", d.z)) }
                            td { @if d.drifting { span.fail { "drifting" } } @else { span.pass { "steady" } } }
                        }
                        None => { td.num { "—" } td.num { "—" } td.num { "—" } td { "too few points" } }
                    }
                    td.num { (s.flags.len()) }
                } } }
            } }
            h2 { "Flagged sessions" }
            div.scroll { table #flags {
                thead { tr { th { "Series" } th { "Point" } th { "Uploaded" } th { "Device" } th { "Rules" } } }
                tbody { @for s in &c.series { @for f in &s.flags { @let p = &c.points[f.index]; tr {
                    td { (title(s)) } td { (f.index + 1) } td { (p.created_at) }
                    td { a href=(device_href(&p.serial)) { (p.serial) } " v" (p.version) }
                    td { @for (i, r) in f.rules.iter().enumerate() { @if i > 0 { ", " } (format!("{r:?}")) } }
                } } } }
            } }
        };
        Ok::<_, ApiError>(layout::page(&viewer, &format!("Station {}", c.station), body))
    }
    .await;
    result.unwrap_or_else(error_page)
}
