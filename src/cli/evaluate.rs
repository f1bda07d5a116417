use super::CliError;
use super::fit::{Format, SessionArgs, write_json};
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
    /// Session to judge it on (CSV or JSON, plain or gzip- or zstd-compressed), or `-` for stdin.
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
        Format::Json | Format::Report => write_json(&mut out, &evaluation),
        Format::Table => out
            .write_all(report::evaluation(&evaluation, &session).as_bytes())
            .map_err(CliError::Output),
    }
}
