//! Arbitrary and mutated bytes into the CSV and JSON upload over HTTP: every answer is one of the
//! upload's documented statuses, errors are problem documents, never a 5xx or a dead server, and
//! the mutations that still make a session are fitted, stored and read back byte for byte. One
//! server for all cases; the number of cases is bounded (`PROPTEST_CASES` overrides it).

use crate::support::{TestApp, client_with, spawn_app};
use gyrocal::auth::Role;
use gyrocal::calib::simulator::{DeviceModel, SessionPlan, simulate};
use gyrocal::ingest::{CsvColumns, write_csv};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::io::Write;

/// The upload's documented statuses (its OpenAPI responses).
const DOCUMENTED: [u16; 7] = [200, 201, 400, 409, 413, 415, 422];

struct Fixture {
    rt: tokio::runtime::Runtime,
    app: TestApp,
    station: reqwest::Client,
}

fn fixture() -> Fixture {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (app, station) = rt.block_on(async {
        let app = spawn_app().await;
        let station = client_with(&app.token(Role::Station, "fuzz-station", None).await);
        (app, station)
    });
    Fixture { rt, app, station }
}

/// A session that fits with the default options (`min_samples` = 100: 100 samples a step), kept
/// small so that fitting a mutation is cheap: 13 rates, -300 to +300 deg/s in steps of 50, on
/// each axis (3,900 rows, about 120 KB).
fn valid_csv() -> Vec<u8> {
    let plan = SessionPlan {
        rates_dps: (-6..=6).map(|i| f64::from(i) * 50.0).collect(),
        samples_per_step: 100,
        seed: 1,
        ..SessionPlan::default()
    };
    let mut out = Vec::new();
    write_csv(
        &mut out,
        simulate(&DeviceModel::paper(), &plan),
        CsvColumns {
            time: false,
            temperature: false,
            ..CsvColumns::default()
        },
    )
    .unwrap();
    out
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    encoder.write_all(bytes).unwrap();
    encoder.finish().unwrap()
}

struct Answer {
    status: u16,
    content_type: String,
    text: String,
}

fn upload(f: &Fixture, serial: &str, content_type: &str, gzip: bool, body: Vec<u8>) -> Answer {
    f.rt.block_on(async {
        let mut req = f
            .station
            .post(f.app.api(&format!("/devices/{serial}/sessions")))
            .header("content-type", content_type)
            .body(body);
        if gzip {
            req = req.header("content-encoding", "gzip");
        }
        let r = req.send().await.expect("the server answers");
        Answer {
            status: r.status().as_u16(),
            content_type: r
                .headers()
                .get("content-type")
                .and_then(|v| v.to_str().ok())
                .unwrap_or("")
                .to_string(),
            text: r.text().await.expect("a whole body"),
        }
    })
}

/// A documented status; an error is a problem document with that status.
fn assert_documented(a: &Answer) {
    assert!(DOCUMENTED.contains(&a.status), "{}: {}", a.status, a.text);
    if a.status >= 400 {
        assert_eq!(
            a.content_type, "application/problem+json",
            "{}: {}",
            a.status, a.text
        );
        let problem: serde_json::Value = serde_json::from_str(&a.text).expect("problem is JSON");
        assert_eq!(problem["status"], a.status, "{}", a.text);
        assert!(problem["detail"].is_string(), "{}", a.text);
    } else {
        assert_eq!(a.content_type, "application/json", "{}", a.text);
    }
}

fn config(default_cases: u32) -> Config {
    Config {
        cases: std::env::var("PROPTEST_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default_cases),
        failure_persistence: None,
        ..Config::default()
    }
}

fn content_type() -> impl Strategy<Value = &'static str> {
    prop_oneof![Just("text/csv"), Just("application/json")]
}

#[test]
fn arbitrary_bytes_are_a_documented_4xx_problem_never_a_5xx() {
    let f = fixture();
    let strategy = (
        proptest::collection::vec(any::<u8>(), 0..4096),
        content_type(),
        any::<bool>(),
    );
    TestRunner::new(config(48))
        .run(&strategy, |(bytes, ct, gzip)| {
            let a = upload(&f, "FUZZ-ARB", ct, gzip, bytes);
            assert_documented(&a);
            // Random bytes are never a session (a 2xx would mean the parser accepts garbage).
            prop_assert!((400..500).contains(&a.status), "{}: {}", a.status, a.text);
            Ok(())
        })
        .unwrap();
}

/// How a mutation changes the valid session.
#[derive(Clone, Debug)]
enum Mutation {
    /// Any byte anywhere: mostly a parse error naming line and column.
    Byte(prop::sample::Index, u8),
    /// A digit replaced by another: mostly still a session, with other numbers, so it is fitted
    /// and stored.
    Digit(prop::sample::Index, u8),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        1 => (any::<prop::sample::Index>(), any::<u8>()).prop_map(|(at, b)| Mutation::Byte(at, b)),
        4 => (any::<prop::sample::Index>(), b'0'..=b'9').prop_map(|(at, d)| Mutation::Digit(at, d)),
    ]
}

fn mutate(valid: &[u8], mutations: &[Mutation], cut: Option<prop::sample::Index>) -> Vec<u8> {
    let mut body = valid.to_vec();
    let digits: Vec<usize> = (0..body.len())
        .filter(|&i| body[i].is_ascii_digit())
        .collect();
    for m in mutations {
        match m {
            Mutation::Byte(at, byte) => {
                let i = at.index(body.len());
                body[i] = *byte;
            }
            Mutation::Digit(at, digit) => body[digits[at.index(digits.len())]] = *digit,
        }
    }
    if let Some(cut) = cut {
        body.truncate(cut.index(body.len()));
    }
    body
}

#[test]
fn a_mutated_valid_session_is_stored_intact_or_a_documented_problem_never_a_5xx() {
    let f = fixture();
    let valid = valid_csv();
    // The seed itself fits and is stored (201): the mutations start from a session that reaches
    // the fit and the store.
    let seed = upload(&f, "FUZZ-SEED", "text/csv", false, valid.clone());
    assert_eq!(seed.status, 201, "{}", seed.text);

    let strategy = (
        proptest::collection::vec(mutation(), 1..4),
        proptest::option::weighted(0.1, any::<prop::sample::Index>()),
        any::<bool>(),
    );
    let stored = std::cell::Cell::new(0u32);
    let refused = std::cell::Cell::new(0u32);
    let serial = std::cell::Cell::new(0u32);
    TestRunner::new(config(32))
        .run(&strategy, |(mutations, cut, compress)| {
            let body = mutate(&valid, &mutations, cut);
            // A device per case, so that a mutation equal to an earlier one is still a new upload.
            serial.set(serial.get() + 1);
            let serial = format!("FUZZ-{}", serial.get());
            let sent = if compress { gzip(&body) } else { body.clone() };
            let a = upload(&f, &serial, "text/csv", compress, sent.clone());
            assert_documented(&a);
            if a.status == 201 {
                stored.set(stored.get() + 1);
                let created: serde_json::Value = serde_json::from_str(&a.text).unwrap();
                prop_assert_eq!(&created["version"], 1, "{}", a.text);
                // The raw bytes as uploaded (compressed or not), exactly.
                let raw = f.rt.block_on(async {
                    let r = f
                        .app
                        .get(&format!("/sessions/{}/raw", created["session_id"]))
                        .await;
                    assert_eq!(r.status(), 200);
                    r.bytes().await.unwrap()
                });
                prop_assert!(raw.as_ref() == sent.as_slice(), "raw bytes differ");
                let versions = f.rt.block_on(f.app.version_count(&serial));
                prop_assert_eq!(versions, 1);
            } else {
                refused.set(refused.get() + 1);
                prop_assert!(a.status != 200, "a new device cannot repeat an upload");
                // Nothing half-written: the refused upload left no device behind.
                let r = f.rt.block_on(f.app.get(&format!("/devices/{serial}")));
                prop_assert_eq!(r.status().as_u16(), 404);
            }
            Ok(())
        })
        .unwrap();
    eprintln!(
        "mutated sessions: {} stored, {} refused",
        stored.get(),
        refused.get()
    );
    // Four in five mutations replace a digit, nine in ten cases keep the whole body: about half
    // of the cases are sessions that fit (15-20 of 32 in five runs). Both outcomes must have been
    // reached, or the test did not exercise what it claims; with p = 0.5, fewer than one in
    // eight stored has a chance of about 1e-6 in 32 cases.
    let cases = stored.get() + refused.get();
    assert!(
        stored.get() >= cases / 8,
        "stored {} of {cases}",
        stored.get()
    );
    assert!(refused.get() >= 1, "refused {} of {cases}", refused.get());
}
