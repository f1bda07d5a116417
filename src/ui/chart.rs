//! Charts: the data of each chart goes into the page as JSON (in a `<script
//! type="application/json">`, which the browser never runs); assets/dashboard.js draws it with
//! uPlot. The same numbers are in a table next to the chart for screen readers and printing.

use maud::{Markup, PreEscaped, html};
use serde::Serialize;

#[derive(Clone, Debug, Serialize)]
pub struct Series {
    pub label: String,
    pub values: Vec<Option<f64>>,
    /// CSS colour.
    pub color: &'static str,
    /// Points only (no line).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub points: bool,
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub dashed: bool,
    /// Plotted against the right-hand y axis (its own scale).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub right: bool,
}

impl Series {
    pub fn line(label: &str, values: &[f64], color: &'static str) -> Self {
        Series {
            label: label.to_string(),
            values: values.iter().map(|v| v.is_finite().then_some(*v)).collect(),
            color,
            points: false,
            dashed: false,
            right: false,
        }
    }
    pub fn points(mut self) -> Self {
        self.points = true;
        self
    }
    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }
    pub fn right(mut self) -> Self {
        self.right = true;
        self
    }
}

/// A vertical marker (a segment boundary, a jump).
#[derive(Clone, Debug, Serialize)]
pub struct Marker {
    pub at: f64,
    pub label: String,
}

/// A shaded span of x (the baseline period of a control chart).
#[derive(Clone, Debug, Serialize)]
pub struct Band {
    pub from: f64,
    pub to: f64,
    pub label: String,
}

#[derive(Clone, Debug, Serialize)]
pub struct Chart {
    pub id: String,
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// `time`: x values are Unix seconds, shown as local dates and times.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub x_kind: Option<&'static str>,
    /// The right-hand y axis's label, for series with `right`: errors thousands of times
    /// smaller than the others get their own scale.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub y2_label: Option<String>,
    pub x: Vec<f64>,
    pub series: Vec<Series>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub markers: Vec<Marker>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub bands: Vec<Band>,
}

/// JSON safe inside a `<script>` element: `<` never appears raw, so `</script>` cannot end it.
pub fn script_json<T: Serialize>(value: &T) -> String {
    serde_json::to_string(value)
        .unwrap_or_else(|_| "null".into())
        .replace('<', "\\u003c")
}

/// The chart's container and its data.
pub fn render(chart: &Chart) -> Markup {
    html! {
        figure.chart {
            figcaption id={(chart.id) "-caption"} { (chart.title) }
            div.plot id=(chart.id) data-chart role="img" aria-labelledby={(chart.id) "-caption"} {}
            script type="application/json" data-for=(chart.id) { (PreEscaped(script_json(chart))) }
        }
    }
}
