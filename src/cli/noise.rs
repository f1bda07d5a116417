use super::CliError;
use super::input::{self, Input};
use crate::calib::noise::{self, AxisNoise, Figure, NoiseOptions, NoiseReport, TauSpacing};
use crate::ingest;
use clap::{Args, ValueEnum};
use serde::Serialize;
use std::io::Write;

#[derive(Debug, Args)]
pub struct NoiseArgs {
    /// Static record: session CSV (plain, gzip- or zstd-compressed) at rate 0 with `t_s`, or `-`
    /// for stdin.
    pub file: String,
    #[arg(long, value_enum, default_value_t = NoiseFormat::Text)]
    pub format: NoiseFormat,
    /// Averaging times per octave (1: m = 1, 2, 4, ...; up to 16).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=16))]
    pub per_octave: u32,
    /// Two-sided confidence level of every interval.
    #[arg(long, default_value_t = 0.95)]
    pub confidence: f64,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum NoiseFormat {
    Json,
    Text,
}

/// Reads the static record of `path` as `gyrocal fit` reads a session (mapped and parsed over
/// the cores where it lies, or streamed from stdin; plain, gzip or zstd), then checks its rows.
fn read_record(path: &str) -> Result<noise::StaticRecord, CliError> {
    let columns = match input::input(path)? {
        Input::Mapped(map) => {
            ingest::read_static_csv_in_memory(map.bytes(), noise::MAX_SAMPLES, &mut |n| {
                map.release(n)
            })
        }
        Input::Stream(reader) => ingest::read_static_csv(reader, noise::MAX_SAMPLES),
    }
    .map_err(|source| CliError::Ingest {
        path: path.to_string(),
        source,
    })?;
    let ingest::StaticColumns {
        t_s,
        gyro,
        first_moving,
        lines,
    } = columns;
    let line_of = |row| lines.line_of(row);
    noise::StaticRecord::from_columns(t_s.as_deref(), gyro, first_moving, &line_of).map_err(
        |source| CliError::Noise {
            path: path.to_string(),
            source,
        },
    )
}

pub fn run(args: &NoiseArgs, mut out: impl Write) -> Result<(), CliError> {
    let record = read_record(&args.file)?;
    let options = NoiseOptions {
        spacing: match args.per_octave {
            1 => TauSpacing::Octave,
            k => TauSpacing::PerOctave(k),
        },
        confidence: args.confidence,
    };
    let report = noise::analyse(record, &options).map_err(|source| CliError::Noise {
        path: args.file.clone(),
        source,
    })?;
    match args.format {
        NoiseFormat::Json => super::fit::write_json(&mut out, &JsonReport::of(&report)),
        NoiseFormat::Text => out
            .write_all(text(&report).as_bytes())
            .map_err(CliError::Output),
    }
}

/// The JSON of `gyrocal noise`: per axis, the plot as columns and the figures.
#[derive(Serialize)]
struct JsonReport<'a> {
    samples: usize,
    tau0_s: f64,
    confidence: f64,
    axes: Vec<JsonAxis<'a>>,
}

#[derive(Serialize)]
struct JsonAxis<'a> {
    axis: &'static str,
    tau_s: Vec<f64>,
    adev_dps: Vec<f64>,
    adev_ci: Vec<[f64; 2]>,
    edf: Vec<f64>,
    fit: &'a noise::NoiseFit,
    arw_deg_per_sqrt_h: Option<Figure>,
    bias_instability_deg_per_h: Option<Figure>,
    rrw_deg_per_h_sqrt_h: Option<Figure>,
}

impl<'a> JsonReport<'a> {
    fn of(report: &'a NoiseReport) -> Self {
        JsonReport {
            samples: report.samples,
            tau0_s: report.tau0_s,
            confidence: report.confidence,
            axes: report.axes.iter().map(JsonAxis::of).collect(),
        }
    }
}

impl<'a> JsonAxis<'a> {
    fn of(axis: &'a AxisNoise) -> Self {
        JsonAxis {
            axis: axis.axis.name(),
            tau_s: axis.points.iter().map(|p| p.tau_s).collect(),
            adev_dps: axis.points.iter().map(|p| p.adev_dps).collect(),
            adev_ci: axis.points.iter().map(|p| p.adev_ci).collect(),
            edf: axis.points.iter().map(|p| p.edf).collect(),
            fit: &axis.fit,
            arw_deg_per_sqrt_h: axis.arw_deg_per_sqrt_h,
            bias_instability_deg_per_h: axis.bias_instability_deg_per_h,
            rrw_deg_per_h_sqrt_h: axis.rrw_deg_per_h_sqrt_h,
        }
    }
}

fn text(report: &NoiseReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "static record: {} samples at {} s ({} Hz); intervals at {}%",
        report.samples,
        report.tau0_s,
        1.0 / report.tau0_s,
        report.confidence * 100.0
    );
    for axis in &report.axes {
        let _ = writeln!(s, "\naxis {}", axis.axis.name());
        let _ = writeln!(
            s,
            "  {:>12}  {:>12}  {:>12}  {:>12}  {:>8}",
            "tau_s", "adev_dps", "ci_low", "ci_high", "edf"
        );
        for p in &axis.points {
            let _ = writeln!(
                s,
                "  {:>12.6}  {:>12.5e}  {:>12.5e}  {:>12.5e}  {:>8.1}",
                p.tau_s, p.adev_dps, p.adev_ci[0], p.adev_ci[1], p.edf
            );
        }
        let figure = |name: &str, unit: &str, f: &Option<Figure>| match f {
            Some(f) => format!(
                "  {name:<18} {:.4} {unit}  [{:.4}, {:.4}]  (read at tau {} s, edf {:.1})\n",
                f.value, f.ci[0], f.ci[1], f.tau_s, f.edf
            ),
            None => format!("  {name:<18} null (not resolved: record too short)\n"),
        };
        s += &figure("ARW", "deg/sqrt(h)", &axis.arw_deg_per_sqrt_h);
        s += &figure(
            "bias instability",
            "deg/h",
            &axis.bias_instability_deg_per_h,
        );
        s += &figure("RRW", "deg/h/sqrt(h)", &axis.rrw_deg_per_h_sqrt_h);
    }
    s
}
