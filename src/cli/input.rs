//! Opening the files the commands read.

use super::CliError;
use crate::calib::coefficients::CoefficientSet;
use crate::ingest::{self, IngestOptions, ParsedSession, SessionFormat};
use memmap2::{Mmap, MmapOptions, UncheckedAdvice};
use std::fs::File;
use std::io::{self, BufReader, Read};

/// What a command reads its input from.
pub enum Input {
    /// A non-empty regular file, mapped.
    Mapped(Mapped),
    /// Standard input, a pipe, an empty file, or a file the kernel would not map.
    Stream(Box<dyn Read>),
}

/// The error of a failed open or stat of `path`.
fn io_error(path: &str) -> impl FnOnce(io::Error) -> CliError + '_ {
    move |source| CliError::Io {
        path: path.to_string(),
        source,
    }
}

/// A file path, or `-` for standard input, as a stream.
pub fn open(path: &str) -> Result<Box<dyn Read>, CliError> {
    if path == "-" {
        return Ok(Box::new(io::stdin().lock()));
    }
    let file = File::open(path).map_err(io_error(path))?;
    Ok(stream(file))
}

fn stream(file: File) -> Box<dyn Read> {
    Box::new(BufReader::with_capacity(1 << 16, file))
}

/// A file path, or `-` for standard input: mapped when it is a non-empty regular file, else
/// streamed. The file is opened once for either.
pub fn input(path: &str) -> Result<Input, CliError> {
    if path == "-" {
        return open(path).map(Input::Stream);
    }
    let file = File::open(path).map_err(io_error(path))?;
    let metadata = file.metadata().map_err(io_error(path))?;
    Ok(match Mapped::of(&file, &metadata) {
        Some(map) => Input::Mapped(map),
        None => Input::Stream(stream(file)),
    })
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
    let result = match input(path)? {
        Input::Mapped(map) => {
            ingest::read_session_in_memory(map.bytes(), format, options, &mut |n| map.release(n))
        }
        Input::Stream(reader) => ingest::read_session(reader, format, options),
    };
    result.map_err(|source| CliError::Ingest {
        path: path.to_string(),
        source,
    })
}

/// A regular file mapped read-only. The parser reads straight from the page cache: no `read`
/// copies the file into a buffer region by region, waiting between regions, and pages are
/// faulted in by the parse threads themselves, 16 at a time (the kernel's fault-around).
/// 3.03 MB standard session: BENCHMARKS.md, "Engine, issue 10 speed, 2026-12-21".
///
/// A file truncated by another process while it is mapped would end the process with SIGBUS
/// when a page past the new end is read; a session file being rewritten under `gyrocal fit`
/// is not a case worth a copy of every byte.
pub struct Mapped(Mmap);

/// Pages are given back in whole multiples of this, a multiple of the page sizes of x86-64 and
/// arm64 Linux (4, 16 or 64 KiB): `madvise` rounds a length up to whole pages, which would drop
/// a page still to be read. At most 64 KiB more than needed stays resident.
const RELEASE_GRANULE: usize = 64 << 10;

impl Mapped {
    /// `file` mapped, when it is a non-empty regular file that can be mapped; `None` sends the
    /// caller to the streaming reader.
    fn of(file: &File, metadata: &std::fs::Metadata) -> Option<Mapped> {
        let len = usize::try_from(metadata.len()).ok()?;
        if !metadata.is_file() || len == 0 {
            return None;
        }
        // SAFETY: a private read-only mapping of the file's current length (given, so that
        // memmap2 does not stat the file again). Nothing in this process writes the file; a
        // file shortened by another process is the SIGBUS case above. The mapping outlives
        // the descriptor, which may be closed when `file` drops.
        let map = unsafe { MmapOptions::new().len(len).map_copy_read_only(file) };
        map.ok().map(Mapped)
    }

    pub fn bytes(&self) -> &[u8] {
        &self.0
    }

    /// Gives back the pages wholly inside `bytes()[..n]`, which will not be read again: the
    /// resident size stays about one parse region however large the file is. Once the whole
    /// file is read nothing is done: the map is dropped next, and unmapping gives the pages back
    /// anyway (the `madvise` of a 3 MB file's pages cost ~75 µs of a 5.7 ms `gyrocal fit`).
    pub fn release(&self, n: usize) {
        if n >= self.0.len() {
            return;
        }
        let whole = n / RELEASE_GRANULE * RELEASE_GRANULE;
        if whole > 0 {
            // SAFETY: the range lies inside the mapping and at its (page-aligned) start. For a
            // read-only private file mapping, MADV_DONTNEED only drops the page table entries:
            // a later read would fault the same file contents back in, so the bytes borrowed
            // from `bytes()` do not change. A failure only leaves the pages resident.
            let _ = unsafe {
                self.0
                    .unchecked_advise_range(UncheckedAdvice::DontNeed, 0, whole)
            };
        }
    }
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
