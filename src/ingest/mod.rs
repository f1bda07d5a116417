//! Parsing and validation of uploaded sessions into step aggregates.
//!
//! A session is what a rate-table run records: raw `[gx, gy, gz]` gyro samples, each tagged with
//! the turntable axis excited (in the device frame) and the commanded table rate in deg/s. The
//! fit only needs per-step means and noise, so the readers reduce the samples to one
//! [`StepAccumulator`](crate::calib::steps::StepAccumulator) per step (axis, rate) in a single
//! streaming pass: memory does not grow with the number of samples. Samples of a step that
//! appears again later in the input are pooled into the same step.
//!
//! Two encodings, both accepted gzip-compressed (recognised by the magic bytes `1f 8b`):
//!
//! **CSV**, one row per sample:
//!
//! ```text
//! # comment lines and blank lines are skipped, also before the header
//! axis,rate_dps,gx,gy,gz,t_s,temp_c
//! z,-120,-123.13281,0.0217,-0.3349,0.000,24.5
//! ```
//!
//! Required columns `axis` (`x`/`y`/`z`, any case), `rate_dps`, `gx`, `gy`, `gz`; optional
//! `t_s` and `temp_c`; any other column is ignored. Columns may come in any order; header names
//! are matched case-insensitively after trimming whitespace and double quotes. CRLF line ends
//! and a UTF-8 byte order mark are accepted. Data fields are not quoted and contain no commas.
//!
//! **JSON**, for API clients:
//!
//! ```json
//! {"format": "gyrocal-session/1",
//!  "steps": [{"axis": "x", "rate_dps": -300.0,
//!             "samples": [[-299.1, 0.02, -0.31], [-299.2, 0.01, -0.30]],
//!             "temp_c": [24.5, 24.5]}]}
//! ```
//!
//! `format` is optional; `temp_c` and `t_s` are optional arrays with one value per sample.
//! Unknown fields are rejected, so that a misspelt `"sample"` is an error rather than a step
//! silently dropped.
//!
//! `docs/session-format.md` is the full reference of both encodings and of the checks.
//!
//! After reading, the session is checked: every step has at least
//! [`IngestOptions::min_samples`] samples, and each of the three axes is excited at three or
//! more distinct rates. Every failure is an [`IngestError`] naming the line (and, where it
//! applies, the column) of the input.

mod csv;
mod decompress;
mod error;
mod json;
mod number;
mod table;
mod write;

pub use decompress::{
    Bounded, BoundedError, GZIP_MAGIC, ZSTD_MAGIC, ZSTD_WINDOW_LOG_MAX, zstd_decoder,
};
pub use error::IngestError;
pub use json::FORMAT as JSON_FORMAT;
pub use table::MAX_STEPS;
pub use write::{CsvColumns, CsvWriter, write_csv};

use crate::calib::axis::Axis;
use crate::calib::steps::Step;
use std::io::Read;
use table::StepTable;

/// The fewest distinct rates per axis from which a scale factor and the dynamic terms can be
/// told apart.
pub const MIN_RATES_PER_AXIS: usize = 3;

/// Session checks that depend on the deployment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IngestOptions {
    /// The fewest samples a step may have; shorter steps are reported as errors.
    pub min_samples: u64,
}

impl Default for IngestOptions {
    fn default() -> Self {
        Self { min_samples: 100 }
    }
}

/// A session reduced to its steps.
#[derive(Clone, Debug, PartialEq)]
pub struct ParsedSession {
    /// Sorted by axis (x, y, z), then rate ascending.
    pub steps: Vec<Step>,
    /// Samples accepted (CSV data rows, JSON `samples` entries).
    pub rows: u64,
    /// The input had time stamps (CSV column `t_s`, JSON `t_s` arrays).
    pub has_time: bool,
    /// The input had temperatures (CSV column `temp_c`, JSON `temp_c` arrays); then every
    /// step's `temperature_c` is set.
    pub has_temperature: bool,
}

/// The encoding of a session.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SessionFormat {
    /// CSV, plain or gzip-compressed.
    Csv,
    /// JSON, plain or gzip-compressed.
    Json,
}

/// Reads a CSV session (plain or gzip-compressed) in one streaming pass.
pub fn read_csv<R: Read>(reader: R, options: &IngestOptions) -> Result<ParsedSession, IngestError> {
    finish(csv::read(reader)?, options)
}

/// Reads a JSON session (plain or gzip-compressed) in one streaming pass.
pub fn read_json<R: Read>(
    reader: R,
    options: &IngestOptions,
) -> Result<ParsedSession, IngestError> {
    finish(json::read(reader)?, options)
}

/// What a sample-by-sample pass over a CSV session saw.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SamplePass {
    pub rows: u64,
    pub has_time: bool,
    pub has_temperature: bool,
}

/// Hands every sample of a CSV session (plain or gzip-compressed) to `consume`, in file order,
/// in one streaming pass, with the same checks on every row as [`read_csv`]. An error from
/// `consume` stops the pass as [`IngestError::Consumer`]. Session-level checks (samples per
/// step, rates per axis) are not made: the samples need not be a calibration session.
pub fn for_each_csv_sample<R: Read>(
    reader: R,
    consume: impl FnMut(crate::calib::sample::Sample) -> std::io::Result<()>,
) -> Result<SamplePass, IngestError> {
    let pass = csv::for_each_sample(reader, consume)?;
    Ok(SamplePass {
        rows: pass.rows,
        has_time: pass.has_time,
        has_temperature: pass.has_temperature,
    })
}

/// [`for_each_csv_sample`] on a session that is in memory in full, such as a mapped file: the
/// same samples in the same order and the same errors. A plain CSV session is read where it
/// lies, in regions; after each, `consumed(n)` is told that `bytes[..n]` will not be read again.
/// A compressed one is streamed from the bytes.
pub fn for_each_csv_sample_in_memory(
    bytes: &[u8],
    consume: impl FnMut(crate::calib::sample::Sample) -> std::io::Result<()>,
    consumed: &mut dyn FnMut(usize),
) -> Result<SamplePass, IngestError> {
    if compressed(bytes) {
        return for_each_csv_sample(bytes, consume);
    }
    let pass = csv::for_each_sample_in_memory(bytes, consume, consumed)?;
    Ok(SamplePass {
        rows: pass.rows,
        has_time: pass.has_time,
        has_temperature: pass.has_temperature,
    })
}

/// The columns of a CSV session read for a static record (`calib::noise`): every row's time
/// stamp and outputs, in file order. 32 bytes a row.
#[derive(Debug)]
pub struct StaticColumns {
    /// `t_s` of every row; `None` when the session has no `t_s` column.
    pub t_s: Option<Vec<f64>>,
    /// `[gx, gy, gz]` as columns, deg/s.
    pub gyro: [Vec<f64>; 3],
    /// The first row whose commanded rate is not 0, and that rate.
    pub first_moving: Option<(usize, f64)>,
    /// The line of each row.
    pub lines: RowLines,
}

/// The line of each data row: where rows stop being on consecutive lines (comments, blank
/// lines), `(row, its line)`.
#[derive(Debug)]
pub struct RowLines(Vec<(usize, u64)>);

impl RowLines {
    /// The 1-based line (of the decompressed text) of data row `row` (0-based).
    pub fn line_of(&self, row: usize) -> u64 {
        let at = self.0.partition_point(|&(r, _)| r <= row);
        // Row 0 always has an entry; a row before it (none is asked for) would be line 0.
        let Some(&(first_row, first_line)) = self.0.get(at.max(1) - 1) else {
            return 0;
        };
        first_line + row.saturating_sub(first_row) as u64
    }
}

fn static_columns(pass: csv::Pass<csv::ColumnSink>) -> StaticColumns {
    let sink = pass.sink;
    StaticColumns {
        t_s: pass.has_time.then_some(sink.t_s),
        gyro: sink.gyro,
        first_moving: sink.moving,
        lines: RowLines(sink.jumps),
    }
}

/// Reads the columns of a static record from a CSV session (plain, gzip or zstd), with the row
/// checks of [`read_csv`]; more than `max_rows` data rows is [`IngestError::TooManyRows`].
pub fn read_static_csv<R: Read>(reader: R, max_rows: usize) -> Result<StaticColumns, IngestError> {
    csv::read_columns(reader, max_rows).map(static_columns)
}

/// [`read_static_csv`] on a session in memory in full, such as a mapped file: a plain one is
/// parsed where it lies, split over the cores (the same columns and errors); `consumed(n)` as
/// for [`read_session_in_memory`].
pub fn read_static_csv_in_memory(
    bytes: &[u8],
    max_rows: usize,
    consumed: &mut dyn FnMut(usize),
) -> Result<StaticColumns, IngestError> {
    if compressed(bytes) {
        return read_static_csv(bytes, max_rows);
    }
    csv::read_columns_in_memory(bytes, max_rows, consumed).map(static_columns)
}

/// Whether a session's bytes are gzip- or zstd-compressed, as their magic bytes say.
fn compressed(bytes: &[u8]) -> bool {
    bytes.starts_with(&GZIP_MAGIC) || bytes.starts_with(&ZSTD_MAGIC)
}

/// Reads a session in the given encoding.
pub fn read_session<R: Read>(
    reader: R,
    format: SessionFormat,
    options: &IngestOptions,
) -> Result<ParsedSession, IngestError> {
    match format {
        SessionFormat::Csv => read_csv(reader, options),
        SessionFormat::Json => read_json(reader, options),
    }
}

/// Reads a session that is in memory in full, such as a mapped file, in the given encoding,
/// with the results and errors of [`read_session`] on the same bytes. A plain CSV session is
/// parsed where it lies (no copy), in regions split over the cores; after each region,
/// `consumed(n)` is told that `bytes[..n]` will not be read again, so that the caller can give
/// those pages back. Compressed and JSON sessions are streamed from the bytes as from a reader.
pub fn read_session_in_memory(
    bytes: &[u8],
    format: SessionFormat,
    options: &IngestOptions,
    consumed: &mut dyn FnMut(usize),
) -> Result<ParsedSession, IngestError> {
    match format {
        SessionFormat::Csv if !compressed(bytes) => {
            finish(csv::read_in_memory(bytes, consumed)?, options)
        }
        _ => read_session(bytes, format, options),
    }
}

/// What a reader collected, before the session-level checks.
pub(crate) struct Collected {
    pub table: StepTable,
    pub rows: u64,
    pub has_time: bool,
    pub has_temperature: bool,
}

/// The session-level checks, which do not depend on the encoding.
fn finish(collected: Collected, options: &IngestOptions) -> Result<ParsedSession, IngestError> {
    let entries = collected.table.into_entries();
    // Entries are in order of first appearance, so the step reported is the first short one in
    // the input.
    if let Some(short) = entries
        .iter()
        .find(|e| e.accumulator.count() < options.min_samples)
    {
        return Err(IngestError::TooFewSamples {
            axis: short.axis,
            rate_dps: short.rate_dps,
            count: short.accumulator.count(),
            min: options.min_samples,
            first_line: short.first_line,
        });
    }
    let mut steps: Vec<Step> = entries
        .iter()
        .map(|e| e.accumulator.finish(e.axis, e.rate_dps))
        .collect();
    steps.sort_by(|a, b| a.axis.cmp(&b.axis).then(a.rate_dps.total_cmp(&b.rate_dps)));
    let found: Vec<Axis> = Axis::ALL
        .into_iter()
        .filter(|axis| steps.iter().any(|s| s.axis == *axis))
        .collect();
    for axis in Axis::ALL {
        let rates: Vec<f64> = steps
            .iter()
            .filter(|s| s.axis == axis)
            .map(|s| s.rate_dps)
            .collect();
        if rates.is_empty() {
            return Err(IngestError::AxisNotExcited {
                axis,
                found: found.clone(),
            });
        }
        if rates.len() < MIN_RATES_PER_AXIS {
            return Err(IngestError::TooFewRates { axis, rates });
        }
    }
    Ok(ParsedSession {
        steps,
        rows: collected.rows,
        has_time: collected.has_time,
        has_temperature: collected.has_temperature,
    })
}
