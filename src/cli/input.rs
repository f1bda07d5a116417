//! Opening the files the commands read.

use super::CliError;
use crate::calib::coefficients::CoefficientSet;
use crate::ingest::{self, IngestOptions, ParsedSession, SessionFormat};
use std::fs::File;
use std::io::{self, BufReader, Read};

/// A file path, or `-` for standard input.
pub fn open(path: &str) -> Result<Box<dyn Read>, CliError> {
    if path == "-" {
        return Ok(Box::new(io::stdin().lock()));
    }
    let file = File::open(path).map_err(|source| CliError::Io {
        path: path.to_string(),
        source,
    })?;
    Ok(Box::new(BufReader::with_capacity(1 << 16, file)))
}

/// Reads a session, as JSON when the file name says so and as CSV (plain, gzip or zstd) otherwise.
pub fn session(
    path: &str,
    format: Option<SessionFormat>,
    options: &IngestOptions,
) -> Result<ParsedSession, CliError> {
    let format = format.unwrap_or(
        if path.ends_with(".json") || path.ends_with(".json.gz") || path.ends_with(".json.zst") {
            SessionFormat::Json
        } else {
            SessionFormat::Csv
        },
    );
    ingest::read_session(open(path)?, format, options).map_err(|source| CliError::Ingest {
        path: path.to_string(),
        source,
    })
}

/// Reads and checks a coefficient set written by `gyrocal fit --format json`.
pub fn coefficients(path: &str) -> Result<CoefficientSet, CliError> {
    let reader = open(path)?;
    let mut deserializer = serde_json::Deserializer::from_reader(reader);
    let set: CoefficientSet =
        serde_path_to_error::deserialize(&mut deserializer).map_err(|e| CliError::Json {
            path: path.to_string(),
            message: format!("at {}: {}", e.path(), e.inner()),
        })?;
    set.validate().map_err(|source| CliError::Coefficients {
        path: path.to_string(),
        source,
    })?;
    Ok(set)
}
