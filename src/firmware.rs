//! The compact binary form of a coefficient set for firmware, and its canonical bytes.
//!
//! One fixed little-endian layout (documented byte for byte in `docs/firmware-format.md`):
//! a 264-byte header (magic `GYRO`, layout version, total length, coefficient version, serial,
//! algorithm version, bias, inverse matrix, calibrated range, segment counts), 32 bytes per
//! stage-2 segment, a CRC32 of everything before it, then the 64-byte Ed25519 signature of
//! everything before the signature. The bytes before the signature are the *canonical form* that
//! is signed, for the binary and the JSON representation alike.
//!
//! [`encode_unsigned`] builds the canonical form; [`decode`] reads a whole signed buffer back and
//! rejects bad magic, version, length and CRC with a typed [`DecodeError`], never panicking.
//! No I/O here, and no key handling (see [`crate::signing`]).

use crate::calib::axis::Axis;
use crate::calib::axis_map::AxisMap;
use crate::calib::coefficients::{CoefficientSet, Range};
use crate::calib::segment::Segment;

/// `GYRO`.
pub const MAGIC: [u8; 4] = *b"GYRO";
/// The layout version this code writes and reads.
pub const LAYOUT_VERSION: u16 = 1;

/// The name of the canonical form signatures are made over, as JSON documents cite it.
pub fn canonical_form() -> String {
    format!("gyrocal-binary/{LAYOUT_VERSION}")
}
/// The fixed part before the segments.
pub const HEADER_LEN: usize = 264;
/// One segment: `lo, hi, k, b`, four f64.
pub const SEGMENT_LEN: usize = 32;
pub const CRC_LEN: usize = 4;
pub const SIGNATURE_LEN: usize = 64;
/// Serial field: ASCII, zero-padded.
pub const SERIAL_LEN: usize = 64;
/// Algorithm version field: ASCII, zero-padded.
pub const ALGORITHM_LEN: usize = 32;
/// The media type of the binary form.
pub const MEDIA_TYPE: &str = "application/octet-stream";

// Field offsets (see docs/firmware-format.md).
const OFF_VERSION: usize = 4;
const OFF_RESERVED: usize = 6;
const OFF_LENGTH: usize = 8;
const OFF_COEFF_VERSION: usize = 12;
const OFF_SERIAL: usize = 16;
const OFF_ALGORITHM: usize = OFF_SERIAL + SERIAL_LEN; // 80
const OFF_BIAS: usize = OFF_ALGORITHM + ALGORITHM_LEN; // 112
const OFF_INVERSE: usize = OFF_BIAS + 3 * 8; // 136
const OFF_RANGE: usize = OFF_INVERSE + 9 * 8; // 208
const OFF_COUNTS: usize = OFF_RANGE + 6 * 8; // 256
const _: () = assert!(OFF_COUNTS + 8 == HEADER_LEN);

/// What the decoder gives back: the fields a device needs to correct its output.
#[derive(Clone, Debug, PartialEq)]
pub struct FirmwareSet {
    pub serial: String,
    pub version: u32,
    pub algorithm_version: String,
    pub bias: [f64; 3],
    /// Row-major.
    pub inverse_matrix: [[f64; 3]; 3],
    pub calibrated_range: AxisMap<Range>,
    /// `lo`/`hi` `None` where the binary holds -inf/+inf.
    pub segments: AxisMap<Vec<Segment>>,
}

impl FirmwareSet {
    /// The fields of a coefficient set that the binary form carries.
    pub fn from_set(serial: &str, version: u32, set: &CoefficientSet) -> Self {
        FirmwareSet {
            serial: serial.to_string(),
            version,
            algorithm_version: set.algorithm_version.clone(),
            bias: set.bias,
            inverse_matrix: set.inverse_matrix,
            calibrated_range: set.calibrated_range.clone(),
            segments: set.segments.clone(),
        }
    }
}

/// Why a set cannot be encoded.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum EncodeError {
    #[error("the serial must be 1 to {SERIAL_LEN} ASCII bytes without NUL")]
    Serial,
    #[error("the algorithm version must be 1 to {ALGORITHM_LEN} ASCII bytes without NUL")]
    Algorithm,
    #[error("axis {0} has {1} segments; the binary form holds 1 to 65535 per axis")]
    Segments(Axis, usize),
}

/// Why bytes are not a valid binary coefficient set.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("{0} bytes is too short for a coefficient set (at least {min})", min = HEADER_LEN + CRC_LEN + SIGNATURE_LEN)]
    TooShort(usize),
    #[error("bad magic: not a gyrocal coefficient set")]
    BadMagic,
    #[error("layout version {0} is not supported (this decoder reads version {LAYOUT_VERSION})")]
    UnsupportedVersion(u16),
    #[error("the header says {declared} bytes, the buffer has {actual}")]
    LengthMismatch { declared: usize, actual: usize },
    #[error("CRC32 mismatch: stored {stored:08x}, computed {computed:08x}")]
    BadCrc { stored: u32, computed: u32 },
    #[error("invalid field: {0}")]
    Invalid(&'static str),
}

fn ascii_field(text: &str, len: usize) -> Option<[u8; 64]> {
    let bytes = text.as_bytes();
    if bytes.is_empty() || bytes.len() > len || !bytes.iter().all(|b| b.is_ascii() && *b != 0) {
        return None;
    }
    let mut out = [0u8; 64];
    out[..bytes.len()].copy_from_slice(bytes);
    Some(out)
}

/// The total length of the signed binary form of a set with `segments` segments in all.
pub fn encoded_len(segments: usize) -> usize {
    HEADER_LEN + SEGMENT_LEN * segments + CRC_LEN + SIGNATURE_LEN
}

/// The canonical form: the binary layout up to and including the CRC, without the signature.
/// The signature is computed over exactly these bytes.
pub fn encode_unsigned(set: &FirmwareSet) -> Result<Vec<u8>, EncodeError> {
    let serial = ascii_field(&set.serial, SERIAL_LEN).ok_or(EncodeError::Serial)?;
    let algorithm =
        ascii_field(&set.algorithm_version, ALGORITHM_LEN).ok_or(EncodeError::Algorithm)?;
    let mut counts = [0u16; 3];
    for (axis, segments) in set.segments.iter() {
        counts[axis.index()] = u16::try_from(segments.len())
            .ok()
            .filter(|n| *n > 0)
            .ok_or(EncodeError::Segments(axis, segments.len()))?;
    }
    let total_segments: usize = counts.iter().map(|&n| usize::from(n)).sum();
    let total = encoded_len(total_segments);
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&LAYOUT_VERSION.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&set.version.to_le_bytes());
    out.extend_from_slice(&serial[..SERIAL_LEN]);
    out.extend_from_slice(&algorithm[..ALGORITHM_LEN]);
    let f64s = |out: &mut Vec<u8>, values: &[f64]| {
        for v in values {
            out.extend_from_slice(&v.to_le_bytes());
        }
    };
    f64s(&mut out, &set.bias);
    for row in &set.inverse_matrix {
        f64s(&mut out, row);
    }
    for (_, r) in set.calibrated_range.iter() {
        f64s(&mut out, &[r.lo, r.hi]);
    }
    for n in counts {
        out.extend_from_slice(&n.to_le_bytes());
    }
    out.extend_from_slice(&0u16.to_le_bytes());
    debug_assert_eq!(out.len(), HEADER_LEN);
    for (_, segments) in set.segments.iter() {
        for s in segments {
            f64s(
                &mut out,
                &[
                    s.lo.unwrap_or(f64::NEG_INFINITY),
                    s.hi.unwrap_or(f64::INFINITY),
                    s.k,
                    s.b,
                ],
            );
        }
    }
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    debug_assert_eq!(out.len() + SIGNATURE_LEN, total);
    Ok(out)
}

/// The parts of a signed binary buffer: the canonical (signed) bytes and the signature.
pub fn split_signature(bytes: &[u8]) -> Option<(&[u8], &[u8; SIGNATURE_LEN])> {
    let at = bytes.len().checked_sub(SIGNATURE_LEN)?;
    let (canonical, signature) = bytes.split_at(at);
    Some((canonical, signature.try_into().ok()?))
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        let end = self
            .at
            .checked_add(N)
            .ok_or(DecodeError::Invalid("offset"))?;
        let slice = self
            .bytes
            .get(self.at..end)
            .ok_or(DecodeError::Invalid("truncated"))?;
        self.at = end;
        slice
            .try_into()
            .map_err(|_| DecodeError::Invalid("truncated"))
    }
    fn u16(&mut self) -> Result<u16, DecodeError> {
        self.take::<2>().map(u16::from_le_bytes)
    }
    fn u32(&mut self) -> Result<u32, DecodeError> {
        self.take::<4>().map(u32::from_le_bytes)
    }
    fn f64(&mut self) -> Result<f64, DecodeError> {
        self.take::<8>().map(f64::from_le_bytes)
    }
}

fn text_field(raw: &[u8], what: &'static str) -> Result<String, DecodeError> {
    let end = raw.iter().position(|&b| b == 0).unwrap_or(raw.len());
    if end == 0 || raw[end..].iter().any(|&b| b != 0) || !raw[..end].is_ascii() {
        return Err(DecodeError::Invalid(what));
    }
    Ok(String::from_utf8_lossy(&raw[..end]).into_owned())
}

/// Decodes a signed binary buffer (checking magic, version, length and CRC; not the signature,
/// which needs a key: see [`crate::signing::verify_binary`]).
pub fn decode(bytes: &[u8]) -> Result<FirmwareSet, DecodeError> {
    let min = HEADER_LEN + CRC_LEN + SIGNATURE_LEN;
    if bytes.len() < 4 || bytes[..4] != MAGIC {
        return Err(if bytes.len() < 4 {
            DecodeError::TooShort(bytes.len())
        } else {
            DecodeError::BadMagic
        });
    }
    if bytes.len() < min {
        return Err(DecodeError::TooShort(bytes.len()));
    }
    let mut r = Reader { bytes, at: 4 };
    debug_assert_eq!(r.at, OFF_VERSION);
    let layout = r.u16()?;
    if layout != LAYOUT_VERSION {
        return Err(DecodeError::UnsupportedVersion(layout));
    }
    debug_assert_eq!(r.at, OFF_RESERVED);
    if r.u16()? != 0 {
        return Err(DecodeError::Invalid(
            "reserved bytes at offset 6 are not zero",
        ));
    }
    debug_assert_eq!(r.at, OFF_LENGTH);
    let declared = r.u32()? as usize;
    if declared != bytes.len() {
        return Err(DecodeError::LengthMismatch {
            declared,
            actual: bytes.len(),
        });
    }
    let crc_at = bytes.len() - SIGNATURE_LEN - CRC_LEN;
    let stored = u32::from_le_bytes(
        bytes[crc_at..crc_at + CRC_LEN]
            .try_into()
            .map_err(|_| DecodeError::Invalid("crc"))?,
    );
    let computed = crc32fast::hash(&bytes[..crc_at]);
    if stored != computed {
        return Err(DecodeError::BadCrc { stored, computed });
    }
    debug_assert_eq!(r.at, OFF_COEFF_VERSION);
    let version = r.u32()?;
    let serial = text_field(&r.take::<SERIAL_LEN>()?, "serial")?;
    let algorithm_version = text_field(&r.take::<ALGORITHM_LEN>()?, "algorithm version")?;
    debug_assert_eq!(r.at, OFF_BIAS);
    let bias = [r.f64()?, r.f64()?, r.f64()?];
    debug_assert_eq!(r.at, OFF_INVERSE);
    let mut inverse_matrix = [[0.0; 3]; 3];
    for row in &mut inverse_matrix {
        for v in row.iter_mut() {
            *v = r.f64()?;
        }
    }
    debug_assert_eq!(r.at, OFF_RANGE);
    let calibrated_range = AxisMap::try_from_fn(|_| {
        Ok::<_, DecodeError>(Range {
            lo: r.f64()?,
            hi: r.f64()?,
        })
    })?;
    debug_assert_eq!(r.at, OFF_COUNTS);
    let counts = [r.u16()?, r.u16()?, r.u16()?];
    if r.u16()? != 0 {
        return Err(DecodeError::Invalid(
            "reserved bytes at offset 262 are not zero",
        ));
    }
    let total: usize = counts.iter().map(|&n| usize::from(n)).sum();
    if counts.contains(&0) || encoded_len(total) != bytes.len() {
        return Err(DecodeError::Invalid(
            "segment counts do not match the length",
        ));
    }
    let segments = AxisMap::try_from_fn(|axis| {
        (0..counts[axis.index()])
            .map(|_| {
                let (lo, hi, k, b) = (r.f64()?, r.f64()?, r.f64()?, r.f64()?);
                Ok(Segment {
                    lo: (lo != f64::NEG_INFINITY).then_some(lo),
                    hi: (hi != f64::INFINITY).then_some(hi),
                    k,
                    b,
                })
            })
            .collect::<Result<Vec<_>, DecodeError>>()
    })?;
    debug_assert_eq!(r.at, crc_at);
    Ok(FirmwareSet {
        serial,
        version,
        algorithm_version,
        bias,
        inverse_matrix,
        calibrated_range,
        segments,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> FirmwareSet {
        let seg = |lo: Option<f64>, hi: Option<f64>, k: f64| Segment { lo, hi, k, b: -k };
        FirmwareSet {
            serial: "GYRO-0001".into(),
            version: 7,
            algorithm_version: "gyrocal-2stage/1".into(),
            bias: [0.5, -0.25, 1e-300],
            inverse_matrix: [[1.0, 2e-3, -1e-3], [0.0, 0.99, 3e-3], [-0.0, 1.5e-3, 1.005]],
            calibrated_range: AxisMap::from_fn(|_| Range {
                lo: -300.0,
                hi: 300.0,
            }),
            segments: AxisMap {
                x: vec![seg(None, Some(-10.0), 0.01), seg(Some(-10.0), None, -0.02)],
                y: vec![seg(None, None, 0.0)],
                z: vec![
                    seg(None, Some(0.0), 1.0),
                    seg(Some(0.0), Some(5.0), 2.0),
                    seg(Some(5.0), None, 3.0),
                ],
            },
        }
    }

    fn signed(set: &FirmwareSet) -> Vec<u8> {
        let mut bytes = encode_unsigned(set).unwrap();
        bytes.extend_from_slice(&[0xAB; SIGNATURE_LEN]);
        bytes
    }

    #[test]
    fn a_set_round_trips_bit_for_bit_through_the_binary_form() {
        let set = sample();
        let bytes = signed(&set);
        assert_eq!(bytes.len(), encoded_len(6));
        assert_eq!(&bytes[..4], b"GYRO");
        assert_eq!(decode(&bytes).unwrap(), set);
        // -0.0 survives as its own bit pattern.
        let back = decode(&bytes).unwrap();
        assert!(back.inverse_matrix[2][0].is_sign_negative());
    }

    #[test]
    fn the_documented_offsets_hold() {
        let bytes = signed(&sample());
        let f = |at: usize| f64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
        assert_eq!(u16::from_le_bytes([bytes[4], bytes[5]]), 1);
        assert_eq!(
            u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize,
            bytes.len()
        );
        assert_eq!(u32::from_le_bytes(bytes[12..16].try_into().unwrap()), 7);
        assert_eq!(&bytes[16..25], b"GYRO-0001");
        assert_eq!(&bytes[80..96], b"gyrocal-2stage/1");
        assert_eq!(f(112), 0.5);
        assert_eq!(f(136), 1.0);
        assert_eq!(f(208), -300.0);
        assert_eq!(u16::from_le_bytes([bytes[256], bytes[257]]), 2);
        assert_eq!(u16::from_le_bytes([bytes[260], bytes[261]]), 3);
        assert_eq!(f(264), f64::NEG_INFINITY);
        assert_eq!(f(264 + 8), -10.0);
        let crc_at = bytes.len() - 68;
        assert_eq!(
            u32::from_le_bytes(bytes[crc_at..crc_at + 4].try_into().unwrap()),
            crc32fast::hash(&bytes[..crc_at])
        );
    }

    #[test]
    fn bad_magic_version_length_and_crc_are_typed_errors() {
        let good = signed(&sample());
        let mut b = good.clone();
        b[0] = b'X';
        assert_eq!(decode(&b), Err(DecodeError::BadMagic));
        let mut b = good.clone();
        b[4] = 2;
        assert_eq!(decode(&b), Err(DecodeError::UnsupportedVersion(2)));
        let mut b = good.clone();
        b.push(0);
        assert!(matches!(
            decode(&b),
            Err(DecodeError::LengthMismatch { .. })
        ));
        assert!(matches!(
            decode(&good[..100]),
            Err(DecodeError::TooShort(100))
        ));
        let mut b = good.clone();
        b[120] ^= 1;
        assert!(matches!(decode(&b), Err(DecodeError::BadCrc { .. })));
        // A flipped signature byte is not the decoder's business (the CRC covers the canonical
        // bytes only); the signature check catches it.
        let mut b = good;
        *b.last_mut().unwrap() ^= 1;
        assert!(decode(&b).is_ok());
    }

    #[test]
    fn serials_and_segment_counts_outside_the_layout_are_refused() {
        let mut set = sample();
        set.serial = "x".repeat(65);
        assert_eq!(encode_unsigned(&set), Err(EncodeError::Serial));
        let mut set = sample();
        set.segments.y.clear();
        assert_eq!(
            encode_unsigned(&set),
            Err(EncodeError::Segments(Axis::Y, 0))
        );
    }

    proptest::proptest! {
        #[test]
        fn decoding_arbitrary_bytes_never_panics(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..700)) {
            let _ = decode(&bytes);
        }

        #[test]
        fn decoding_a_valid_set_with_arbitrary_changes_never_panics(
            edits in proptest::collection::vec((0usize..500, proptest::num::u8::ANY), 1..8),
            fix_crc in proptest::bool::ANY,
        ) {
            let mut bytes = signed(&sample());
            for (at, v) in edits {
                let n = bytes.len();
                bytes[at % n] = v;
            }
            if fix_crc && bytes.len() >= 68 {
                let crc_at = bytes.len() - 68;
                let crc = crc32fast::hash(&bytes[..crc_at]);
                bytes[crc_at..crc_at + 4].copy_from_slice(&crc.to_le_bytes());
            }
            let _ = decode(&bytes);
        }
    }
}
