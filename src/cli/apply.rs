use super::CliError;
use super::input::{self, Input};
use crate::calib::sample::Sample;
use crate::ingest::{self, CsvColumns, CsvWriter};
use clap::Args;
use std::io::Write;

#[derive(Debug, Args)]
pub struct ApplyArgs {
    /// Coefficient set, as written by `gyrocal fit --format json`.
    #[arg(long, value_name = "C.json")]
    pub coefficients: String,
    /// Session CSV (plain, gzip- or zstd-compressed), or `-` for stdin.
    pub file: String,
    /// Decimals written per value (default: the shortest text that reads back exactly).
    #[arg(long)]
    pub decimals: Option<u8>,
}

/// Passes the samples of `file` through the correction and writes them as CSV with the same
/// columns: `gx, gy, gz` corrected, `axis`, `rate_dps`, `t_s`, `temp_c` as they were. A regular
/// file is read mapped, as `gyrocal fit` reads it; standard input and pipes are streamed.
pub fn run(args: &ApplyArgs, out: impl Write) -> Result<(), CliError> {
    let set = input::coefficients(&args.coefficients)?;
    let mut out = Some(out);
    let mut writer: Option<CsvWriter<_>> = None;
    let mut correct = |sample: Sample| {
        let writer = match &mut writer {
            Some(writer) => writer,
            // The columns are known from the first sample; the writer (and its header) start there.
            None => {
                let columns = CsvColumns {
                    time: sample.t_s.is_some(),
                    temperature: sample.temp_c.is_some(),
                    decimals: args.decimals,
                };
                let out = out.take().expect("only the first sample starts the writer");
                writer.insert(CsvWriter::new(out, columns)?)
            }
        };
        writer.write(&Sample {
            gyro: set.apply(sample.gyro),
            ..sample
        })
    };
    let pass = match input::input(&args.file)? {
        Input::Mapped(map) => {
            ingest::for_each_csv_sample_in_memory(map.bytes(), &mut correct, &mut |n| {
                map.release(n)
            })
        }
        Input::Stream(reader) => ingest::for_each_csv_sample(reader, &mut correct),
    };
    pass.map_err(|source| match source {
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
