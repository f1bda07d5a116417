use super::CliError;
use clap::Args;
use std::io::Write;

#[derive(Debug, Args)]
pub struct OpenapiArgs {}

/// Prints the OpenAPI document (`gyrocal openapi > openapi/openapi.json` regenerates the
/// committed copy).
pub fn run(_args: &OpenapiArgs, mut out: impl Write) -> Result<(), CliError> {
    out.write_all(crate::http::openapi_json().as_bytes())
        .map_err(CliError::Output)
}
