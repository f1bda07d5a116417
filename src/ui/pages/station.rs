//! Station control charts: per model, the scale factor, bias and stage-2 RMS of each axis, with
//! limits, Western Electric flags, and a warning when the station drifts from the others.

use super::super::chart::{self, Chart, Series};
use super::super::layout::{self, num};
use super::super::session::Viewer;
use super::super::{UiState, error_page};
use super::device_href;
use crate::http::ApiError;
use crate::service::dashboard::control::{ControlQuery, ControlSeries, control_chart};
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

fn series_chart(s: &ControlSeries) -> Chart {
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
        x_label: "session, oldest first".into(),
        y_label: title(s),
        x_kind: None,
        y2_label: None,
        x: (1..=n).map(|i| i as f64).collect(),
        series,
        markers: vec![],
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
        let drifting: Vec<&ControlSeries> = c
            .series
            .iter()
            .filter(|s| s.drift.is_some_and(|d| d.drifting))
            .collect();
        let body = html! {
            h1 { "Station " (c.station) " · model " (c.model.as_deref().unwrap_or("none")) }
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
            p { (c.points.len()) " sessions; limits from the first " (c.baseline) ", drift judged on the last " (c.window) "." }
            div.grid { @for s in &c.series { (chart::render(&series_chart(s))) } }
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
                thead { tr { th { "Series" } th { "Session" } th { "Device" } th { "Rules" } } }
                tbody { @for s in &c.series { @for f in &s.flags { @let p = &c.points[f.index]; tr {
                    td { (title(s)) } td { (f.index + 1) }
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
