use super::CliError;
use super::fit::{Format, SessionArgs};
use super::input;
use super::report;
use crate::calib::metrics;
use clap::Args;
use std::io::Write;

#[derive(Debug, Args)]
pub struct EvaluateArgs {
    /// Coefficient set, as written by `gyrocal fit --format json`.
    #[arg(long, value_name = "C.json")]
    pub coefficients: String,
    /// Session to judge it on (CSV, gzip-compressed CSV, or JSON), or `-` for stdin.
    pub file: String,
    #[command(flatten)]
    pub session: SessionArgs,
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
}

pub fn run(args: &EvaluateArgs, mut out: impl Write) -> Result<(), CliError> {
    let set = input::coefficients(&args.coefficients)?;
    let session = args.session.read(&args.file)?;
    let evaluation = metrics::evaluate(&set.correction(), &session.steps);
    match args.format {
        Format::Json => serde_json::to_writer_pretty(&mut out, &evaluation)
            .map_err(|e| CliError::Output(e.into()))
            .and_then(|()| writeln!(out).map_err(CliError::Output)),
        Format::Table => out
            .write_all(report::evaluation(&evaluation, &session).as_bytes())
            .map_err(CliError::Output),
    }
}
