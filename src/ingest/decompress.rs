//! Transparent gzip: a session may be uploaded compressed, recognised by the gzip magic bytes
//! rather than by a file name, which an HTTP body or a pipe does not have.

use super::error::IngestError;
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
