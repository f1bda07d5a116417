//! How a session's raw bytes are stored: compressed, and always giving back the exact bytes the
//! client sent.
//!
//! - A client's own gzip or zstd body is kept as sent (`client_gzip` true, codec `gzip` or
//!   `zstd`; the column's name is older than zstd bodies and means "the client's own encoding"):
//!   a download returns those very bytes with its `Content-Encoding` when the client accepts it.
//! - A plain body is compressed with zstd at [`ZSTD_LEVEL`] with a hash table of
//!   2^[`ZSTD_HASH_LOG`] entries (codec `zstd`, server-compressed). zstd's level 1 takes about
//!   half the CPU time of gzip's fastest level (miniz_oxide), which was half of an upload's CPU
//!   time, and its frames are some 16% smaller (BENCHMARKS.md, "Uploads against the fit
//!   ceiling").
//! - Rows written before the codec column existed hold gzip (codec `gzip`, not `client_gzip`),
//!   and read as ever.
//!
//! The codec is a column (`sessions.raw_codec`), and the stored bytes must also start with that
//! codec's magic bytes: a row that disagrees with itself is corrupt, not guessed at.

use bytes::Bytes;
use std::io::{Read, Write};

/// zstd's compression level for stored sessions: its fastest regular level. Higher levels cost
/// several times the CPU for a few percent smaller rows.
pub const ZSTD_LEVEL: i32 = 1;
/// The log2 of the entries of zstd's match-finder hash table, 2^11 x 4 bytes = 8 KiB, which
/// stays in a core's L1 cache, for level 1's 2^13 (32 KiB) for inputs over 256 KiB. On the
/// standard session (3.03 MB of CSV) it took 23% less CPU time at a 0.7% smaller frame
/// (`examples/codec_cost.rs`; BENCHMARKS.md): the noise digits of a session leave few long
/// matches for a larger table to find.
pub const ZSTD_HASH_LOG: u32 = 11;

pub use crate::ingest::{GZIP_MAGIC, ZSTD_MAGIC};

/// A plain body up to this size is compressed in one call (at zstd's level 1, a few
/// milliseconds); a larger one in pieces of [`PIECE`], with the caller's check between them.
const ONE_SHOT: usize = 8 << 20;
/// How much of a large plain body is compressed between two checks of the caller's budget.
const PIECE: usize = 1 << 20;

/// A session's raw bytes as stored.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StoredRaw {
    /// The client's own gzip body, exactly as sent.
    ClientGzip(Vec<u8>),
    /// The client's own zstd body, exactly as sent.
    ClientZstd(Vec<u8>),
    /// Our gzip of the exact bytes sent (rows from before zstd).
    Gzip(Vec<u8>),
    /// Our zstd of the exact bytes sent.
    Zstd(Vec<u8>),
}

/// The content coding (RFC 9110) of a client's own compressed body.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClientCoding {
    Gzip,
    Zstd,
}

impl ClientCoding {
    /// The coding's name in `Content-Encoding` and `Accept-Encoding`.
    pub fn as_str(self) -> &'static str {
        match self {
            ClientCoding::Gzip => "gzip",
            ClientCoding::Zstd => "zstd",
        }
    }
}

/// Why [`StoredRaw::compress`] stopped.
#[derive(Debug, thiserror::Error)]
pub enum CompressError<E> {
    /// The caller's check between pieces said to stop (e.g. the fit budget ran out).
    #[error(transparent)]
    Stopped(E),
    #[error("compressing the raw session: {0}")]
    Io(#[from] std::io::Error),
}

/// Why the stored bytes could not be given back.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    #[error("the stored raw session does not decompress: {0}")]
    Corrupt(std::io::Error),
    #[error("the stored raw session inflates past {limit} bytes")]
    TooLarge { limit: u64 },
}

impl StoredRaw {
    /// What to store for an upload's `body`: a gzip or zstd body as it is (without a copy when
    /// nothing else holds the buffer), else the zstd of the exact bytes. `between_pieces` runs before
    /// compressing, and before every [`PIECE`] of a body larger than [`ONE_SHOT`], so a caller
    /// bounded in time can stop it.
    pub fn compress<E>(
        body: Bytes,
        mut between_pieces: impl FnMut() -> Result<(), E>,
    ) -> Result<Self, CompressError<E>> {
        if body.starts_with(&GZIP_MAGIC) {
            return Ok(StoredRaw::ClientGzip(Vec::from(body)));
        }
        if body.starts_with(&ZSTD_MAGIC) {
            return Ok(StoredRaw::ClientZstd(Vec::from(body)));
        }
        between_pieces().map_err(CompressError::Stopped)?;
        if body.len() <= ONE_SHOT {
            // One frame in one call: zstd reads the body where it is. Its streaming encoder
            // copies every piece into its window and matches across pieces by the slower
            // external-dictionary path, which cost a third more CPU for a 3 MB session.
            let mut compressor = zstd::bulk::Compressor::new(ZSTD_LEVEL)?;
            compressor.set_parameter(zstd::zstd_safe::CParameter::HashLog(ZSTD_HASH_LOG))?;
            return Ok(StoredRaw::Zstd(compressor.compress(&body)?));
        }
        let mut encoder =
            zstd::stream::write::Encoder::new(Vec::with_capacity(body.len() / 3 + 64), ZSTD_LEVEL)?;
        encoder.set_parameter(zstd::zstd_safe::CParameter::HashLog(ZSTD_HASH_LOG))?;
        // The frame header carries the size, as the one-shot frame's does.
        encoder.set_pledged_src_size(Some(body.len() as u64))?;
        encoder.include_contentsize(true)?;
        for (n, piece) in body.chunks(PIECE).enumerate() {
            if n > 0 {
                between_pieces().map_err(CompressError::Stopped)?;
            }
            encoder.write_all(piece)?;
        }
        Ok(StoredRaw::Zstd(encoder.finish()?))
    }

    /// The row's `raw_codec`, `client_gzip` and `raw` columns.
    pub fn columns(&self) -> (&'static str, bool, &[u8]) {
        match self {
            StoredRaw::ClientGzip(b) => ("gzip", true, b),
            StoredRaw::ClientZstd(b) => ("zstd", true, b),
            StoredRaw::Gzip(b) => ("gzip", false, b),
            StoredRaw::Zstd(b) => ("zstd", false, b),
        }
    }

    /// The stored bytes from the row's columns; a codec not known, or bytes that do not start
    /// as the codec's do, is an error saying which.
    pub fn from_columns(codec: &str, client_gzip: bool, raw: Vec<u8>) -> Result<Self, String> {
        let stored = match (codec, client_gzip) {
            ("gzip", true) => StoredRaw::ClientGzip(raw),
            ("gzip", false) => StoredRaw::Gzip(raw),
            ("zstd", false) => StoredRaw::Zstd(raw),
            ("zstd", true) => StoredRaw::ClientZstd(raw),
            (other, _) => return Err(format!("unknown codec {other:?}; expected gzip or zstd")),
        };
        let (magic, name): (&[u8], _) = match stored {
            StoredRaw::ClientGzip(_) | StoredRaw::Gzip(_) => (&GZIP_MAGIC, "gzip"),
            StoredRaw::ClientZstd(_) | StoredRaw::Zstd(_) => (&ZSTD_MAGIC, "zstd"),
        };
        if !stored.bytes().starts_with(magic) {
            return Err(format!(
                "the codec is {name} but the raw bytes do not start with its magic bytes"
            ));
        }
        Ok(stored)
    }

    /// The bytes as stored.
    pub fn bytes(&self) -> &[u8] {
        match self {
            StoredRaw::ClientGzip(b)
            | StoredRaw::ClientZstd(b)
            | StoredRaw::Gzip(b)
            | StoredRaw::Zstd(b) => b,
        }
    }

    /// Stored bytes the session readers take as they are (a client's gzip or zstd: `ingest`
    /// inflates them itself, within its own bounds, as on upload), or the session inflated
    /// here, at most `limit` bytes.
    pub fn readable(&self, limit: u64) -> Result<std::borrow::Cow<'_, [u8]>, DecodeError> {
        match self {
            StoredRaw::ClientGzip(b) | StoredRaw::ClientZstd(b) | StoredRaw::Gzip(b) => {
                Ok(std::borrow::Cow::Borrowed(b))
            }
            StoredRaw::Zstd(_) => self.original(limit).map(std::borrow::Cow::Owned),
        }
    }

    /// The exact bytes the client sent, inflated (a client's gzip too), at most `limit` bytes.
    pub fn original(&self, limit: u64) -> Result<Vec<u8>, DecodeError> {
        let bytes = self.bytes();
        let reader: Box<dyn Read + '_> = match self {
            StoredRaw::ClientGzip(_) | StoredRaw::Gzip(_) => {
                Box::new(flate2::read::MultiGzDecoder::new(bytes))
            }
            StoredRaw::ClientZstd(_) | StoredRaw::Zstd(_) => {
                Box::new(crate::ingest::zstd_decoder(bytes).map_err(DecodeError::Corrupt)?)
            }
        };
        let mut out = Vec::with_capacity(bytes.len().saturating_mul(3));
        reader
            .take(limit.saturating_add(1))
            .read_to_end(&mut out)
            .map_err(DecodeError::Corrupt)?;
        if out.len() as u64 > limit {
            return Err(DecodeError::TooLarge { limit });
        }
        Ok(out)
    }

    /// The client's own gzip or zstd body and its coding, to send back as it is; `None` for a
    /// body the server compressed, which is inflated first.
    pub fn client_encoded(&self) -> Option<(ClientCoding, &[u8])> {
        match self {
            StoredRaw::ClientGzip(b) => Some((ClientCoding::Gzip, b)),
            StoredRaw::ClientZstd(b) => Some((ClientCoding::Zstd, b)),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn never() -> Result<(), ()> {
        Ok(())
    }

    fn gzip(bytes: &[u8]) -> Vec<u8> {
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        e.write_all(bytes).unwrap();
        e.finish().unwrap()
    }

    /// Bytes of every value, larger than one shot: compressed in pieces.
    fn awkward() -> Vec<u8> {
        (0..(ONE_SHOT + PIECE + 12_345))
            .map(|i| (i * 7 % 251) as u8)
            .collect()
    }

    #[test]
    fn a_plain_body_round_trips_byte_for_byte_through_zstd() {
        let medium: Vec<u8> = (0..3_000_000u32).map(|i| (i % 97) as u8).collect();
        for body in [b"t_s,axis\n1,x\n".to_vec(), medium, awkward(), Vec::new()] {
            let stored = StoredRaw::compress(Bytes::from(body.clone()), never).unwrap();
            assert!(matches!(stored, StoredRaw::Zstd(_)));
            let (codec, client_gzip, raw) = stored.columns();
            let read = StoredRaw::from_columns(codec, client_gzip, raw.to_vec()).unwrap();
            assert_eq!(read.original(body.len() as u64).unwrap(), body);
            assert_eq!(
                read.readable(body.len() as u64).unwrap().as_ref(),
                &body[..]
            );
        }
    }

    #[test]
    fn a_client_gzip_is_kept_as_sent_and_old_gzip_rows_still_read() {
        let session = b"t_s,axis,rate_dps,gx,gy,gz\n0,x,1,1,0,0\n".repeat(100);
        let sent = gzip(&session);
        let stored = StoredRaw::compress(Bytes::from(sent.clone()), never).unwrap();
        assert_eq!(
            stored.client_encoded(),
            Some((ClientCoding::Gzip, &sent[..]))
        );
        assert_eq!(stored.columns(), ("gzip", true, &sent[..]));
        assert_eq!(stored.readable(1 << 20).unwrap().as_ref(), &sent[..]);
        let old = StoredRaw::from_columns("gzip", false, gzip(&session)).unwrap();
        assert_eq!(old.client_encoded(), None);
        assert_eq!(old.original(1 << 20).unwrap(), session);
    }

    #[test]
    fn a_client_zstd_is_kept_as_sent_and_reads_back() {
        let session = b"t_s,axis,rate_dps,gx,gy,gz\n0,x,1,1,0,0\n".repeat(100);
        let sent = zstd::bulk::compress(&session, 19).unwrap();
        let stored = StoredRaw::compress(Bytes::from(sent.clone()), never).unwrap();
        assert_eq!(
            stored.client_encoded(),
            Some((ClientCoding::Zstd, &sent[..]))
        );
        assert_eq!(stored.columns(), ("zstd", true, &sent[..]));
        assert_eq!(stored.readable(1 << 20).unwrap().as_ref(), &sent[..]);
        let read = StoredRaw::from_columns("zstd", true, sent).unwrap();
        assert_eq!(read.original(1 << 20).unwrap(), session);
        assert!(matches!(
            read.original(session.len() as u64 - 1),
            Err(DecodeError::TooLarge { .. })
        ));
    }

    #[test]
    fn rows_that_disagree_with_themselves_are_refused() {
        let zstd = StoredRaw::compress(Bytes::from_static(b"a,b\n"), never).unwrap();
        let frame = zstd.bytes().to_vec();
        let e = StoredRaw::from_columns("gzip", false, frame.clone()).unwrap_err();
        assert!(e.contains("magic"), "{e}");
        let e = StoredRaw::from_columns("brotli", false, frame.clone()).unwrap_err();
        assert!(e.contains("unknown codec \"brotli\""), "{e}");
        let e = StoredRaw::from_columns("zstd", true, b"a,b\n".to_vec()).unwrap_err();
        assert!(e.contains("magic"), "{e}");
    }

    #[test]
    fn inflating_is_bounded_and_damage_is_an_error() {
        let body = awkward();
        let stored = StoredRaw::compress(Bytes::from(body.clone()), never).unwrap();
        let limit = body.len() as u64 - 1;
        assert!(matches!(
            stored.original(limit),
            Err(DecodeError::TooLarge { limit: l }) if l == limit
        ));
        let mut damaged = stored.bytes().to_vec();
        let middle = damaged.len() / 2;
        damaged.truncate(middle);
        let damaged = StoredRaw::from_columns("zstd", false, damaged).unwrap();
        assert!(matches!(
            damaged.original(1 << 30),
            Err(DecodeError::Corrupt(_))
        ));
    }

    #[test]
    fn the_caller_can_stop_it_between_pieces() {
        let mut checks = 0;
        let stopped = StoredRaw::compress(Bytes::from(awkward()), || {
            checks += 1;
            if checks == 2 {
                Err("out of budget")
            } else {
                Ok(())
            }
        });
        assert!(matches!(
            stopped,
            Err(CompressError::Stopped("out of budget"))
        ));
    }
}
