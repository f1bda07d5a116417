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
    let result = match mapped(path)? {
        Some(map) => {
            let bytes = map.bytes();
            ingest::read_session_in_memory(bytes, format, options, &mut |n| map.release(n))
        }
        None => ingest::read_session(open(path)?, format, options),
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
struct Mapped {
    start: *mut libc::c_void,
    len: usize,
}

/// `path` mapped, when it is a non-empty regular file that can be mapped; `None` sends the
/// caller to the streaming reader (standard input, pipes, empty files, mapping refused).
fn mapped(path: &str) -> Result<Option<Mapped>, CliError> {
    if path == "-" {
        return Ok(None);
    }
    let file = File::open(path).map_err(|source| CliError::Io {
        path: path.to_string(),
        source,
    })?;
    let metadata = file.metadata().map_err(|source| CliError::Io {
        path: path.to_string(),
        source,
    })?;
    let Ok(len) = usize::try_from(metadata.len()) else {
        return Ok(None);
    };
    if !metadata.is_file() || len == 0 {
        return Ok(None);
    }
    // SAFETY: a fresh read-only private mapping of an open file descriptor, at an address the
    // kernel chooses; the result is checked. The mapping outlives the descriptor, which may be
    // closed when `file` drops.
    let start = unsafe {
        libc::mmap(
            std::ptr::null_mut(),
            len,
            libc::PROT_READ,
            libc::MAP_PRIVATE,
            std::os::fd::AsRawFd::as_raw_fd(&file),
            0,
        )
    };
    if start == libc::MAP_FAILED {
        return Ok(None);
    }
    Ok(Some(Mapped { start, len }))
}

impl Mapped {
    fn bytes(&self) -> &[u8] {
        // SAFETY: `len` readable bytes are mapped at `start` until `self` is dropped, and the
        // mapping is private and read-only, so nothing in this process writes them.
        unsafe { std::slice::from_raw_parts(self.start.cast::<u8>(), self.len) }
    }

    /// Gives back the pages wholly inside `bytes()[..n]`, which will not be read again: the
    /// resident size stays about one parse region however large the file is.
    fn release(&self, n: usize) {
        // SAFETY: `sysconf` has no preconditions.
        let page = usize::try_from(unsafe { libc::sysconf(libc::_SC_PAGESIZE) }).unwrap_or(4096);
        let whole = n.min(self.len) / page * page;
        if whole > 0 {
            // SAFETY: the range lies inside the mapping and at its (page-aligned) start. For a
            // read-only private file mapping, MADV_DONTNEED only drops the page table entries:
            // a later read would fault the same file contents back in. A failure only leaves
            // the pages resident.
            unsafe { libc::madvise(self.start, whole, libc::MADV_DONTNEED) };
        }
    }
}

impl Drop for Mapped {
    fn drop(&mut self) {
        // SAFETY: `start` and `len` are those of the mapping made in `mapped`, unmapped only
        // here; no slice of it outlives `self` (`bytes` borrows it).
        unsafe { libc::munmap(self.start, self.len) };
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
