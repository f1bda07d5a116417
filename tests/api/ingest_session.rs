//! The ingest layer through its public API: round trips, the two encodings agreeing, and one
//! test per error class checking that the message names the place.

use flate2::{Compression, write::GzEncoder};
use gyrocal::calib::axis::Axis;
use gyrocal::calib::sample::Sample;
use gyrocal::calib::steps::{Step, StepAccumulator};
use gyrocal::ingest::{
    CsvColumns, IngestError, IngestOptions, MAX_STEPS, ParsedSession, SessionFormat, read_csv,
    read_json, read_session, write_csv,
};
use proptest::prelude::*;
use std::collections::BTreeMap;
use std::io::{self, Read, Write};

const RATES: [f64; 3] = [-100.0, 0.0, 250.5];

fn small() -> IngestOptions {
    IngestOptions { min_samples: 1 }
}

/// A deterministic session: `n` samples per step, every axis at every rate of `RATES`.
fn samples(n: usize) -> Vec<Sample> {
    let mut out = Vec::new();
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut noise = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    for axis in Axis::ALL {
        for rate_dps in RATES {
            for i in 0..n {
                let mut gyro = [noise() * 0.1, noise() * 0.1, noise() * 0.1];
                gyro[axis.index()] += rate_dps * 1.002;
                out.push(Sample {
                    axis,
                    rate_dps,
                    gyro,
                    t_s: Some(i as f64 * 0.01),
                    temp_c: Some(24.0 + noise()),
                });
            }
        }
    }
    out
}

fn csv(samples: &[Sample], columns: CsvColumns) -> String {
    let mut out = Vec::new();
    write_csv(&mut out, samples.iter().copied(), columns).unwrap();
    String::from_utf8(out).unwrap()
}

/// The steps a session should produce: the samples accumulated directly, in input order.
fn expected_steps(samples: &[Sample], temperature: bool) -> Vec<Step> {
    let mut steps: BTreeMap<(Axis, u64), StepAccumulator> = BTreeMap::new();
    for s in samples {
        let acc = steps
            .entry((s.axis, (s.rate_dps + 0.0).to_bits()))
            .or_default();
        acc.push(s.gyro);
        if temperature {
            acc.push_temperature(s.temp_c.unwrap());
        }
    }
    let mut out: Vec<Step> = steps
        .iter()
        .map(|((axis, bits), acc)| acc.finish(*axis, f64::from_bits(*bits)))
        .collect();
    out.sort_by(|a, b| a.axis.cmp(&b.axis).then(a.rate_dps.total_cmp(&b.rate_dps)));
    out
}

fn gzip(data: &[u8]) -> Vec<u8> {
    let mut encoder = GzEncoder::new(Vec::new(), Compression::default());
    encoder.write_all(data).unwrap();
    encoder.finish().unwrap()
}

fn json(samples: &[Sample], temperature: bool) -> String {
    let mut text = String::from("{\"format\": \"gyrocal-session/1\", \"steps\": [");
    let mut groups: Vec<Vec<Sample>> = Vec::new();
    for s in samples {
        match groups.last_mut() {
            Some(g) if g[0].axis == s.axis && g[0].rate_dps == s.rate_dps => g.push(*s),
            _ => groups.push(vec![*s]),
        }
    }
    for (i, g) in groups.iter().enumerate() {
        let gyro: Vec<String> = g
            .iter()
            .map(|s| format!("[{}, {}, {}]", s.gyro[0], s.gyro[1], s.gyro[2]))
            .collect();
        text.push_str(if i == 0 { "\n" } else { ",\n" });
        text.push_str(&format!(
            "{{\"axis\": \"{}\", \"rate_dps\": {}, \"samples\": [{}]",
            g[0].axis,
            g[0].rate_dps,
            gyro.join(", ")
        ));
        if temperature {
            let temps: Vec<String> = g.iter().map(|s| s.temp_c.unwrap().to_string()).collect();
            text.push_str(&format!(", \"temp_c\": [{}]", temps.join(", ")));
        }
        text.push('}');
    }
    text.push_str("\n]}\n");
    text
}

fn csv_err(text: &str) -> IngestError {
    read_csv(text.as_bytes(), &small()).expect_err(text)
}

fn json_err(text: &str) -> IngestError {
    read_json(text.as_bytes(), &small()).expect_err(text)
}

// ---------------------------------------------------------------- round trips and agreement

#[test]
fn written_csv_reads_back_to_bit_identical_steps() {
    let data = samples(150);
    for (time, temperature) in [(false, false), (true, false), (false, true), (true, true)] {
        let columns = CsvColumns {
            time,
            temperature,
            ..CsvColumns::default()
        };
        let parsed = read_csv(csv(&data, columns).as_bytes(), &IngestOptions::default()).unwrap();
        assert_eq!(parsed.steps, expected_steps(&data, temperature));
        assert_eq!(parsed.rows, data.len() as u64);
        assert_eq!(
            (parsed.has_time, parsed.has_temperature),
            (time, temperature)
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Any finite values, subnormals and 300-digit magnitudes included, survive the trip.
    #[test]
    fn round_trip_is_exact_for_any_finite_values(
        raw in proptest::collection::vec((any::<u64>(), any::<u64>(), any::<u64>()), 1..30),
        rate_bits in proptest::collection::vec(any::<u64>(), 3),
    ) {
        let finite = |bits: u64| {
            let x = f64::from_bits(bits);
            if x.is_finite() { x } else { f64::from_bits(bits >> 12) }
        };
        let mut data = Vec::new();
        for axis in Axis::ALL {
            for (k, &rb) in rate_bits.iter().enumerate() {
                // Distinct rates: the random value plus its index.
                let rate_dps = finite(rb) + k as f64;
                for &(a, b, c) in &raw {
                    data.push(Sample {
                        axis, rate_dps, gyro: [finite(a), finite(b), finite(c)],
                        t_s: Some(finite(a ^ b)), temp_c: Some(finite(b ^ c)),
                    });
                }
            }
        }
        let text = csv(&data, CsvColumns { time: true, temperature: true,
            ..CsvColumns::default()
        });
        match read_csv(text.as_bytes(), &small()) {
            Ok(parsed) => {
                let expected = expected_steps(&data, true);
                prop_assert_eq!(parsed.steps.len(), expected.len());
                for (got, want) in parsed.steps.iter().zip(&expected) {
                    prop_assert_eq!(got.axis, want.axis);
                    prop_assert_eq!(got.rate_dps.to_bits(), want.rate_dps.to_bits());
                    prop_assert_eq!(got.count, want.count);
                    prop_assert_eq!(got.mean.map(f64::to_bits), want.mean.map(f64::to_bits));
                    prop_assert_eq!(
                        got.temperature_c.map(f64::to_bits),
                        want.temperature_c.map(f64::to_bits)
                    );
                }
            }
            // Random rates can collide (k added to 1e300 changes nothing): then an axis has
            // fewer than three rates, which is the one legitimate refusal here.
            Err(e) => prop_assert!(matches!(e, IngestError::TooFewRates { .. }), "{}", e),
        }
    }
}

#[test]
fn json_and_csv_of_the_same_session_agree() {
    let data = samples(120);
    let from_csv = read_csv(
        csv(
            &data,
            CsvColumns {
                time: false,
                temperature: true,
                ..CsvColumns::default()
            },
        )
        .as_bytes(),
        &IngestOptions::default(),
    )
    .unwrap();
    let from_json = read_json(json(&data, true).as_bytes(), &IngestOptions::default()).unwrap();
    assert_eq!(from_json.steps, from_csv.steps);
    assert_eq!(from_json.rows, from_csv.rows);
    assert!(from_json.has_temperature && !from_json.has_time);
}

#[test]
fn gzip_crlf_and_bom_give_the_same_session() {
    let data = samples(110);
    let text = csv(&data, CsvColumns::default());
    let plain = read_csv(text.as_bytes(), &IngestOptions::default()).unwrap();
    let crlf = format!("\u{feff}# exported\r\n{}", text.replace('\n', "\r\n"));
    assert_eq!(
        read_csv(crlf.as_bytes(), &IngestOptions::default()).unwrap(),
        plain
    );
    let compressed = gzip(text.as_bytes());
    let options = IngestOptions::default();
    assert_eq!(read_csv(&compressed[..], &options).unwrap(), plain);
    assert_eq!(
        read_session(&compressed[..], SessionFormat::Csv, &options).unwrap(),
        plain
    );
    let json_gz = gzip(json(&data, false).as_bytes());
    assert_eq!(
        read_session(&json_gz[..], SessionFormat::Json, &options).unwrap(),
        plain
    );
}

#[test]
fn repeated_steps_are_pooled_and_steps_are_sorted() {
    let data = samples(60);
    // The same session with each step split in two halves, the second halves after all first
    // halves, and the axes in reverse order.
    let mut reordered: Vec<Sample> = Vec::new();
    for half in 0..2 {
        for chunk in data.chunks(60).rev() {
            reordered.extend_from_slice(&chunk[half * 30..half * 30 + 30]);
        }
    }
    let options = IngestOptions { min_samples: 60 };
    let parsed: ParsedSession =
        read_csv(csv(&reordered, CsvColumns::default()).as_bytes(), &options).unwrap();
    let expected = expected_steps(&data, false);
    assert_eq!(parsed.steps.len(), expected.len());
    for (got, want) in parsed.steps.iter().zip(&expected) {
        assert_eq!(
            (got.axis, got.rate_dps, got.count),
            (want.axis, want.rate_dps, want.count)
        );
        for i in 0..3 {
            assert!((got.mean[i] - want.mean[i]).abs() <= 1e-12 * want.mean[i].abs().max(1.0));
        }
    }
    let order: Vec<(Axis, f64)> = parsed.steps.iter().map(|s| (s.axis, s.rate_dps)).collect();
    let mut sorted = order.clone();
    sorted.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
    assert_eq!(order, sorted);
}

// ---------------------------------------------------------------- one test per error class

#[test]
fn io_error_is_reported_as_such() {
    struct Failing;
    impl Read for Failing {
        fn read(&mut self, _: &mut [u8]) -> io::Result<usize> {
            Err(io::Error::other("connection reset"))
        }
    }
    for format in [SessionFormat::Csv, SessionFormat::Json] {
        let e = read_session(Failing, format, &small()).unwrap_err();
        assert!(matches!(e, IngestError::Io(_)), "{e}");
        assert!(e.to_string().contains("connection reset"), "{e}");
    }
}

#[test]
fn invalid_gzip() {
    let data = samples(3);
    for (format, text) in [
        (SessionFormat::Csv, csv(&data, CsvColumns::default())),
        (SessionFormat::Json, json(&data, false)),
    ] {
        let compressed = gzip(text.as_bytes());
        let n = compressed.len();
        let truncated = &compressed[..n - 12];
        let mut bad_checksum = compressed.clone();
        bad_checksum[n - 6] ^= 0x55;
        let not_deflate = b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x00\x03\xff\xff\xff\xff";
        for input in [
            truncated,
            &bad_checksum[..],
            &not_deflate[..],
            &b"\x1f\x8bxyz"[..],
        ] {
            let e = read_session(input, format, &small()).unwrap_err();
            assert!(matches!(e, IngestError::Gzip(_)), "{e}");
            assert!(e.to_string().starts_with("invalid gzip data: "), "{e}");
            assert_eq!(e.line(), None);
        }
    }
}

#[test]
fn empty_input() {
    for text in ["", "# nothing but comments\n\n"] {
        let e = csv_err(text);
        assert!(matches!(e, IngestError::Empty), "{e}");
        assert_eq!(e.to_string(), "empty input: no header row and no data");
    }
    assert!(matches!(json_err("  \n"), IngestError::Empty));
}

#[test]
fn header_only() {
    let e = csv_err("# made by hand\naxis,rate_dps,gx,gy,gz\r\n\r\n");
    assert_eq!(e.line(), Some(2));
    assert_eq!(
        e.to_string(),
        "line 2: header only, the session has no data rows"
    );
    let e = json_err("{\"steps\": []}");
    assert!(e.to_string().contains("the session has no steps"), "{e}");
}

#[test]
fn line_too_long() {
    let text = format!("axis,rate_dps,gx,gy,gz\nx,1,2,3,{}\n", "4".repeat(2 << 20));
    let e = csv_err(&text);
    assert_eq!(e.line(), Some(2));
    assert!(
        e.to_string().starts_with("line 2: line is longer than"),
        "{e}"
    );
}

#[test]
fn missing_column_names_it_and_lists_the_header() {
    let e = csv_err("axis , \"RATE_DPS\", gx, gy\nx,1,2,3\n");
    assert_eq!(e.line(), Some(1));
    assert_eq!(
        e.to_string(),
        r#"line 1: missing required column `gz` (header found: "axis", "RATE_DPS", "gx", "gy")"#
    );
}

#[test]
fn duplicate_column() {
    let e = csv_err("axis,rate_dps,gx,gy,gz,Gy\n");
    assert_eq!((e.line(), e.column()), (Some(1), Some(6)));
}

#[test]
fn too_few_fields() {
    let e = csv_err("axis,rate_dps,gx,gy,gz\nx,1,2,3,4\nx,1,2\n");
    assert_eq!((e.line(), e.column()), (Some(3), Some(4)));
    assert_eq!(
        e.to_string(),
        "line 3: only 3 field(s), column 4 (gy) is missing"
    );
}

#[test]
fn not_a_number_at_line_17() {
    let mut text = String::from("# session\naxis,rate_dps,gx,gy,gz\n");
    for _ in 0..14 {
        text.push_str("x,1,2,3,4\n");
    }
    text.push_str("x,1,12.3.4,3,4\n");
    let e = csv_err(&text);
    assert_eq!((e.line(), e.column()), (Some(17), Some(3)));
    assert_eq!(
        e.to_string(),
        r#"line 17, column 3 (gx): "12.3.4" is not a number"#
    );
}

#[test]
fn nan_and_infinities_are_rejected() {
    for value in [
        "nan",
        "NaN",
        "inf",
        "-inf",
        "infinity",
        "-Infinity",
        "1e999",
    ] {
        let e = csv_err(&format!("axis,gz,rate_dps,gx,gy\ny,{value},5,1,2\n"));
        assert!(matches!(e, IngestError::NotFinite { .. }), "{e}");
        assert_eq!((e.line(), e.column()), (Some(2), Some(2)));
        assert_eq!(
            e.to_string(),
            format!("line 2, column 2 (gz): {value:?} is not a finite number")
        );
    }
}

#[test]
fn unknown_axis() {
    let e = csv_err("rate_dps,axis,gx,gy,gz\n1,q,2,3,4\n");
    assert_eq!((e.line(), e.column()), (Some(2), Some(2)));
    assert_eq!(
        e.to_string(),
        r#"line 2, column 2 (axis): unknown axis "q", expected x, y or z"#
    );
    let e = json_err(r#"{"steps": [{"axis": "roll", "rate_dps": 1, "samples": [[1, 2, 3]]}]}"#);
    assert_eq!(e.json_path(), Some("steps[0].axis"));
    assert!(e.to_string().contains(r#"unknown axis "roll""#), "{e}");
}

#[test]
fn invalid_utf8_in_a_field_that_matters() {
    let e = read_csv(&b"axis,rate_dps,gx,gy,gz\nx,1,2,\xc3\x28,4\n"[..], &small()).unwrap_err();
    assert!(matches!(e, IngestError::InvalidUtf8 { .. }), "{e}");
    assert_eq!((e.line(), e.column()), (Some(2), Some(4)));
    assert!(
        e.to_string()
            .starts_with("line 2, column 4 (gy): invalid UTF-8"),
        "{e}"
    );
    let e = read_json(&b"{\"steps\": [{\"axis\": \"\xff\"}]}"[..], &small()).unwrap_err();
    assert!(matches!(e, IngestError::Json { line: 1, .. }), "{e}");
}

#[test]
fn too_many_steps() {
    let mut text = String::from("axis,rate_dps,gx,gy,gz\n");
    for i in 0..=MAX_STEPS {
        text.push_str(&format!("x,{i},1,2,3\n"));
    }
    let e = csv_err(&text);
    assert_eq!(e.line(), Some(MAX_STEPS as u64 + 2));
    assert!(
        e.to_string().contains("more than 65536 distinct steps"),
        "{e}"
    );
}

#[test]
fn step_with_too_few_samples_names_axis_rate_count_and_first_line() {
    let mut data = samples(100);
    // Drop 5 samples of y at 0 deg/s.
    let start = data
        .iter()
        .position(|s| s.axis == Axis::Y && s.rate_dps == 0.0)
        .unwrap();
    data.drain(start..start + 5);
    let text = csv(&data, CsvColumns::default());
    let e = read_csv(text.as_bytes(), &IngestOptions::default()).unwrap_err();
    let first_line = start as u64 + 2;
    assert_eq!(e.line(), Some(first_line));
    assert_eq!(
        e.to_string(),
        format!(
            "axis y, rate 0 deg/s (step first seen at line {first_line}): \
             95 sample(s), at least 100 required"
        )
    );
    let e = read_json(json(&data, false).as_bytes(), &IngestOptions::default()).unwrap_err();
    // The JSON text has one step object per line, after the opening line.
    assert_eq!(e.line(), Some(2 + 4));
    assert!(
        e.to_string()
            .contains("95 sample(s), at least 100 required"),
        "{e}"
    );
    let relaxed = IngestOptions { min_samples: 95 };
    assert!(read_csv(text.as_bytes(), &relaxed).is_ok());
}

#[test]
fn fewer_than_three_rates_on_an_axis() {
    let data: Vec<Sample> = samples(2)
        .into_iter()
        .filter(|s| s.axis != Axis::Z || s.rate_dps != 0.0)
        .collect();
    let e = read_csv(csv(&data, CsvColumns::default()).as_bytes(), &small()).unwrap_err();
    assert_eq!(
        e.to_string(),
        "axis z: only 2 distinct rate(s) (-100, 250.5 deg/s), at least 3 required"
    );
}

#[test]
fn axis_never_excited() {
    let data: Vec<Sample> = samples(2)
        .into_iter()
        .filter(|s| s.axis != Axis::Y)
        .collect();
    let e = read_csv(csv(&data, CsvColumns::default()).as_bytes(), &small()).unwrap_err();
    assert_eq!(
        e.to_string(),
        "axis y is never excited: no step has it as the turntable axis (axes found: x, z)"
    );
    let e = read_json(json(&data, false).as_bytes(), &small()).unwrap_err();
    assert!(
        matches!(e, IngestError::AxisNotExcited { axis: Axis::Y, .. }),
        "{e}"
    );
}

#[test]
fn json_errors_name_line_column_and_path() {
    let text = "{\"steps\": [\n  {\"axis\": \"x\", \"rate_dps\": 1,\n   \"samples\": [[1, 2, 3], [4, null, 6]]}\n]}";
    let e = json_err(text);
    assert_eq!(e.line(), Some(3));
    assert_eq!(e.column(), Some(34));
    assert_eq!(e.json_path(), Some("steps[0].samples[1][1]"));
    assert_eq!(
        e.to_string(),
        "line 3, column 34 at steps[0].samples[1][1]: invalid type: null, expected f64"
    );
    let e = json_err(
        "{\"steps\": [{\"axis\": \"x\", \"rate_dps\": 1, \"samples\": [[1, 2, 3]], \"colour\": 1}]}",
    );
    assert_eq!(e.json_path(), Some("steps[0].colour"));
    assert!(e.to_string().contains("unknown field `colour`"), "{e}");
}
