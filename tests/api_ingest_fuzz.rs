//! Arbitrary bytes into the CSV and JSON upload over HTTP: always a 4xx problem document, never
//! a 5xx or a dead server. One server for all cases; the number of cases is bounded
//! (`PROPTEST_CASES` overrides it).

mod support;

use gyrocal::auth::Role;
use proptest::prelude::*;
use support::{TestApp, client_with, session_csv_with, spawn_app};

struct Fixture {
    rt: tokio::runtime::Runtime,
    app: TestApp,
    station: reqwest::Client,
    valid_csv: Vec<u8>,
}

fn fixture() -> Fixture {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (app, station) = rt.block_on(async {
        let app = spawn_app().await;
        let station = client_with(&app.token(Role::Station, "fuzz-station", None).await);
        (app, station)
    });
    Fixture {
        rt,
        app,
        station,
        // Small, so a mutation that still parses is cheap to fit.
        valid_csv: session_csv_with(1, 10),
    }
}

/// Sends `body` and returns (status, content type, body text); panics on a 5xx.
fn upload(f: &Fixture, content_type: &str, gzip: bool, body: Vec<u8>) -> (u16, String, String) {
    f.rt.block_on(async {
        let mut req = f
            .station
            .post(f.app.api("/devices/FUZZ-1/sessions"))
            .header("content-type", content_type)
            .body(body);
        if gzip {
            req = req.header("content-encoding", "gzip");
        }
        let r = req.send().await.expect("the server answers");
        let status = r.status().as_u16();
        let ct = r
            .headers()
            .get("content-type")
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
            .to_string();
        (status, ct, r.text().await.unwrap_or_default())
    })
}

fn assert_client_error(status: u16, ct: &str, text: &str) {
    assert!((400..500).contains(&status), "{status}: {text}");
    assert_eq!(ct, "application/problem+json", "{status}: {text}");
    let problem: serde_json::Value = serde_json::from_str(text).expect("problem is JSON");
    assert_eq!(problem["status"], status);
}

fn content_type() -> impl Strategy<Value = &'static str> {
    prop_oneof![Just("text/csv"), Just("application/json")]
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(48),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn arbitrary_bytes_are_a_4xx_problem_never_a_5xx(
        bytes in proptest::collection::vec(any::<u8>(), 0..4096),
        ct in content_type(),
        gzip in any::<bool>(),
    ) {
        let f = FIXTURE.with(|f| f.clone());
        let (status, ct, text) = upload(&f, ct, gzip, bytes);
        assert_client_error(status, &ct, &text);
    }

    #[test]
    fn a_mutated_valid_session_is_stored_or_a_4xx_problem_never_a_5xx(
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
        truncate in any::<bool>(),
        ct in content_type(),
    ) {
        let f = FIXTURE.with(|f| f.clone());
        let mut body = f.valid_csv.clone();
        for (at, byte) in flips {
            let i = at.index(body.len());
            body[i] = byte;
        }
        if truncate {
            body.truncate(cut.index(body.len()));
        }
        let (status, ct, text) = upload(&f, ct, false, body);
        if !(200..300).contains(&status) {
            assert_client_error(status, &ct, &text);
        }
    }
}

thread_local! {
    static FIXTURE: std::rc::Rc<Fixture> = std::rc::Rc::new(fixture());
}
