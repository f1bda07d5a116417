use super::CliError;
use super::input;
use crate::calib::sample::Sample;
use crate::ingest::{self, CsvColumns, CsvWriter};
use clap::Args;
use std::io::Write;

#[derive(Debug, Args)]
pub struct ApplyArgs {
    /// Coefficient set, as written by `gyrocal fit --format json`.
    #[arg(long, value_name = "C.json")]
    pub coefficients: String,
    /// Session CSV (plain or gzip-compressed), or `-` for stdin.
    pub file: String,
    /// Decimals written per value (default: the shortest text that reads back exactly).
    #[arg(long)]
    pub decimals: Option<u8>,
}

/// Streams the samples of `file` through the correction and writes them as CSV with the same
/// columns: `gx, gy, gz` corrected, `axis`, `rate_dps`, `t_s`, `temp_c` as they were.
pub fn run(args: &ApplyArgs, out: impl Write) -> Result<(), CliError> {
    let set = input::coefficients(&args.coefficients)?;
    let reader = input::open(&args.file)?;
    let mut out = Some(out);
    let mut writer: Option<CsvWriter<_>> = None;
    ingest::for_each_csv_sample(reader, |sample| {
        // The columns are known from the first sample; the writer (and its header) start there.
        if writer.is_none()
            && let Some(out) = out.take()
        {
            let columns = CsvColumns {
                time: sample.t_s.is_some(),
                temperature: sample.temp_c.is_some(),
                decimals: args.decimals,
            };
            writer = Some(CsvWriter::new(out, columns)?);
        }
        let Some(writer) = writer.as_mut() else {
            return Ok(());
        };
        writer.write(&Sample {
            gyro: set.apply(sample.gyro),
            ..sample
        })
    })
    .map_err(|source| match source {
        ingest::IngestError::Consumer(e) => CliError::Output(e),
        source => CliError::Ingest {
            path: args.file.clone(),
            source,
        },
    })?;
    writer
        .map_or(Ok(()), CsvWriter::finish)
        .map_err(CliError::Output)
}
