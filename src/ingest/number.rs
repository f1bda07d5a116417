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

/// Converts the number at the start of `bytes` when it has the shape almost every value in a
/// session has: an optional sign, at most 7 integer digits, optionally a point and at most 7
/// fraction digits. Returns the value and the length of the number, or `None` for any other
/// shape and when fewer than 18 bytes remain. It does not look past the fraction, so the caller
/// must check that the number ends there; whenever it returns `Some((v, n))`,
/// `str::parse::<f64>` of `bytes[..n]` returns exactly `v`.
///
/// The digits are read eight bytes at a time, without a branch per digit: in sensor data the
/// digit counts and signs vary from value to value, and a mispredicted loop exit per number
/// would cost more than the rest of the conversion.
#[inline(always)]
pub(crate) fn parse_common(bytes: &[u8]) -> Option<(f64, usize)> {
    // Sign, eight bytes of integer part, the point, eight bytes of fraction.
    let bytes: &[u8; 18] = bytes.first_chunk()?;
    let negative = bytes[0] == b'-';
    let int_start = usize::from(negative | (bytes[0] == b'+'));
    let (int_bytes, int_digits) = digit_bytes(word(bytes, int_start));
    let point = int_start + int_digits;
    let has_point = bytes[point] == b'.';
    // Without a point, a word of NUL bytes: no fraction digits, and no branch to mispredict.
    let frac_word = if has_point { word(bytes, point + 1) } else { 0 };
    let (frac_bytes, frac_digits) = digit_bytes(frac_word);
    // Eight digits may be followed by more; no digits is no number.
    if int_digits == 8 || frac_digits == 8 || int_digits + frac_digits == 0 {
        return None;
    }
    let end = point + usize::from(has_point) + frac_digits;
    let value = from_digits(int_bytes, int_digits, frac_bytes, frac_digits, negative);
    Some((value, end))
}

/// The value from the digit values, one per byte, every byte after the digits zero.
#[inline(always)]
fn from_digits(
    int_bytes: u64,
    int_digits: usize,
    frac_bytes: u64,
    frac_digits: usize,
    negative: bool,
) -> f64 {
    let magnitude = if int_digits + frac_digits <= 8 {
        // The common case (`-306.83882`, `0.02170`): the integer digits I (n of them) and the
        // fraction digits F (f of them) side by side in one word are one eight-digit number,
        // I F * 10^(8-n-f), below 10^8 and so exact as an f64, as is 10^(8-n). The one rounding
        // is the division's, of the exact value (I + F / 10^f). One conversion of eight digits
        // instead of two: with the Welford count's cheaper conversion, 53.0 M -> 51.0 M
        // instructions for the standard session (callgrind, BENCHMARKS.md, third pass).
        let digits = int_bytes | (frac_bytes << (8 * int_digits));
        eight_digits(digits) as i64 as f64 / POW10[8 - int_digits]
    } else {
        // With the integer part I (n digits) and the fraction F (f digits), the scaled values
        // are I * 10^(8-n) and F * 10^(8-f), so this is I * 10^8 + F * 10^(8-f): the decimal
        // mantissa times 10^(8-f), below 10^15 < 2^53 and so exact as an f64, as is 10^8. The
        // one rounding is the division's, of the exact value (I + F / 10^f).
        let mantissa = eight_digits(int_bytes) * POW10_U64[int_digits] + eight_digits(frac_bytes);
        mantissa as i64 as f64 / 1e8
    };
    let sign = u64::from(negative) << 63;
    f64::from_bits(magnitude.to_bits() | sign)
}

const POW10_U64: [u64; 9] = [
    1,
    10,
    100,
    1_000,
    10_000,
    100_000,
    1_000_000,
    10_000_000,
    100_000_000,
];

#[inline(always)]
fn word(bytes: &[u8; 18], at: usize) -> u64 {
    let chunk: [u8; 8] = bytes[at..at + 8].try_into().expect("eight bytes");
    u64::from_le_bytes(chunk)
}

/// The count of the ASCII digits at the start of the little-endian `word`, and their value
/// as the leading digits of an eight-digit number (so `12` gives 12_000_000).
#[cfg(test)]
fn leading_digits(word: u64) -> (u64, usize) {
    let (digits, count) = digit_bytes(word);
    (eight_digits(digits), count)
}

/// The ASCII digits at the start of the little-endian `word` as their values, one per byte,
/// every byte from the first non-digit on cleared; and their count.
#[inline(always)]
fn digit_bytes(word: u64) -> (u64, usize) {
    const ONES: u64 = 0x0101_0101_0101_0101;
    let x = word.wrapping_sub(0x30 * ONES);
    // High bit set in each byte below b'0' (via `x`) or above b'9' (via the addition); borrows
    // and carries only disturb bytes after the first non-digit, which are discarded.
    let non_digit = (x | word.wrapping_add(0x46 * ONES)) & (0x80 * ONES);
    let count = (non_digit.trailing_zeros() / 8) as usize;
    // All bits of the bytes before the first non-digit (all 64 when there is none).
    let digits = ((non_digit & non_digit.wrapping_neg()) >> 7).wrapping_sub(1);
    (x & digits, count)
}

/// The value of eight decimal digits, one per byte, the most significant in the lowest byte.
#[inline(always)]
fn eight_digits(x: u64) -> u64 {
    const MASK: u64 = 0x0000_00ff_0000_00ff;
    const MUL1: u64 = 100 + (1_000_000 << 32);
    const MUL2: u64 = 1 + (10_000 << 32);
    let x = x.wrapping_mul(10).wrapping_add(x >> 8);
    ((x & MASK)
        .wrapping_mul(MUL1)
        .wrapping_add(((x >> 16) & MASK).wrapping_mul(MUL2)))
        >> 32
}

/// Converts the longest prefix of `bytes` of the form `[+-]digits[.digits][(e|E)[+-]digits]`
/// when Clinger's fast path applies. Returns the value and the length of the prefix, or `None`
/// when the prefix is not of that form or needs the slow path. Whenever it returns
/// `Some((v, n))`, `str::parse::<f64>` of `bytes[..n]` returns exactly `v`.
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
    // Below 2^53, so the signed conversion (one instruction) is exact.
    let m = mantissa as i64 as f64;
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
            assert_eq!(parse_prefix(text.as_bytes()), None, "{text}");
            same(text);
        }
    }

    #[test]
    fn eight_byte_path_agrees_with_the_scalar_path() {
        let pad = ",0000000000000000000";
        for text in [
            "-123.13281",
            "0.0217",
            "-0.3349",
            "300",
            "-0",
            "+1.5",
            ".5",
            "5.",
            "1234567.1234567",
            "0000001",
            "0000000.0000001",
        ] {
            let padded = format!("{text}{pad}");
            let common = parse_common(padded.as_bytes());
            assert_eq!(common, parse_prefix(padded.as_bytes()), "{text}");
            assert_eq!(common.unwrap().1, text.len());
        }
        for text in [
            "12345678.5",
            "1.12345678",
            "00000001",
            "-",
            ".",
            "+",
            "x",
            "-.e",
            "+-1",
        ] {
            assert_eq!(
                parse_common(format!("{text}{pad}").as_bytes()),
                None,
                "{text}"
            );
        }
        // The exponent is left to the caller's slow path.
        assert_eq!(
            parse_common(format!("2.5e3{pad}").as_bytes()),
            Some((2.5, 3))
        );
        assert_eq!(parse_common(b"1.5,000000000000"), None);
        assert_eq!(
            leading_digits(u64::from_le_bytes(*b"1234567,")),
            (12345670, 7)
        );
        assert_eq!(
            leading_digits(u64::from_le_bytes(*b"12345678")),
            (12345678, 8)
        );
        assert_eq!(leading_digits(u64::from_le_bytes(*b",1234567")), (0, 0));
        assert_eq!(
            leading_digits(u64::from_le_bytes(*b"9\xff/:0000")),
            (90000000, 1)
        );
        assert_eq!(leading_digits(0), (0, 0));
    }

    /// The one-word conversion (at most eight digits in all) and the two-word one (more), on
    /// the boundary between them and around it, against `str::parse` bit for bit.
    #[test]
    fn one_word_and_two_word_conversions_match_std() {
        let pad = ",0000000000000000000";
        let cases = [
            // Eight digits in all, every split of them between the integer and the fraction
            // that the shape allows (at most seven on either side).
            "1234567.8",
            "123456.78",
            "12345.678",
            "1234.5678",
            "306.83882",
            "-306.83882",
            "+306.83882",
            "12.345678",
            "1.2345678",
            "0.1234567",
            // Nine to fourteen digits: the two-word conversion.
            "1234567.12",
            "-1234.56789",
            "1.1234567",
            "9999999.9999999",
            "-0.0000001",
            // Fewer digits, leading and trailing zeros, signed zeros.
            "-0.03237",
            "0.22219",
            "0000000.0",
            "-0",
            "+0",
            "-0.0",
            "007",
            "0.1",
            "0.3",
            "5.",
            ".5",
            "-.5",
            "9.999999",
            "0.0000009",
        ];
        for text in cases {
            let padded = format!("{text}{pad}");
            let expected = text.parse::<f64>().unwrap();
            let (value, len) = parse_common(padded.as_bytes())
                .unwrap_or_else(|| panic!("{text}: not the common shape"));
            assert_eq!(len, text.len(), "{text}");
            assert_eq!(value.to_bits(), expected.to_bits(), "{text}");
            assert_eq!(
                parse_field(text.as_bytes()).map(f64::to_bits),
                Ok(expected.to_bits())
            );
        }
        // Not the common shape: exponents stop it early, eight integer or fraction digits may
        // go on, and the words that std reads as infinities or NaN are no numbers to it.
        assert_eq!(
            parse_common(format!("1.5e3{pad}").as_bytes()),
            Some((1.5, 3))
        );
        for text in [
            "12345678",
            "12345678.1",
            ".12345678",
            "1.12345678",
            "inf",
            "-inf",
            "nan",
            "NaN",
            "infinity",
            "e5",
            "-",
            "+.",
            "--1",
        ] {
            assert_eq!(
                parse_common(format!("{text}{pad}").as_bytes()),
                None,
                "{text}"
            );
        }
        for text in ["nan", "inf", "-infinity", "1e400"] {
            assert_eq!(
                parse_field(text.as_bytes()),
                Err(NumberError::NotFinite),
                "{text}"
            );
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

    mod equivalence {
        use super::super::*;
        use proptest::prelude::*;

        /// `parse_field` must agree with `str::parse` bit for bit on every finite result, and
        /// reject exactly what it rejects or what is not finite.
        fn agrees_with_std(text: &str) -> Result<(), TestCaseError> {
            let ours = parse_field(text.as_bytes());
            match text.parse::<f64>() {
                Ok(expected) if expected.is_finite() => {
                    prop_assert_eq!(ours.map(f64::to_bits), Ok(expected.to_bits()), "{}", text)
                }
                Ok(_) => prop_assert_eq!(ours, Err(NumberError::NotFinite), "{}", text),
                Err(_) => prop_assert_eq!(ours, Err(NumberError::NotANumber), "{}", text),
            }
            // The eight-byte path, as the CSV reader calls it: on a longer buffer, followed by a
            // field terminator.
            let padded = format!("{text},00000000000000000");
            if let Some((value, len)) = parse_common(padded.as_bytes()) {
                let expected = padded[..len].parse::<f64>();
                prop_assert_eq!(expected.map(f64::to_bits), Ok(value.to_bits()), "{}", text);
            }
            if let Some((value, len)) = parse_prefix(padded.as_bytes()) {
                let expected = padded[..len].parse::<f64>();
                prop_assert_eq!(expected.map(f64::to_bits), Ok(value.to_bits()), "{}", text);
            }
            Ok(())
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(20_000))]

            #[test]
            fn random_decimal_strings(
                text in "[+-]?[0-9]{0,24}(\\.[0-9]{0,24})?([eE][+-]?[0-9]{0,5})?"
            ) {
                agrees_with_std(&text)?;
            }

            #[test]
            fn short_decimals_like_sensor_output(
                text in "-?[0-9]{1,4}\\.[0-9]{1,7}"
            ) {
                agrees_with_std(&text)?;
                let padded = format!("{text},0000000000000000");
                prop_assert!(parse_common(padded.as_bytes()).is_some());
            }

            #[test]
            fn display_and_exponent_strings_of_random_f64(bits in any::<u64>()) {
                let x = f64::from_bits(bits);
                for text in [format!("{x}"), format!("{x:e}"), format!("{x:?}"), format!("{x:.5}")] {
                    agrees_with_std(&text)?;
                }
            }

            #[test]
            fn display_strings_of_moderate_f64(x in -1e6f64..1e6) {
                for text in [format!("{x}"), format!("{x:.3}"), format!("{:.7}", x / 1e3)] {
                    agrees_with_std(&text)?;
                }
            }

            #[test]
            fn strings_of_number_characters(text in "[0-9eE.+-]{0,20}") {
                agrees_with_std(&text)?;
            }

            #[test]
            fn arbitrary_strings(text in "\\PC{0,24}") {
                // Whitespace is trimmed by `parse_field` but not by `str::parse`.
                if text.trim() == text {
                    agrees_with_std(&text)?;
                }
            }
        }
    }
}
