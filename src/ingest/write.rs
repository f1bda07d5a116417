//! The CSV writer, for the simulator and for exporting sessions.
//!
//! Values are written with Rust's `Display` for f64: the shortest decimal that parses back to
//! the same bits, never in exponent notation. Reading a written file therefore gives exactly the
//! values written.

use crate::calib::sample::Sample;
use std::io::{self, BufWriter, Write};

/// Which optional columns [`write_csv`] writes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CsvColumns {
    /// Write `t_s`; every sample must then have `t_s`.
    pub time: bool,
    /// Write `temp_c`; every sample must then have `temp_c`.
    pub temperature: bool,
}

/// Writes `samples` as a CSV session: header `axis,rate_dps,gx,gy,gz[,t_s][,temp_c]`, one row per
/// sample. Fails with [`io::ErrorKind::InvalidInput`] on a value the reader would reject (not
/// finite) or a requested optional column the sample lacks, before writing any of that row.
pub fn write_csv<W: Write>(
    writer: W,
    samples: impl IntoIterator<Item = Sample>,
    columns: CsvColumns,
) -> io::Result<()> {
    let mut out = BufWriter::with_capacity(64 * 1024, writer);
    out.write_all(b"axis,rate_dps,gx,gy,gz")?;
    if columns.time {
        out.write_all(b",t_s")?;
    }
    if columns.temperature {
        out.write_all(b",temp_c")?;
    }
    out.write_all(b"\n")?;
    // One row is assembled here first, so a rejected sample leaves no partial row behind; the
    // buffer is reused, so rows cost no allocation.
    let mut row = Vec::with_capacity(160);
    for (index, sample) in samples.into_iter().enumerate() {
        row.clear();
        row.extend_from_slice(sample.axis.name().as_bytes());
        push(&mut row, sample.rate_dps, index, "rate_dps")?;
        push(&mut row, sample.gyro[0], index, "gx")?;
        push(&mut row, sample.gyro[1], index, "gy")?;
        push(&mut row, sample.gyro[2], index, "gz")?;
        if columns.time {
            push(&mut row, required(sample.t_s, index, "t_s")?, index, "t_s")?;
        }
        if columns.temperature {
            let temp_c = required(sample.temp_c, index, "temp_c")?;
            push(&mut row, temp_c, index, "temp_c")?;
        }
        row.push(b'\n');
        out.write_all(&row)?;
    }
    out.flush()
}

fn required(value: Option<f64>, index: usize, name: &str) -> io::Result<f64> {
    value.ok_or_else(|| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("sample {index} has no {name}, but the {name} column was requested"),
        )
    })
}

#[inline]
fn push(row: &mut Vec<u8>, value: f64, index: usize, name: &str) -> io::Result<()> {
    if !value.is_finite() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("sample {index}: {name} is {value}, not a finite number"),
        ));
    }
    row.push(b',');
    write!(row, "{value}")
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
        };
        write_csv(&mut out, [sample(1.5)], columns).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "axis,rate_dps,gx,gy,gz,t_s\nz,1.5,-123.13281,0.0217,0.0000001,0.5\n"
        );
    }

    #[test]
    fn refuses_values_the_reader_would_reject() {
        let columns = CsvColumns {
            time: false,
            temperature: true,
        };
        let e = write_csv(Vec::new(), [sample(1.0)], columns).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        assert!(e.to_string().contains("temp_c"));
        let e = write_csv(Vec::new(), [sample(f64::NAN)], CsvColumns::default()).unwrap_err();
        assert!(e.to_string().contains("rate_dps is NaN"));
    }
}
