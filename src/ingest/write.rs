//! The CSV writer, for the simulator and for exporting sessions.
//!
//! Values are written as Rust's `Display` for f64 writes them: the shortest decimal that parses
//! back to the same bits, never in exponent notation. Reading a written file therefore gives
//! exactly the values written.
//!
//! `Display` itself costs around 100 ns for a full-precision value, which would dominate writing
//! a simulated session; the shortest digits come from `zmij` (Schubfach, several times faster)
//! instead, laid out as `Display` lays them out. Both produce the shortest digit string that
//! reads back exactly and, among those, the one closest to the value. They differ only when
//! two such strings are equally close (about one full-precision value in several thousand, e.g.
//! 1907405984051763.25, written `1907405984051763.2` here and `1907405984051763.3` by
//! `Display`): then the last digit may differ, and both read back to the same bits. Property
//! tests check exactly that.

use crate::calib::sample::Sample;
use memchr::memchr;
use std::io::{self, BufWriter, Write};

/// Which optional columns [`write_csv`] writes, and how.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CsvColumns {
    /// Write `t_s`; every sample must then have `t_s`.
    pub time: bool,
    /// Write `temp_c`; every sample must then have `temp_c`.
    pub temperature: bool,
    /// Round every value to this many decimals, as a logger with a fixed resolution would write
    /// it (`None`: the shortest text that reads back exactly). A value too large for the rounding
    /// to be exact in 64-bit integers is written in the shortest form instead.
    pub decimals: Option<u8>,
}

/// Writes `samples` as a CSV session: header `axis,rate_dps,gx,gy,gz[,t_s][,temp_c]`, one row per
/// sample. Fails with [`io::ErrorKind::InvalidInput`] on a value the reader would reject (not
/// finite) or a requested optional column the sample lacks, before writing any of that row.
pub fn write_csv<W: Write>(
    writer: W,
    samples: impl IntoIterator<Item = Sample>,
    columns: CsvColumns,
) -> io::Result<()> {
    let mut out = CsvWriter::new(writer, columns)?;
    for sample in samples {
        out.write(&sample)?;
    }
    out.finish()
}

/// A CSV session written one sample at a time, for producers that push samples.
pub struct CsvWriter<W: Write> {
    out: BufWriter<W>,
    columns: CsvColumns,
    row: Row,
}

impl<W: Write> CsvWriter<W> {
    /// Writes the header.
    pub fn new(writer: W, columns: CsvColumns) -> io::Result<Self> {
        let mut out = BufWriter::with_capacity(64 * 1024, writer);
        out.write_all(b"axis,rate_dps,gx,gy,gz")?;
        if columns.time {
            out.write_all(b",t_s")?;
        }
        if columns.temperature {
            out.write_all(b",temp_c")?;
        }
        out.write_all(b"\n")?;
        // One row is assembled here first, so a rejected sample leaves no partial row behind;
        // the buffer is reused, so rows cost no allocation.
        let row = Row {
            text: Vec::with_capacity(256),
            digits: zmij::Buffer::new(),
            index: 0,
            decimals: columns.decimals.map(|d| d.min(MAX_DECIMALS)),
        };
        Ok(CsvWriter { out, columns, row })
    }

    pub fn write(&mut self, sample: &Sample) -> io::Result<()> {
        let row = &mut self.row;
        row.text.clear();
        row.text.extend_from_slice(sample.axis.name().as_bytes());
        row.push(sample.rate_dps, "rate_dps")?;
        row.push(sample.gyro[0], "gx")?;
        row.push(sample.gyro[1], "gy")?;
        row.push(sample.gyro[2], "gz")?;
        if self.columns.time {
            row.push(required(sample.t_s, row.index, "t_s")?, "t_s")?;
        }
        if self.columns.temperature {
            row.push(required(sample.temp_c, row.index, "temp_c")?, "temp_c")?;
        }
        row.text.push(b'\n');
        self.out.write_all(&row.text)?;
        row.index += 1;
        Ok(())
    }

    /// Flushes what is buffered.
    pub fn finish(mut self) -> io::Result<()> {
        self.out.flush()
    }
}

/// More decimals than f64 carries for the rates and outputs of a gyro would only add noise.
const MAX_DECIMALS: u8 = 15;

struct Row {
    text: Vec<u8>,
    digits: zmij::Buffer,
    /// Of the sample, for messages.
    index: usize,
    decimals: Option<u8>,
}

impl Row {
    #[inline]
    fn push(&mut self, value: f64, name: &str) -> io::Result<()> {
        if !value.is_finite() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "sample {}: {name} is {value}, not a finite number",
                    self.index
                ),
            ));
        }
        self.text.push(b',');
        match self.decimals {
            Some(decimals) if push_fixed(&mut self.text, value, decimals) => {}
            _ => push_display(&mut self.text, value, &mut self.digits),
        }
        Ok(())
    }
}

/// Appends `value` rounded to `decimals` places, trailing zeros dropped; `false` (and nothing
/// appended) when the scaled value does not fit an `i64` exactly.
#[inline]
fn push_fixed(out: &mut Vec<u8>, value: f64, decimals: u8) -> bool {
    let scaled = (value * 10f64.powi(i32::from(decimals))).round();
    if !(scaled.abs() < 9.0e15) {
        return false;
    }
    let units = scaled as i64;
    if units < 0 {
        out.push(b'-');
    }
    let magnitude = units.unsigned_abs();
    let divisor = 10u64.pow(u32::from(decimals));
    let (whole, mut fraction) = (magnitude / divisor, magnitude % divisor);
    out.extend_from_slice(itoa_u64(whole, &mut [0u8; 20]));
    if fraction != 0 {
        let mut width = usize::from(decimals);
        while fraction % 10 == 0 {
            fraction /= 10;
            width -= 1;
        }
        out.push(b'.');
        let mut digits = [b'0'; 20];
        let text = itoa_u64(fraction, &mut digits);
        out.extend(std::iter::repeat_n(b'0', width - text.len()));
        out.extend_from_slice(text);
    }
    true
}

/// The decimal digits of `n`, written into the end of `buffer`.
#[inline]
fn itoa_u64(mut n: u64, buffer: &mut [u8; 20]) -> &[u8] {
    let mut start = buffer.len();
    loop {
        start -= 1;
        buffer[start] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    &buffer[start..]
}

/// Appends the finite `value` as `format!("{value}")` would.
#[inline]
fn push_display(out: &mut Vec<u8>, value: f64, digits: &mut zmij::Buffer) {
    let text = digits.format_finite(value).as_bytes();
    let Some(e) = memchr(b'e', text) else {
        // Fixed notation, as `Display` has it, except that an integer keeps a `.0`.
        out.extend_from_slice(text.strip_suffix(b".0").unwrap_or(text));
        return;
    };
    // Scientific notation: `[-]d[.ddd]e(+|-)x`, the digits without leading or trailing zeros.
    let (mantissa, exponent) = (&text[..e], &text[e + 1..]);
    let mantissa = match mantissa {
        [b'-', rest @ ..] => {
            out.push(b'-');
            rest
        }
        _ => mantissa,
    };
    let (lead, rest) = (&mantissa[..1], mantissa.get(2..).unwrap_or(&[]));
    let (negative, magnitude) = match exponent {
        [b'-', m @ ..] => (true, m),
        [b'+', m @ ..] => (false, m),
        m => (false, m),
    };
    let magnitude = magnitude
        .iter()
        .fold(0i64, |n, d| n * 10 + i64::from(d - b'0'));
    // Digits before the decimal point.
    let point = 1 + if negative { -magnitude } else { magnitude };
    let len = 1 + rest.len() as i64;
    if point <= 0 {
        out.extend_from_slice(b"0.");
        out.resize(out.len() + (-point) as usize, b'0');
        out.extend_from_slice(lead);
        out.extend_from_slice(rest);
    } else if point < len {
        let split = (point - 1) as usize;
        out.extend_from_slice(lead);
        out.extend_from_slice(&rest[..split]);
        out.push(b'.');
        out.extend_from_slice(&rest[split..]);
    } else {
        out.extend_from_slice(lead);
        out.extend_from_slice(rest);
        out.resize(out.len() + (point - len) as usize, b'0');
    }
}

fn required(value: Option<f64>, index: usize, name: &str) -> io::Result<f64> {
    value.ok_or_else(|| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("sample {index} has no {name}, but the {name} column was requested"),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::axis::Axis;

    fn sample(rate_dps: f64) -> Sample {
        Sample {
            axis: Axis::Z,
            rate_dps,
            gyro: [-123.13281, 0.0217, 1e-7],
            t_s: Some(0.5),
            temp_c: None,
        }
    }

    #[test]
    fn writes_header_and_display_formatted_rows() {
        let mut out = Vec::new();
        write_csv(&mut out, [sample(-120.0)], CsvColumns::default()).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "axis,rate_dps,gx,gy,gz\nz,-120,-123.13281,0.0217,0.0000001\n"
        );
        let mut out = Vec::new();
        let columns = CsvColumns {
            time: true,
            temperature: false,
            ..CsvColumns::default()
        };
        write_csv(&mut out, [sample(1.5)], columns).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "axis,rate_dps,gx,gy,gz,t_s\nz,1.5,-123.13281,0.0217,0.0000001,0.5\n"
        );
    }

    fn display(value: f64) -> String {
        let mut out = Vec::new();
        push_display(&mut out, value, &mut zmij::Buffer::new());
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn values_are_laid_out_as_display_does() {
        let mut values = vec![
            0.0,
            -0.0,
            1.0,
            -1.5,
            0.1,
            1e-5,
            1e-7,
            123456789.0,
            9007199254740993.0,
            1.2345678901234568e16,
            f64::MAX,
            f64::MIN_POSITIVE,
            f64::from_bits(1),
            -f64::from_bits(0x000f_ffff_ffff_ffff),
        ];
        for k in -324..=307 {
            values.push(format!("1e{k}").parse().unwrap());
            values.push(format!("-4.35e{k}").parse().unwrap());
        }
        for k in -1074..=1023 {
            values.push(2f64.powi(k));
        }
        for value in values {
            display_like(value).unwrap();
        }
        // A tie, where the last digit differs from `Display`'s; both read back exactly.
        let tie = f64::from_bits(4835488424477378765);
        assert_eq!(display(tie), "1907405984051763.2");
        assert_eq!(format!("{tie}"), "1907405984051763.3");
        assert_eq!(display(tie).parse::<f64>().unwrap(), tie);
    }

    /// The same text as `Display`, except possibly the last digit when two shortest strings
    /// are equally close to the value; always reading back to the same bits.
    fn display_like(value: f64) -> Result<(), String> {
        let (ours, std) = (display(value), format!("{value}"));
        if ours.parse::<f64>().map(f64::to_bits) != Ok(value.to_bits()) {
            return Err(format!("{ours} does not read back as {value:e}"));
        }
        let (a, b) = (ours.as_bytes(), std.as_bytes());
        if ours != std && (a.len() != b.len() || a[..a.len() - 1] != b[..b.len() - 1]) {
            return Err(format!("{ours} is not {std}"));
        }
        Ok(())
    }

    mod display_equivalence {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(100_000))]

            #[test]
            fn display_text_for_any_finite_value(bits in any::<u64>()) {
                let value = f64::from_bits(bits);
                if value.is_finite() {
                    display_like(value).map_err(TestCaseError::fail)?;
                }
            }

            /// Values with few digits, as sensors print them, are never ties.
            #[test]
            fn same_text_as_display_for_sensor_like_values(value in -1e4f64..1e4) {
                let rounded: f64 = format!("{value:.5}").parse().unwrap();
                prop_assert_eq!(display(rounded), format!("{}", rounded));
                display_like(value).map_err(TestCaseError::fail)?;
            }
        }
    }

    proptest::proptest! {
        #[test]
        fn fixed_decimals_read_back_as_the_rounded_decimal(
            value in -1e6..1e6f64,
            decimals in 0u8..=9,
        ) {
            let mut out = Vec::new();
            proptest::prop_assert!(push_fixed(&mut out, value, decimals));
            let written: f64 = std::str::from_utf8(&out).unwrap().parse().unwrap();
            // `format!` rounds the exact binary value; push_fixed rounds value * 10^d in f64,
            // which can differ by one unit in the last place for values within an ulp of a tie.
            // Differences of such values carry their own rounding: a few ulps of `value`.
            let slack = 8.0 * f64::EPSILON * value.abs();
            let reference: f64 = format!("{value:.prec$}", prec = usize::from(decimals)).parse().unwrap();
            let unit = 10f64.powi(-i32::from(decimals));
            proptest::prop_assert!((written - reference).abs() <= unit + slack, "{value} {decimals}: {written} vs {reference}");
            proptest::prop_assert!((written - value).abs() <= 0.5 * unit + slack);
        }
    }

    #[test]
    fn fixed_decimals_drop_trailing_zeros_and_keep_leading_ones() {
        let text = |v: f64| {
            let mut out = Vec::new();
            assert!(push_fixed(&mut out, v, 5));
            String::from_utf8(out).unwrap()
        };
        assert_eq!(text(0.5), "0.5");
        assert_eq!(text(-306.838823344), "-306.83882");
        assert_eq!(text(1.00001), "1.00001");
        assert_eq!(text(-0.000001), "0");
        assert_eq!(text(300.0), "300");
        let mut out = Vec::new();
        assert!(!push_fixed(&mut out, 1e300, 5) && out.is_empty());
    }

    #[test]
    fn refuses_values_the_reader_would_reject() {
        let columns = CsvColumns {
            time: false,
            temperature: true,
            ..CsvColumns::default()
        };
        let e = write_csv(Vec::new(), [sample(1.0)], columns).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        assert!(e.to_string().contains("temp_c"));
        let e = write_csv(Vec::new(), [sample(f64::NAN)], CsvColumns::default()).unwrap_err();
        assert!(e.to_string().contains("rate_dps is NaN"));
    }
}
