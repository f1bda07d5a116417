//! No byte sequence makes the readers panic: arbitrary bytes, and valid sessions damaged in the
//! ways uploads get damaged (truncation, flipped bytes, stray separators, line-end conversion,
//! gzip of garbage), all come back as `Ok` or a typed error.

use flate2::{Compression, write::GzEncoder};
use gyrocal::ingest::{IngestError, IngestOptions, ParsedSession, read_csv, read_json};
use proptest::prelude::*;
use std::io::Write;

fn options() -> IngestOptions {
    IngestOptions { min_samples: 1 }
}

fn valid_csv() -> Vec<u8> {
    let mut text = String::from("# bench export\naxis,rate_dps,gx,gy,gz,t_s,temp_c\n");
    let mut t = 0.0;
    for axis in ["x", "y", "Z"] {
        for rate in ["-300", "0", "12.5"] {
            for i in 0..4 {
                t += 0.01;
                text.push_str(&format!(
                    "{axis},{rate},-123.1328{i},0.021{i},-0.33{i},{t:.2},24.{i}\n"
                ));
            }
        }
    }
    text.into_bytes()
}

fn valid_json() -> Vec<u8> {
    let mut text = String::from("{\"format\": \"gyrocal-session/1\", \"steps\": [");
    let mut first = true;
    for axis in ["x", "y", "Z"] {
        for rate in ["-300", "0", "12.5e0"] {
            if !first {
                text.push(',');
            }
            first = false;
            text.push_str(&format!(
                "\n {{\"axis\": \"{axis}\", \"rate_dps\": {rate}, \"samples\": [[1.5, -2, 3e-3], [1, 2, 3]], \"temp_c\": [24, 24.5]}}"
            ));
        }
    }
    text.push_str("\n]}\n");
    text.into_bytes()
}

fn gzip(data: &[u8]) -> Vec<u8> {
    let mut encoder = GzEncoder::new(Vec::new(), Compression::fast());
    encoder.write_all(data).unwrap();
    encoder.finish().unwrap()
}

/// Runs a reader and checks the error, if any, is well formed: its message renders and the
/// line it names, if any, is 1-based.
fn check(result: Result<ParsedSession, IngestError>) -> Result<(), TestCaseError> {
    match result {
        Ok(session) => {
            prop_assert!(session.rows > 0);
            prop_assert!(session.steps.iter().all(|s| s.count > 0));
        }
        Err(e) => {
            prop_assert!(!e.to_string().is_empty());
            if let Some(line) = e.line() {
                prop_assert!(line >= 1, "{}", e);
            }
            if let Some(column) = e.column() {
                prop_assert!(
                    column >= 1 || matches!(e, IngestError::Json { .. }),
                    "{}",
                    e
                );
            }
        }
    }
    Ok(())
}

fn both(bytes: &[u8]) -> Result<(), TestCaseError> {
    check(read_csv(bytes, &options()))?;
    check(read_json(bytes, &options()))
}

#[derive(Clone, Debug)]
enum Damage {
    Truncate(usize),
    Flip(usize, u8),
    Insert(usize, u8),
    Delete(usize),
}

fn damage() -> impl Strategy<Value = Damage> {
    let separators = prop::sample::select(vec![
        b',', b'\n', b'\r', b'"', b'#', b' ', b'.', b'-', b'e', b'[', b']', b'{', b'}', b':', 0x00,
        0x1f, 0x8b, 0xff, 0xc3,
    ]);
    prop_oneof![
        any::<usize>().prop_map(Damage::Truncate),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Damage::Flip(i, b)),
        (any::<usize>(), separators).prop_map(|(i, b)| Damage::Insert(i, b)),
        any::<usize>().prop_map(Damage::Delete),
    ]
}

fn apply(data: &mut Vec<u8>, damage: &[Damage]) {
    for d in damage {
        let len = data.len().max(1);
        match *d {
            Damage::Truncate(i) => data.truncate(i % len),
            Damage::Flip(i, b) if !data.is_empty() => data[i % len] ^= b | 1,
            Damage::Insert(i, b) => data.insert(i % (data.len() + 1), b),
            Damage::Delete(i) if !data.is_empty() => {
                data.remove(i % len);
            }
            _ => {}
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2_000))]

    #[test]
    fn arbitrary_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        both(&bytes)?;
    }

    #[test]
    fn arbitrary_bytes_after_a_valid_header(
        tail in proptest::collection::vec(any::<u8>(), 0..400)
    ) {
        let mut csv = b"axis,rate_dps,gx,gy,gz,temp_c\n".to_vec();
        csv.extend_from_slice(&tail);
        check(read_csv(&csv[..], &options()))?;
        let mut json = b"{\"steps\": [{\"axis\": \"x\", \"rate_dps\": 1, \"samples\": [".to_vec();
        json.extend_from_slice(&tail);
        check(read_json(&json[..], &options()))?;
    }

    #[test]
    fn damaged_csv(damage in proptest::collection::vec(damage(), 1..6)) {
        let mut data = valid_csv();
        apply(&mut data, &damage);
        both(&data)?;
    }

    #[test]
    fn damaged_json(damage in proptest::collection::vec(damage(), 1..6)) {
        let mut data = valid_json();
        apply(&mut data, &damage);
        both(&data)?;
    }

    #[test]
    fn damaged_gzip(
        json in any::<bool>(),
        damage in proptest::collection::vec(damage(), 1..4),
    ) {
        let mut data = gzip(&if json { valid_json() } else { valid_csv() });
        apply(&mut data, &damage);
        both(&data)?;
    }

    #[test]
    fn gzip_of_garbage(bytes in proptest::collection::vec(any::<u8>(), 0..300), wrap in any::<bool>()) {
        // Either a gzip stream of garbage, or garbage behind the gzip magic.
        let data = if wrap {
            gzip(&bytes)
        } else {
            let mut data = vec![0x1f, 0x8b];
            data.extend_from_slice(&bytes);
            data
        };
        both(&data)?;
    }

    #[test]
    fn damaged_text_inside_gzip(damage in proptest::collection::vec(damage(), 1..4)) {
        let mut csv = valid_csv();
        apply(&mut csv, &damage);
        check(read_csv(&gzip(&csv)[..], &options()))?;
        let mut json = valid_json();
        apply(&mut json, &damage);
        check(read_json(&gzip(&json)[..], &options()))?;
    }

    /// Line-end conversion changes nothing, with or without a trailing newline.
    #[test]
    fn crlf_is_the_same_session(drop_final_newline in any::<bool>()) {
        let lf = valid_csv();
        let mut crlf = Vec::new();
        for &b in &lf {
            if b == b'\n' {
                crlf.push(b'\r');
            }
            crlf.push(b);
        }
        if drop_final_newline {
            crlf.truncate(crlf.len() - 2);
        }
        prop_assert_eq!(read_csv(&lf[..], &options()).unwrap(), read_csv(&crlf[..], &options()).unwrap());
    }
}

#[test]
fn the_valid_inputs_are_valid() {
    let csv = read_csv(&valid_csv()[..], &options()).unwrap();
    assert_eq!((csv.rows, csv.steps.len()), (36, 9));
    let json = read_json(&valid_json()[..], &options()).unwrap();
    assert_eq!((json.rows, json.steps.len()), (18, 9));
}
