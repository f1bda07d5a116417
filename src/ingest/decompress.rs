//! Transparent gzip: a session may be uploaded compressed, recognised by the gzip magic bytes
//! rather than by a file name, which an HTTP body or a pipe does not have.
//!
//! [`Bounded`] is the reader a server puts in front of the parsers: it inflates gzip itself with
//! a limit on the inflated size, stopping as soon as the limit is crossed, and checks a
//! [`Budget`] (deadline, cancellation) at every read, so that reading a session is bounded in
//! size and time like the fit.

use super::error::IngestError;
use crate::calib::budget::{Budget, OutOfBudget};
use flate2::read::MultiGzDecoder;
use std::io::{self, Read};

const GZIP_MAGIC: [u8; 2] = [0x1f, 0x8b];

/// Replays the bytes read while sniffing, then reads on from the inner reader. Remembers whether
/// the inner reader failed, so that an error coming out of the gzip decoder can be told apart:
/// the source's own I/O error, or corrupt compressed data.
pub(crate) struct Replay<R> {
    prefix: [u8; 2],
    start: usize,
    end: usize,
    inner: R,
    inner_failed: bool,
}

impl<R: Read> Read for Replay<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.start < self.end {
            let n = (self.end - self.start).min(buf.len());
            buf[..n].copy_from_slice(&self.prefix[self.start..self.start + n]);
            self.start += n;
            return Ok(n);
        }
        self.inner.read(buf).inspect_err(|e| {
            if e.kind() != io::ErrorKind::Interrupted {
                self.inner_failed = true;
            }
        })
    }
}

/// The decompressed byte stream of a session.
pub(crate) enum Source<R> {
    Plain(Replay<R>),
    Gzip(Box<MultiGzDecoder<Replay<R>>>),
}

impl<R: Read> Source<R> {
    /// Looks at the first two bytes to decide whether the input is gzip.
    pub(crate) fn sniff(mut inner: R) -> Result<Self, IngestError> {
        let mut prefix = [0u8; 2];
        let mut end = 0;
        while end < prefix.len() {
            match inner.read(&mut prefix[end..]) {
                Ok(0) => break,
                Ok(n) => end += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(IngestError::Io(e)),
            }
        }
        let replay = Replay {
            prefix,
            start: 0,
            end,
            inner,
            inner_failed: false,
        };
        Ok(if end == 2 && prefix == GZIP_MAGIC {
            Source::Gzip(Box::new(MultiGzDecoder::new(replay)))
        } else {
            Source::Plain(replay)
        })
    }

    /// Reads decompressed bytes; `Ok(0)` only at the end of the stream.
    pub(crate) fn read(&mut self, buf: &mut [u8]) -> Result<usize, IngestError> {
        loop {
            let result = match self {
                Source::Plain(replay) => replay.read(buf).map_err(IngestError::Io),
                Source::Gzip(decoder) => decoder.read(buf).map_err(|e| {
                    if decoder.get_ref().inner_failed {
                        IngestError::Io(e)
                    } else {
                        IngestError::Gzip(e)
                    }
                }),
            };
            match result {
                Err(IngestError::Io(e)) | Err(IngestError::Gzip(e))
                    if e.kind() == io::ErrorKind::Interrupted => {}
                other => return other,
            }
        }
    }

    /// Fills `buf` as far as the stream allows; a short count means the stream ended.
    pub(crate) fn fill(&mut self, buf: &mut [u8]) -> Result<usize, IngestError> {
        let mut filled = 0;
        while filled < buf.len() {
            match self.read(&mut buf[filled..])? {
                0 => break,
                n => filled += n,
            }
        }
        Ok(filled)
    }
}

/// Why a [`Bounded`] reader stopped; it reaches the caller as the inner error of an
/// [`IngestError::Io`] (see [`BoundedError::of`]).
#[derive(Debug, thiserror::Error)]
pub enum BoundedError {
    #[error("the session inflates to more than {limit} bytes")]
    InflatedTooLarge { limit: u64 },
    #[error("invalid gzip data: {0}")]
    Gzip(#[source] io::Error),
    #[error("the gzip data holds gzip data again: compress a session once")]
    NestedGzip,
    #[error(transparent)]
    OutOfBudget(OutOfBudget),
}

impl BoundedError {
    /// The [`BoundedError`] an ingest error carries, if a [`Bounded`] reader caused it.
    pub fn of(error: &IngestError) -> Option<&BoundedError> {
        match error {
            IngestError::Io(e) => e.get_ref()?.downcast_ref::<BoundedError>(),
            _ => None,
        }
    }
}

/// A session's bytes, gzip inflated with a limit, every read within a budget. The parsers then
/// see plain text: a gzip member inside the inflated data is refused rather than inflated again
/// without a limit (a session's text never starts with the byte 0x1f).
pub struct Bounded<R> {
    source: Source<R>,
    inflated: u64,
    limit: u64,
    budget: Budget,
    /// The first two inflated bytes, to refuse gzip inside gzip.
    head: Vec<u8>,
}

impl<R: Read> Bounded<R> {
    /// `limit` bounds the inflated size of gzip input; plain input is passed through as it is
    /// (a body limit bounds it already).
    pub fn new(inner: R, limit: u64, budget: Budget) -> Result<Self, IngestError> {
        Ok(Bounded {
            source: Source::sniff(inner)?,
            inflated: 0,
            limit,
            budget,
            head: Vec::with_capacity(2),
        })
    }

    fn fail(error: BoundedError) -> io::Error {
        io::Error::other(error)
    }
}

impl<R: Read> Read for Bounded<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        self.budget
            .check()
            .map_err(|out| Self::fail(BoundedError::OutOfBudget(out)))?;
        let gzip = matches!(self.source, Source::Gzip(_));
        let n = self.source.read(buf).map_err(|e| match e {
            IngestError::Gzip(e) => Self::fail(BoundedError::Gzip(e)),
            IngestError::Io(e) => e,
            other => io::Error::other(other.to_string()),
        })?;
        if !gzip {
            return Ok(n);
        }
        self.inflated += n as u64;
        if self.inflated > self.limit {
            return Err(Self::fail(BoundedError::InflatedTooLarge {
                limit: self.limit,
            }));
        }
        if self.head.len() < GZIP_MAGIC.len() {
            let more = (GZIP_MAGIC.len() - self.head.len()).min(n);
            self.head.extend_from_slice(&buf[..more]);
            if self.head == GZIP_MAGIC {
                return Err(Self::fail(BoundedError::NestedGzip));
            }
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flate2::{Compression, write::GzEncoder};
    use std::io::Write;

    fn gzip(data: &[u8]) -> Vec<u8> {
        let mut encoder = GzEncoder::new(Vec::new(), Compression::fast());
        encoder.write_all(data).unwrap();
        encoder.finish().unwrap()
    }

    fn read_all(input: &[u8]) -> Result<Vec<u8>, IngestError> {
        let mut source = Source::sniff(input)?;
        let mut out = vec![0u8; 1 << 16];
        let n = source.fill(&mut out)?;
        out.truncate(n);
        Ok(out)
    }

    #[test]
    fn plain_input_passes_through_including_short_inputs() {
        assert_eq!(read_all(b"").unwrap(), b"");
        assert_eq!(read_all(b"a").unwrap(), b"a");
        assert_eq!(read_all(b"\x1f").unwrap(), b"\x1f");
        assert_eq!(read_all(b"axis,rate").unwrap(), b"axis,rate");
    }

    #[test]
    fn gzip_is_recognised_and_concatenated_members_are_read() {
        let mut data = gzip(b"first,");
        data.extend(gzip(b"second"));
        assert_eq!(read_all(&data).unwrap(), b"first,second");
    }

    #[test]
    fn corrupt_gzip_is_a_gzip_error() {
        let mut data = gzip(b"some text that compresses");
        let len = data.len();
        data.truncate(len - 6);
        assert!(matches!(read_all(&data), Err(IngestError::Gzip(_))));
        assert!(matches!(
            read_all(b"\x1f\x8bnot gzip at all"),
            Err(IngestError::Gzip(_))
        ));
    }

    fn bounded(input: &[u8], limit: u64) -> io::Result<Vec<u8>> {
        let mut out = Vec::new();
        Bounded::new(input, limit, Budget::unlimited())
            .map_err(io::Error::other)?
            .read_to_end(&mut out)?;
        Ok(out)
    }

    fn bounded_error(e: io::Error) -> BoundedError {
        *e.into_inner()
            .expect("an inner error")
            .downcast::<BoundedError>()
            .expect("a BoundedError")
    }

    #[test]
    fn bounded_inflates_up_to_the_limit_and_stops_past_it() {
        let data = gzip(&[b'x'; 10_000]);
        assert_eq!(bounded(&data, 10_000).unwrap(), vec![b'x'; 10_000]);
        let err = bounded(&data, 9_999).unwrap_err();
        assert!(matches!(
            bounded_error(err),
            BoundedError::InflatedTooLarge { limit: 9_999 }
        ));
        // Plain input is not limited here: the body limit bounds it.
        assert_eq!(bounded(&[b'y'; 100], 10).unwrap(), vec![b'y'; 100]);
    }

    #[test]
    fn bounded_stops_a_bomb_after_reading_little_of_it() {
        // 64 members of 1 MiB of zeros each: 64 MiB inflated from about 64 KiB.
        let member = gzip(&vec![0u8; 1 << 20]);
        let bomb: Vec<u8> = member
            .iter()
            .copied()
            .cycle()
            .take(member.len() * 64)
            .collect();
        let mut reader = Bounded::new(&bomb[..], 1 << 20, Budget::unlimited()).unwrap();
        let mut buf = vec![0u8; 64 * 1024];
        let mut total = 0u64;
        let err = loop {
            match reader.read(&mut buf) {
                Ok(0) => panic!("the bomb was read to its end"),
                Ok(n) => total += n as u64,
                Err(e) => break e,
            }
        };
        assert!(matches!(
            bounded_error(err),
            BoundedError::InflatedTooLarge { .. }
        ));
        // Stopped within one read of the limit.
        assert!(total <= 1 << 20, "{total}");
    }

    #[test]
    fn bounded_refuses_gzip_inside_gzip_and_names_corrupt_data() {
        let twice = gzip(&gzip(b"axis,rate_dps,gx,gy,gz\n"));
        let err = bounded(&twice, 1 << 20).unwrap_err();
        assert!(matches!(bounded_error(err), BoundedError::NestedGzip));
        let mut data = gzip(&[b'x'; 1000]);
        data.truncate(data.len() / 2);
        let err = bounded(&data, 1 << 20).unwrap_err();
        assert!(matches!(bounded_error(err), BoundedError::Gzip(_)));
    }

    #[test]
    fn bounded_stops_once_the_budget_runs_out() {
        let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
        let budget = Budget::unlimited().cancelled_by(flag);
        let mut reader = Bounded::new(&b"axis"[..], 10, budget).unwrap();
        let err = reader.read(&mut [0u8; 4]).unwrap_err();
        assert!(matches!(
            bounded_error(err),
            BoundedError::OutOfBudget(OutOfBudget::Cancelled)
        ));
    }

    #[test]
    fn source_failures_stay_io_errors_behind_gzip() {
        struct Failing(Vec<u8>);
        impl Read for Failing {
            fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
                if self.0.is_empty() {
                    return Err(io::Error::other("disk on fire"));
                }
                let n = self.0.len().min(buf.len()).min(8);
                buf[..n].copy_from_slice(&self.0[..n]);
                self.0.drain(..n);
                Ok(n)
            }
        }
        let mut data = gzip(&[b'x'; 1000]);
        data.truncate(data.len() / 2);
        let mut source = Source::sniff(Failing(data)).unwrap();
        let mut out = vec![0u8; 4096];
        assert!(matches!(source.fill(&mut out), Err(IngestError::Io(_))));
    }
}
