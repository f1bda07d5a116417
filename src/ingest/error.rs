//! The one error type of the ingest layer.
//!
//! Every message that concerns a place in the input starts with that place, so a user can jump
//! straight to it: `line 17, column 3 (gx): "12.3.4" is not a number` for CSV,
//! `line 3, column 41 at steps[0].samples[2][1]: ...` for JSON. Lines are 1-based physical lines
//! of the (decompressed) text; CSV columns are 1-based field positions, JSON columns 1-based byte
//! positions within the line, as serde_json counts them.

use crate::calib::axis::Axis;
use std::fmt::Write as _;
use thiserror::Error;

/// Quoted input text is cut to this many characters so one huge field cannot flood a log.
const EXCERPT_CHARS: usize = 40;

#[derive(Debug, Error)]
#[non_exhaustive]
pub enum IngestError {
    #[error("I/O error while reading the session: {0}")]
    Io(#[source] std::io::Error),

    #[error("line {line}: more than {max} data rows, the most a static record may have")]
    TooManyRows { line: u64, max: usize },

    #[error("I/O error while handling a sample: {0}")]
    Consumer(#[source] std::io::Error),

    #[error("invalid gzip data: {0}")]
    Gzip(#[source] std::io::Error),

    #[error("invalid zstd data: {0}")]
    Zstd(#[source] std::io::Error),

    #[error("empty input: no header row and no data")]
    Empty,

    #[error("line {line}: header only, the session has no data rows")]
    HeaderOnly { line: u64 },

    #[error("line {line}: line is longer than {limit} bytes")]
    LineTooLong { line: u64, limit: usize },

    #[error("line {line}: missing required column `{missing}` (header found: {found})")]
    MissingColumn {
        line: u64,
        missing: &'static str,
        found: String,
    },

    #[error("line {line}, column {column}: duplicate column `{name}` (also column {first})")]
    DuplicateColumn {
        line: u64,
        column: u64,
        name: String,
        first: u64,
    },

    #[error("line {line}: only {found} field(s), column {column} ({name}) is missing")]
    TooFewFields {
        line: u64,
        found: u64,
        column: u64,
        name: String,
    },

    #[error("line {line}, column {column} ({name}): {text:?} is not a number")]
    NotANumber {
        line: u64,
        column: u64,
        name: String,
        text: String,
    },

    #[error("line {line}, column {column} ({name}): {text:?} is not a finite number")]
    NotFinite {
        line: u64,
        column: u64,
        name: String,
        text: String,
    },

    #[error("line {line}, column {column} ({name}): unknown axis {text:?}, expected x, y or z")]
    UnknownAxis {
        line: u64,
        column: u64,
        name: String,
        text: String,
    },

    #[error("line {line}, column {column} ({name}): invalid UTF-8 in {text:?}")]
    InvalidUtf8 {
        line: u64,
        column: u64,
        name: String,
        text: String,
    },

    #[error("line {line}: more than {limit} distinct steps (axis, rate) in one session")]
    TooManySteps { line: u64, limit: usize },

    #[error(
        "axis {axis}, rate {rate_dps} deg/s (step first seen at line {first_line}): \
         {count} sample(s), at least {min} required"
    )]
    TooFewSamples {
        axis: Axis,
        rate_dps: f64,
        count: u64,
        min: u64,
        first_line: u64,
    },

    #[error(
        "axis {axis}: only {} distinct rate(s) ({}), at least {} required",
        .rates.len(),
        list_rates(.rates),
        super::MIN_RATES_PER_AXIS
    )]
    TooFewRates { axis: Axis, rates: Vec<f64> },

    #[error("axis {axis} is never excited: no step has it as the turntable axis (axes found: {})",
        list_axes(.found))]
    AxisNotExcited { axis: Axis, found: Vec<Axis> },

    #[error("line {line}, column {column} at {path}: {message}")]
    Json {
        line: u64,
        column: u64,
        path: String,
        message: String,
    },
}

impl IngestError {
    /// The 1-based line the error is about, when it concerns one place in the input. For a step
    /// with too few samples, the line where that step first appears.
    pub fn line(&self) -> Option<u64> {
        use IngestError::*;
        match self {
            HeaderOnly { line }
            | LineTooLong { line, .. }
            | MissingColumn { line, .. }
            | DuplicateColumn { line, .. }
            | TooFewFields { line, .. }
            | NotANumber { line, .. }
            | NotFinite { line, .. }
            | UnknownAxis { line, .. }
            | InvalidUtf8 { line, .. }
            | TooManySteps { line, .. }
            | TooManyRows { line, .. }
            | Json { line, .. } => Some(*line),
            TooFewSamples { first_line, .. } => Some(*first_line),
            Io(_)
            | Consumer(_)
            | Gzip(_)
            | Zstd(_)
            | Empty
            | TooFewRates { .. }
            | AxisNotExcited { .. } => None,
        }
    }

    /// The 1-based column the error is about: a field position for CSV, a byte position within
    /// the line for JSON.
    pub fn column(&self) -> Option<u64> {
        use IngestError::*;
        match self {
            DuplicateColumn { column, .. }
            | TooFewFields { column, .. }
            | NotANumber { column, .. }
            | NotFinite { column, .. }
            | UnknownAxis { column, .. }
            | InvalidUtf8 { column, .. }
            | Json { column, .. } => Some(*column),
            _ => None,
        }
    }

    /// The JSON path of the value the error is about, e.g. `steps[3].samples[17][1]`.
    pub fn json_path(&self) -> Option<&str> {
        match self {
            IngestError::Json { path, .. } => Some(path),
            _ => None,
        }
    }
}

/// Input text as it may appear in a message: lossily decoded and cut to [`EXCERPT_CHARS`]
/// characters.
pub(crate) fn excerpt(bytes: &[u8]) -> String {
    cut(&String::from_utf8_lossy(bytes), EXCERPT_CHARS)
}

/// `text` cut to `chars` characters, a cut marked with `…`.
pub(crate) fn cut(text: &str, chars: usize) -> String {
    let mut rest = text.chars();
    let mut out: String = rest.by_ref().take(chars).collect();
    if rest.next().is_some() {
        out.push('…');
    }
    out
}

fn list_rates(rates: &[f64]) -> String {
    if rates.is_empty() {
        return "none".to_owned();
    }
    let mut out = String::new();
    for (i, rate) in rates.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        let _ = write!(out, "{rate}");
    }
    out.push_str(" deg/s");
    out
}

fn list_axes(axes: &[Axis]) -> String {
    if axes.is_empty() {
        return "none".to_owned();
    }
    axes.iter().map(|a| a.name()).collect::<Vec<_>>().join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn excerpt_cuts_long_text_and_marks_the_cut() {
        let long = "9".repeat(100);
        let cut = excerpt(long.as_bytes());
        assert_eq!(cut.chars().count(), EXCERPT_CHARS + 1);
        assert!(cut.ends_with('…'));
        assert_eq!(excerpt(b"12.3.4"), "12.3.4");
    }

    #[test]
    fn messages_lead_with_the_place() {
        let e = IngestError::NotANumber {
            line: 17,
            column: 3,
            name: "gx".into(),
            text: "12.3.4".into(),
        };
        assert_eq!(
            e.to_string(),
            r#"line 17, column 3 (gx): "12.3.4" is not a number"#
        );
        assert_eq!((e.line(), e.column()), (Some(17), Some(3)));
        let e = IngestError::TooFewRates {
            axis: Axis::Y,
            rates: vec![-10.0, 10.0],
        };
        assert_eq!(
            e.to_string(),
            "axis y: only 2 distinct rate(s) (-10, 10 deg/s), at least 3 required"
        );
    }
}
