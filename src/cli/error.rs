use crate::calib::error::{CoefficientError, FitError};
use crate::ingest::IngestError;
use std::process::ExitCode;

#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Ingest { path: String, source: IngestError },
    #[error("{path}: {source}")]
    Fit { path: String, source: FitError },
    #[error("{path}: {message}")]
    Json { path: String, message: String },
    #[error("{path}: {source}")]
    Coefficients {
        path: String,
        source: CoefficientError,
    },
    #[error("{path}: {source}")]
    Noise {
        path: String,
        source: crate::calib::noise::NoiseError,
    },
    #[error("{0}")]
    Usage(String),
    #[error("writing output: {0}")]
    Output(std::io::Error),
}

impl CliError {
    /// 2 for input the user can fix (bad file, bad option), 1 for everything else.
    pub fn exit_code(&self) -> ExitCode {
        match self {
            CliError::Io { .. } | CliError::Output(_) => ExitCode::from(1),
            _ => ExitCode::from(2),
        }
    }
}
