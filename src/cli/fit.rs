use super::CliError;
use super::input;
use super::report;
use crate::calib::axis_map::AxisMap;
use crate::calib::fit;
use crate::calib::settings::{FitSettings, Joins, Segmentation};
use crate::ingest::{IngestOptions, SessionFormat};
use clap::{Args, ValueEnum};
use serde::Deserialize;
use std::io::Write;

#[derive(Debug, Args)]
pub struct FitArgs {
    /// Session file (CSV or JSON, plain or gzip- or zstd-compressed), or `-` for stdin.
    pub file: String,
    /// Fit stage 1 only on steps with |rate| <= DPS, as the paper's procedure does.
    #[arg(long, value_name = "DPS")]
    pub linear_range: Option<f64>,
    /// `auto`, or a JSON file of fixed ranges: `[[lo, hi], ...]` for every axis, or
    /// `{"z": [[lo, hi], ...]}` per axis (axes left out are segmented automatically).
    #[arg(long, default_value = "auto", value_name = "auto|FILE.json")]
    pub segments: String,
    /// How neighbouring stage-2 segments meet.
    #[arg(long, value_enum, default_value_t = JoinsArg::Mixed)]
    pub joins: JoinsArg,
    /// Fewest steps in an automatically chosen segment.
    #[arg(long, default_value_t = 3)]
    pub min_steps_per_segment: usize,
    /// Most segments per axis in automatic mode.
    #[arg(long)]
    pub max_segments: Option<usize>,
    #[command(flatten)]
    pub session: SessionArgs,
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
}

/// How a session file is read.
#[derive(Debug, Args)]
pub struct SessionArgs {
    /// Fewest samples a step must have.
    #[arg(long, default_value_t = IngestOptions::default().min_samples)]
    pub min_samples: u64,
    /// Session format; by default JSON for `.json` files and CSV otherwise.
    #[arg(long, value_enum)]
    pub input_format: Option<InputFormat>,
}

impl SessionArgs {
    pub fn read(&self, path: &str) -> Result<crate::ingest::ParsedSession, CliError> {
        let options = IngestOptions {
            min_samples: self.min_samples,
        };
        let format = self.input_format.map(|f| match f {
            InputFormat::Csv => SessionFormat::Csv,
            InputFormat::Json => SessionFormat::Json,
        });
        input::session(path, format, &options)
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum InputFormat {
    Csv,
    Json,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum JoinsArg {
    Continuous,
    Independent,
    Mixed,
    Trend,
    MixedTrend,
}

#[derive(Clone, Copy, Debug, PartialEq, ValueEnum)]
pub enum Format {
    /// A readable report.
    Table,
    /// The coefficient set (for `fit`) or the metrics (for `evaluate`).
    Json,
    /// `fit` only: the coefficient set and the diagnostics behind it (per-step table, stage-1
    /// residuals, segmentation candidates).
    Report,
}

/// The ranges file of `--segments`.
#[derive(Deserialize)]
#[serde(untagged)]
enum RangesFile {
    EveryAxis(Vec<[f64; 2]>),
    PerAxis(PerAxisRanges),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PerAxisRanges {
    x: Option<Vec<[f64; 2]>>,
    y: Option<Vec<[f64; 2]>>,
    z: Option<Vec<[f64; 2]>>,
}

fn segmentation(arg: &str) -> Result<Segmentation, CliError> {
    if arg == "auto" {
        return Ok(Segmentation::Auto);
    }
    let text = std::fs::read_to_string(arg).map_err(|source| CliError::Io {
        path: arg.to_string(),
        source,
    })?;
    let ranges: RangesFile = serde_json::from_str(&text).map_err(|e| CliError::Json {
        path: arg.to_string(),
        message: format!(
            "line {}, column {}: expected [[lo, hi], ...] or {{\"x\": [[lo, hi], ...], ...}}: {e}",
            e.line(),
            e.column()
        ),
    })?;
    Ok(Segmentation::Manual(match ranges {
        RangesFile::EveryAxis(r) => AxisMap::from_fn(|_| Some(r.clone())),
        RangesFile::PerAxis(p) => AxisMap {
            x: p.x,
            y: p.y,
            z: p.z,
        },
    }))
}

pub fn run(args: &FitArgs, out: impl Write) -> Result<(), CliError> {
    // Standard output is line-buffered: the pretty JSON written straight to it took one write
    // system call a line (280 for a coefficient set, about a millisecond of the whole process,
    // BENCHMARKS.md). Buffered, it is written at once.
    let mut out = std::io::BufWriter::with_capacity(1 << 16, out);
    let settings = FitSettings {
        linear_range_dps: args.linear_range,
        segmentation: segmentation(&args.segments)?,
        joins: match args.joins {
            JoinsArg::Continuous => Joins::Continuous,
            JoinsArg::Independent => Joins::Independent,
            JoinsArg::Mixed => Joins::Mixed,
            JoinsArg::Trend => Joins::Trend,
            JoinsArg::MixedTrend => Joins::MixedTrend,
        },
        min_steps_per_segment: args.min_steps_per_segment,
        max_segments: args.max_segments,
    };
    let session = args.session.read(&args.file)?;
    let fit = fit::fit(&session.steps, &settings).map_err(|source| CliError::Fit {
        path: args.file.clone(),
        source,
    })?;
    match args.format {
        Format::Json => write_json(&mut out, &fit.coefficients),
        Format::Report => write_json(&mut out, &fit),
        Format::Table => out
            .write_all(report::fit(&fit.coefficients, &session).as_bytes())
            .map_err(CliError::Output),
    }?;
    out.flush().map_err(CliError::Output)
}

pub fn write_json(mut out: impl Write, value: &impl serde::Serialize) -> Result<(), CliError> {
    serde_json::to_writer_pretty(&mut out, value)
        .map_err(|e| CliError::Output(e.into()))
        .and_then(|()| writeln!(out).map_err(CliError::Output))
}
