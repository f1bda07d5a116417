//! Transparent gzip and zstd: a session may be uploaded compressed, recognised by the magic
//! bytes of a gzip member (RFC 1952) or a zstd frame (RFC 8878) rather than by a file name,
//! which an HTTP body or a pipe does not have.
//!
//! [`Bounded`] is the reader a server puts in front of the parsers: it inflates gzip and zstd
//! itself with a limit on the inflated size, stopping as soon as the limit is crossed, and checks
//! a [`Budget`] (deadline, cancellation) at every read, so that reading a session is bounded in
//! size and time like the fit.
//!
//! A zstd decoder holds the frame's whole window in memory, which the frame header chooses (up
//! to 3.75 TB by the format). Decoders here refuse a window over [`ZSTD_WINDOW_LOG_MAX`]: a
//! decoder then holds at most 8 MiB of window plus its 128 KiB block buffer and input buffer.

use super::error::IngestError;
use crate::calib::budget::{Budget, OutOfBudget};
use flate2::read::MultiGzDecoder;
use std::io::{self, BufReader, Read};

/// The first bytes of a gzip member (RFC 1952).
pub const GZIP_MAGIC: [u8; 2] = [0x1f, 0x8b];
/// The first bytes of a zstd frame (RFC 8878), little-endian 0xFD2FB528.
pub const ZSTD_MAGIC: [u8; 4] = [0x28, 0xb5, 0x2f, 0xfd];
/// The largest zstd window a decoder accepts, as a power of two: 2^23 = 8 MiB, the window of
/// zstd's level 19 (the highest regular level) on large inputs, so that a frame made by any
/// regular level decodes; `--long` and `--ultra` frames (up to 128 MiB and more) are refused.
pub const ZSTD_WINDOW_LOG_MAX: u32 = 23;

/// How many bytes are read to tell the input's form: a zstd frame header at most (RFC 8878,
/// section 3.1.1.1), to see whether it names a dictionary.
const SNIFFED: usize = 18;

/// The zstd decoder of a stream; its input is read in zstd's recommended pieces.
type ZstdDecoder<R> = zstd::stream::read::Decoder<'static, BufReader<Replay<R>>>;

/// A zstd decoder for `inner` that refuses a window over [`ZSTD_WINDOW_LOG_MAX`].
pub fn zstd_decoder<R: io::BufRead>(
    inner: R,
) -> io::Result<zstd::stream::read::Decoder<'static, R>> {
    let mut decoder = zstd::stream::read::Decoder::with_buffer(inner)?;
    decoder.window_log_max(ZSTD_WINDOW_LOG_MAX)?;
    Ok(decoder)
}

/// Replays the bytes read while sniffing, then reads on from the inner reader. Remembers whether
/// the inner reader failed, so that an error coming out of a decoder can be told apart: the
/// source's own I/O error, or corrupt compressed data.
pub(crate) struct Replay<R> {
    prefix: [u8; SNIFFED],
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
    Zstd(Box<ZstdDecoder<R>>),
}

impl<R: Read> Source<R> {
    /// Looks at the first bytes to decide whether the input is gzip, zstd or plain. A zstd
    /// frame that names a dictionary is refused here: without it, zstd would call the data
    /// corrupt.
    pub(crate) fn sniff(mut inner: R) -> Result<Self, IngestError> {
        let mut prefix = [0u8; SNIFFED];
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
        Ok(if end >= 2 && prefix[..2] == GZIP_MAGIC {
            Source::Gzip(Box::new(MultiGzDecoder::new(replay)))
        } else if end >= ZSTD_MAGIC.len() && prefix[..4] == ZSTD_MAGIC {
            if let Some(id) = zstd::zstd_safe::get_dict_id_from_frame(&prefix[..end]) {
                return Err(IngestError::Zstd(io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!(
                        "the frame was compressed with dictionary {id}, which gyrocal does \
                         not have: compress without a dictionary"
                    ),
                )));
            }
            let buffered = BufReader::with_capacity(zstd::zstd_safe::DCtx::in_size(), replay);
            Source::Zstd(Box::new(zstd_decoder(buffered).map_err(IngestError::Io)?))
        } else {
            Source::Plain(replay)
        })
    }

    /// Whether the stream is inflated from gzip or zstd.
    fn compressed(&self) -> bool {
        !matches!(self, Source::Plain(_))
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
                Source::Zstd(decoder) => decoder.read(buf).map_err(|e| {
                    if decoder.get_ref().get_ref().inner_failed {
                        IngestError::Io(e)
                    } else {
                        IngestError::Zstd(e)
                    }
                }),
            };
            match result {
                Err(IngestError::Io(e)) | Err(IngestError::Gzip(e)) | Err(IngestError::Zstd(e))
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
    #[error("invalid zstd data: {0}")]
    Zstd(#[source] io::Error),
    #[error(
        "the zstd frame needs a window of more than {} MiB, the server's bound on a decoder's \
         memory: compress at a regular level (1 to 19), without --long or --ultra",
        (1u64 << ZSTD_WINDOW_LOG_MAX) >> 20
    )]
    ZstdWindowTooLarge,
    #[error(
        "the compressed data holds compressed data again (gzip or zstd): compress a session once"
    )]
    Nested,
    #[error(transparent)]
    OutOfBudget(OutOfBudget),
}

impl BoundedError {
    /// A zstd decoder's error by its cause: zstd reports them as text only (ZSTD_getErrorName),
    /// so the window over the bound, which a client can fix, is told apart by it.
    fn of_zstd(e: io::Error) -> Self {
        if e.to_string().contains("Frame requires too much memory") {
            BoundedError::ZstdWindowTooLarge
        } else {
            BoundedError::Zstd(e)
        }
    }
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

/// A session's bytes, gzip or zstd inflated with a limit, every read within a budget. The
/// parsers then see plain text: a gzip member or zstd frame inside the inflated data is refused
/// rather than inflated again without a limit (a session's text never starts with the byte 0x1f
/// or 0x28 0xb5).
pub struct Bounded<R> {
    source: Source<R>,
    inflated: u64,
    limit: u64,
    budget: Budget,
    /// The first four inflated bytes, to refuse compressed data inside compressed data.
    head: Vec<u8>,
}

impl<R: Read> Bounded<R> {
    /// `limit` bounds the inflated size of gzip and zstd input; plain input is passed through as
    /// it is (a body limit bounds it already).
    pub fn new(inner: R, limit: u64, budget: Budget) -> Result<Self, IngestError> {
        Ok(Bounded {
            source: Source::sniff(inner)?,
            inflated: 0,
            limit,
            budget,
            head: Vec::with_capacity(ZSTD_MAGIC.len()),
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
        let compressed = self.source.compressed();
        let n = self.source.read(buf).map_err(|e| match e {
            IngestError::Gzip(e) => Self::fail(BoundedError::Gzip(e)),
            IngestError::Zstd(e) => Self::fail(BoundedError::of_zstd(e)),
            IngestError::Io(e) => e,
            other => io::Error::other(other.to_string()),
        })?;
        if !compressed {
            return Ok(n);
        }
        self.inflated += n as u64;
        if self.inflated > self.limit {
            return Err(Self::fail(BoundedError::InflatedTooLarge {
                limit: self.limit,
            }));
        }
        if self.head.len() < ZSTD_MAGIC.len() {
            let more = (ZSTD_MAGIC.len() - self.head.len()).min(n);
            self.head.extend_from_slice(&buf[..more]);
            if self.head.starts_with(&GZIP_MAGIC) || self.head == ZSTD_MAGIC {
                return Err(Self::fail(BoundedError::Nested));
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

    /// Reads `bomb` through a [`Bounded`] of `limit` in 64 KiB reads until it is refused: the
    /// bytes read before, and the refusal.
    fn read_until_refused(bomb: &[u8], limit: u64) -> (u64, std::io::Error) {
        let mut reader = Bounded::new(bomb, limit, Budget::unlimited()).unwrap();
        let mut buf = vec![0u8; 64 * 1024];
        let mut total = 0u64;
        loop {
            match reader.read(&mut buf) {
                Ok(0) => panic!("the bomb was read to its end"),
                Ok(n) => total += n as u64,
                Err(e) => return (total, e),
            }
        }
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
        let (total, err) = read_until_refused(&bomb, 1 << 20);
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
        assert!(matches!(bounded_error(err), BoundedError::Nested));
        let mut data = gzip(&[b'x'; 1000]);
        data.truncate(data.len() / 2);
        let err = bounded(&data, 1 << 20).unwrap_err();
        assert!(matches!(bounded_error(err), BoundedError::Gzip(_)));
    }

    fn zstd(data: &[u8], level: i32) -> Vec<u8> {
        zstd::bulk::compress(data, level).unwrap()
    }

    #[test]
    fn zstd_is_recognised_and_concatenated_frames_are_read() {
        let mut data = zstd(b"first,", 1);
        data.extend(zstd(b"second", 19));
        assert_eq!(read_all(&data).unwrap(), b"first,second");
        assert_eq!(bounded(&data, 100).unwrap(), b"first,second");
        // Three of the four magic bytes are plain text (a session never starts so, but the
        // sniff must not mistake them).
        assert_eq!(read_all(&ZSTD_MAGIC[..3]).unwrap(), &ZSTD_MAGIC[..3]);
    }

    #[test]
    fn bounded_stops_a_zstd_bomb_at_the_limit() {
        // 64 MiB of zeros in one frame of a few KiB.
        let bomb = zstd(&vec![0u8; 64 << 20], 1);
        assert!(bomb.len() < 64 << 10, "{}", bomb.len());
        let (total, err) = read_until_refused(&bomb, 1 << 20);
        assert!(matches!(
            bounded_error(err),
            BoundedError::InflatedTooLarge { limit: 0x10_0000 }
        ));
        assert!(total <= 1 << 20, "{total}");
    }

    #[test]
    fn bounded_refuses_a_zstd_window_over_the_bound_a_dictionary_and_damage() {
        // A long-distance-matching frame with a 2^24 window: over the bound, refused from its
        // header, before any window is allocated.
        let data = vec![b'x'; 1 << 16];
        let mut c = zstd::bulk::Compressor::new(3).unwrap();
        c.set_parameter(zstd::zstd_safe::CParameter::EnableLongDistanceMatching(
            true,
        ))
        .unwrap();
        c.set_parameter(zstd::zstd_safe::CParameter::WindowLog(
            ZSTD_WINDOW_LOG_MAX + 1,
        ))
        .unwrap();
        c.set_parameter(zstd::zstd_safe::CParameter::ContentSizeFlag(false))
            .unwrap();
        let mut wide = Vec::new();
        {
            use std::io::Write;
            let mut e = zstd::stream::write::Encoder::with_context(&mut wide, c.context_mut());
            e.write_all(&data).unwrap();
            e.finish().unwrap();
        }
        let err = bounded(&wide, 1 << 20).unwrap_err();
        assert!(
            matches!(bounded_error(err), BoundedError::ZstdWindowTooLarge),
            "window log {} refused",
            ZSTD_WINDOW_LOG_MAX + 1
        );
        // The same data at the bound itself decodes.
        let mut c = zstd::bulk::Compressor::new(3).unwrap();
        c.set_parameter(zstd::zstd_safe::CParameter::WindowLog(ZSTD_WINDOW_LOG_MAX))
            .unwrap();
        c.set_parameter(zstd::zstd_safe::CParameter::ContentSizeFlag(false))
            .unwrap();
        let mut at_bound = Vec::new();
        {
            use std::io::Write;
            let mut e = zstd::stream::write::Encoder::with_context(&mut at_bound, c.context_mut());
            e.write_all(&data).unwrap();
            e.finish().unwrap();
        }
        assert_eq!(bounded(&at_bound, 1 << 20).unwrap(), data);

        // A frame naming dictionary 7 (RFC 8878, 3.1.1.1): the header descriptor 0x21 says one
        // segment, a 1-byte dictionary id and a 1-byte content size (5), then one raw block of
        // 5 bytes (block header (5 << 3) | last = 0x29). (A raw-content dictionary has no id:
        // its frames read as corrupt data without it, and are refused as such.)
        let mut with_dictionary = ZSTD_MAGIC.to_vec();
        with_dictionary.extend_from_slice(&[0x21, 7, 5, 0x29, 0, 0]);
        with_dictionary.extend_from_slice(b"a,b\n\n");
        let Err(IngestError::Zstd(e)) =
            Bounded::new(&with_dictionary[..], 1 << 20, Budget::unlimited())
        else {
            panic!("a frame with a dictionary was taken");
        };
        assert!(e.to_string().contains("compressed with dictionary"), "{e}");

        let mut damaged = zstd(&[b'x'; 1000], 1);
        damaged.truncate(damaged.len() - 3);
        let err = bounded(&damaged, 1 << 20).unwrap_err();
        assert!(matches!(bounded_error(err), BoundedError::Zstd(_)));
        let mut trailing = zstd(b"axis", 1);
        trailing.extend_from_slice(b"garbage after the frame");
        let err = bounded(&trailing, 1 << 20).unwrap_err();
        assert!(matches!(bounded_error(err), BoundedError::Zstd(_)));
    }

    #[test]
    fn bounded_refuses_compressed_data_inside_compressed_data() {
        for twice in [
            zstd(&zstd(b"axis,rate_dps,gx,gy,gz\n", 1), 1),
            zstd(&gzip(b"axis,rate_dps,gx,gy,gz\n"), 1),
            gzip(&zstd(b"axis,rate_dps,gx,gy,gz\n", 1)),
        ] {
            let err = bounded(&twice, 1 << 20).unwrap_err();
            assert!(matches!(bounded_error(err), BoundedError::Nested));
        }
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
