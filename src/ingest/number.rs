//! Decimal-to-f64 conversion for the CSV hot path.
//!
//! `str::parse::<f64>` is correct but costs about as much as everything else a row needs put
//! together. Almost every value in a session (`-123.13281`, `0.0217`) has a short mantissa and a
//! small power of ten, and for those Clinger's fast path is exact: when the decimal mantissa `m`
//! fits in 53 bits and `|e| <= 22`, both `m` and `10^|e|` are exactly representable, so the one
//! IEEE multiplication or division `m * 10^e` (`m / 10^-e`) is correctly rounded, which is the
//! definition of the result `str::parse` returns. Anything else falls back to `str::parse`, so
//! the result is always bit-identical to it.

/// Powers of ten that are exact in an f64 (5^22 < 2^53).
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// 19 decimal digits always fit in a u64; more could wrap.
const MAX_MANTISSA_DIGITS: usize = 19;
const MAX_EXACT_MANTISSA: u64 = 1 << 53;
/// Past four exponent digits the fast path can never apply; stop accumulating so the exponent
/// cannot overflow.
const MAX_EXPONENT_DIGITS: usize = 4;

/// Why a field is not an acceptable value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum NumberError {
    NotANumber,
    /// Parses, but to an infinity or NaN (`inf`, `nan`, `1e999`).
    NotFinite,
    InvalidUtf8,
}

#[inline(always)]
fn digit(bytes: &[u8], i: usize) -> Option<u64> {
    match bytes.get(i) {
        Some(&b) if b.is_ascii_digit() => Some(u64::from(b - b'0')),
        _ => None,
    }
}

/// Converts the longest prefix of `bytes` of the form `[+-]digits[.digits][(e|E)[+-]digits]`
/// when Clinger's fast path applies. Returns the value and the length of the prefix, or `None`
/// when the prefix is not of that form or needs the slow path. Whenever it returns
/// `Some((v, n))`, `str::parse::<f64>` of `bytes[..n]` returns exactly `v`.
#[inline(always)]
pub(crate) fn parse_prefix(bytes: &[u8]) -> Option<(f64, usize)> {
    let mut i = 0;
    let negative = match bytes.first() {
        Some(b'-') => {
            i = 1;
            true
        }
        Some(b'+') => {
            i = 1;
            false
        }
        _ => false,
    };
    let int_start = i;
    let mut mantissa: u64 = 0;
    while let Some(d) = digit(bytes, i) {
        mantissa = mantissa.wrapping_mul(10).wrapping_add(d);
        i += 1;
    }
    let int_digits = i - int_start;
    let mut frac_digits = 0;
    if bytes.get(i) == Some(&b'.') {
        i += 1;
        let frac_start = i;
        while let Some(d) = digit(bytes, i) {
            mantissa = mantissa.wrapping_mul(10).wrapping_add(d);
            i += 1;
        }
        frac_digits = i - frac_start;
    }
    let digits = int_digits + frac_digits;
    if digits == 0 || digits > MAX_MANTISSA_DIGITS || mantissa > MAX_EXACT_MANTISSA {
        return None;
    }
    let mut exponent = -(frac_digits as i64);
    if let Some(b'e' | b'E') = bytes.get(i) {
        i += 1;
        let exponent_negative = match bytes.get(i) {
            Some(b'-') => {
                i += 1;
                true
            }
            Some(b'+') => {
                i += 1;
                false
            }
            _ => false,
        };
        let exp_start = i;
        let mut explicit: i64 = 0;
        while let Some(d) = digit(bytes, i) {
            if i - exp_start == MAX_EXPONENT_DIGITS {
                return None;
            }
            explicit = explicit * 10 + d as i64;
            i += 1;
        }
        if i == exp_start {
            return None;
        }
        exponent += if exponent_negative {
            -explicit
        } else {
            explicit
        };
    }
    let m = mantissa as f64;
    let magnitude = if exponent >= 0 {
        m * *POW10.get(exponent as usize)?
    } else {
        m / *POW10.get(exponent.unsigned_abs() as usize)?
    };
    Some((if negative { -magnitude } else { magnitude }, i))
}

/// Converts a whole field, surrounding ASCII whitespace allowed. Accepts exactly the finite
/// values `str::parse::<f64>` accepts, with the same bits.
pub(crate) fn parse_field(field: &[u8]) -> Result<f64, NumberError> {
    let text = field.trim_ascii();
    if let Some((value, len)) = parse_prefix(text)
        && len == text.len()
    {
        return Ok(value);
    }
    let text = std::str::from_utf8(text).map_err(|_| NumberError::InvalidUtf8)?;
    match text.parse::<f64>() {
        Ok(value) if value.is_finite() => Ok(value),
        Ok(_) => Err(NumberError::NotFinite),
        Err(_) => Err(NumberError::NotANumber),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn same(text: &str) {
        let expected = text.parse::<f64>().unwrap();
        let got = parse_field(text.as_bytes()).unwrap();
        assert_eq!(got.to_bits(), expected.to_bits(), "{text}");
    }

    #[test]
    fn typical_session_values_take_the_fast_path_and_match_std() {
        for text in [
            "-123.13281",
            "0.0217",
            "-0.3349",
            "300",
            "-0",
            "+1.5",
            ".5",
            "5.",
            "1e3",
            "1.25E-7",
            "9007199254740992",
            "1e22",
            "1e-22",
        ] {
            assert!(parse_prefix(text.as_bytes()).is_some(), "{text}");
            same(text);
        }
    }

    #[test]
    fn hard_cases_fall_back_and_still_match_std() {
        for text in [
            "9007199254740993",
            "12345678901234567890",
            "1e23",
            "1e-23",
            "2.2250738585072014e-308",
            "4.9e-324",
            "1e-400",
            "0.1000000000000000055511151231257827021181583404541015625",
            "1e0000000000000000000003",
        ] {
            assert!(parse_prefix(text.as_bytes()).is_none(), "{text}");
            same(text);
        }
    }

    #[test]
    fn stops_at_the_first_byte_that_cannot_continue_the_number() {
        assert_eq!(parse_prefix(b"-120,1"), Some((-120.0, 4)));
        assert_eq!(parse_prefix(b"0.5\r\n"), Some((0.5, 3)));
        assert_eq!(parse_prefix(b"1e5.3"), Some((1e5, 3)));
        assert_eq!(parse_prefix(b"1e,"), None);
        assert_eq!(parse_prefix(b"-,"), None);
        assert_eq!(parse_prefix(b".,"), None);
    }

    #[test]
    fn rejects_non_numbers_and_non_finite_values() {
        for text in ["", " ", "12.3.4", "1e", "e5", "--1", "0x10", "1_000"] {
            assert_eq!(
                parse_field(text.as_bytes()),
                Err(NumberError::NotANumber),
                "{text}"
            );
        }
        for text in ["nan", "NaN", "inf", "-inf", "infinity", "1e999", "-1e309"] {
            assert_eq!(
                parse_field(text.as_bytes()),
                Err(NumberError::NotFinite),
                "{text}"
            );
        }
        assert_eq!(parse_field(b"1\xff"), Err(NumberError::InvalidUtf8));
        assert_eq!(parse_field(b"  2.5\t"), Ok(2.5));
    }
}
