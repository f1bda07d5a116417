//! Issue 8's policy findings, end to end against the real server (in-process on port 0 over a
//! real SQLite file, or a PostgreSQL database of its own when `GYROCAL_TEST_POSTGRES` is set) or
//! the real binary: acceptance limits a station cannot choose, idempotency keys scoped to the
//! caller, device-token prefixes, file modes, and the small ones (two `Authorization` headers,
//! Rust type names in messages, non-UTF-8 and bidi controls in labels, a write-locked database).

use crate::support::{TestApp, assert_problem, client_with, session_csv, spawn_app};
use gyrocal::auth::Role;
use serde_json::{Value, json};
use std::io::BufRead;
use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Stdio};

const BIN: &str = env!("CARGO_BIN_EXE_gyrocal");

async fn post_session(
    app: &TestApp,
    client: &reqwest::Client,
    serial: &str,
    body: Vec<u8>,
    query: &str,
    key: Option<&str>,
) -> reqwest::Response {
    let mut request = client
        .post(app.api(&format!("/devices/{serial}/sessions{query}")))
        .header("content-type", "text/csv")
        .body(body);
    if let Some(key) = key {
        request = request.header("idempotency-key", key);
    }
    request.send().await.expect("request")
}

/// The status, headers and problem document of a response, checked to be problem+json.
async fn problem(r: reqwest::Response, status: u16) -> (reqwest::header::HeaderMap, Value) {
    let headers = r.headers().clone();
    let actual = r.status();
    let body: Value = r.json().await.expect("json");
    assert_eq!(actual, status, "status; body {body}");
    assert_problem(status, &headers, &body);
    (headers, body)
}

fn detail(body: &Value) -> &str {
    body["detail"].as_str().expect("detail")
}

async fn put_json(app: &TestApp, path: &str, body: Value) -> reqwest::Response {
    app.client
        .put(app.api(path))
        .json(&body)
        .send()
        .await
        .expect("request")
}

// --- Acceptance limits a station cannot choose -------------------------------------------------

#[tokio::test]
async fn a_station_cannot_change_a_devices_model_so_rejected_devices_stay_rejected_and_qa_counts_the_judged_model()
 {
    let app = spawn_app().await;
    let station = app.client_as(Role::Station, "station-1").await;
    let device = client_with(&app.token(Role::Device, "line-1", None).await);
    // A limit no fit meets (the paper device's stage-2 RMS is about 0.1 deg/s).
    let r = put_json(
        &app,
        "/models/MG-300/limits",
        json!({"max_rms_stage2_dps": 1e-9}),
    )
    .await;
    assert_eq!(r.status(), 200);

    // First seen as MG-300: judged by its limits, rejected.
    let r = post_session(
        &app,
        &station,
        "GYRO-1",
        session_csv(1),
        "?model=MG-300",
        None,
    )
    .await;
    assert_eq!(r.status(), 201);
    assert_eq!(r.json::<Value>().await.unwrap()["status"], "rejected");

    // Another model, or the same name in another case (names are matched exactly), is 409
    // naming both, and nothing is stored.
    for claimed in ["NOLIMITS", "mg-300"] {
        let r = post_session(
            &app,
            &station,
            "GYRO-1",
            session_csv(2),
            &format!("?model={claimed}"),
            None,
        )
        .await;
        let (_, body) = problem(r, 409).await;
        assert!(
            detail(&body).contains("\"MG-300\"")
                && detail(&body).contains(&format!("\"{claimed}\"")),
            "{body}"
        );
    }
    assert_eq!(app.version_count("GYRO-1").await, 1);
    assert_eq!(app.json("/devices/GYRO-1").await["model"], "MG-300");

    // Without `model`, and with the device's own: still MG-300's limits, still rejected.
    for query in ["", "?model=MG-300"] {
        let seed = 3 + query.len() as u64;
        let r = post_session(&app, &station, "GYRO-1", session_csv(seed), query, None).await;
        assert_eq!(r.status(), 201);
        assert_eq!(r.json::<Value>().await.unwrap()["status"], "rejected");
    }
    // Nothing was ever served to the device.
    let r = device
        .get(app.api("/devices/GYRO-1/coefficients"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 404);

    // A station may not set the model; an admin may, audited.
    let r = station
        .put(app.api("/devices/GYRO-1/model"))
        .json(&json!({"model": "MG-400"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 403);
    // An admin may, to a registered model only: 422 naming the closest, then registered.
    let r = put_json(&app, "/devices/GYRO-1/model", json!({"model": "MG-400"})).await;
    assert_eq!(r.status(), 422);
    let refused: Value = r.json().await.unwrap();
    assert_eq!(refused["type"], "urn:gyrocal:problem:unregistered-model");
    assert!(
        refused["detail"].as_str().unwrap().contains(
            r#"model "MG-400" is not registered; the closest registered models: "MG-300""#
        ),
        "{refused}"
    );
    assert_eq!(app.register_model("MG-400").await.status(), 201);
    let r = put_json(&app, "/devices/GYRO-1/model", json!({"model": "MG-400"})).await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.json::<Value>().await.unwrap()["model"], "MG-400");
    let audit = app.json("/devices/GYRO-1/audit").await;
    let change = audit
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["action"] == "model")
        .expect("a model event");
    assert_eq!(change["actor"], "test-admin");
    assert_eq!(change["detail"], "model \"MG-300\" -> \"MG-400\"");

    // MG-400 has no limits: the next upload passes and is served.
    let r = post_session(&app, &station, "GYRO-1", session_csv(9), "", None).await;
    assert_eq!(r.status(), 201);
    assert_eq!(r.json::<Value>().await.unwrap()["status"], "active");
    assert_eq!(
        device
            .get(app.api("/devices/GYRO-1/coefficients"))
            .send()
            .await
            .unwrap()
            .status(),
        200
    );

    // QA counts each version under the model that judged it, not the device's model now.
    let summary = app.json("/qa/summary").await;
    let groups: Vec<(Value, u64, u64)> = summary
        .as_array()
        .unwrap()
        .iter()
        .map(|g| {
            (
                g["model"].clone(),
                g["passed"].as_u64().unwrap(),
                g["failed"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        groups,
        [(json!("MG-300"), 0, 3), (json!("MG-400"), 1, 0)],
        "{summary}"
    );
    let history = app.json("/qa/rms-history?model=MG-300").await;
    assert_eq!(history["total"], 3);
    assert!(
        history["items"]
            .as_array()
            .unwrap()
            .iter()
            .all(|i| i["model"] == "MG-300" && i["status"] == "rejected"),
        "{history}"
    );
    app.stop().await;
}

#[tokio::test]
async fn an_admin_fixes_a_devices_model_before_its_first_upload_and_refits_are_judged_by_it() {
    let app = spawn_app().await;
    let r = put_json(
        &app,
        "/models/MG-300/limits",
        json!({"max_rms_stage2_dps": 1e-9}),
    )
    .await;
    assert_eq!(r.status(), 200);
    let r = put_json(&app, "/devices/NEW-1/model", json!({"model": "MG-300"})).await;
    assert_eq!(r.status(), 200);
    let device: Value = r.json().await.unwrap();
    assert_eq!(device["model"], "MG-300");
    assert_eq!(device["versions"], 0);

    // The first upload cannot pick another model either.
    let r = app
        .upload_csv("NEW-1", session_csv(1), "?model=NOLIMITS")
        .await;
    problem(r, 409).await;
    let r = app.upload_csv("NEW-1", session_csv(1), "").await;
    assert_eq!(r.status(), 201);
    let first: Value = r.json().await.unwrap();
    assert_eq!(first["status"], "rejected");

    // A refit is judged by the device's model too: rejected again.
    let r = app
        .client
        .post(app.refit_url(&first))
        .json(&json!({"joins": "independent"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    assert_eq!(r.json::<Value>().await.unwrap()["status"], "rejected");

    // The body is checked like every label, in domain words.
    let r = put_json(
        &app,
        "/devices/NEW-1/model",
        json!({"model": "MG\u{202E}003"}),
    )
    .await;
    let (_, body) = problem(r, 400).await;
    assert!(detail(&body).contains("U+202E"), "{body}");
    let r = put_json(&app, "/devices/NEW-1/model", json!({"model": 300})).await;
    let (_, body) = problem(r, 422).await;
    assert!(detail(&body).contains("model"), "{body}");
    assert_eq!(app.json("/devices/NEW-1").await["model"], "MG-300");
    app.stop().await;
}

// --- Idempotency keys ---------------------------------------------------------------------------

#[tokio::test]
async fn idempotency_keys_are_scoped_to_the_caller_and_a_reused_key_with_other_bytes_is_422() {
    let app = spawn_app().await;
    let a = app.client_as(Role::Station, "station-a").await;
    let b = app.client_as(Role::Station, "station-b").await;
    let key = Some("batch-7-unit-3");

    let r = post_session(&app, &a, "D1", session_csv(1), "", key).await;
    assert_eq!(r.status(), 201);
    let first: Value = r.json().await.unwrap();

    // Same key, same bytes: the first result.
    let r = post_session(&app, &a, "D1", session_csv(1), "", key).await;
    assert_eq!(r.status(), 200);
    let again: Value = r.json().await.unwrap();
    assert_eq!(again["session_id"], first["session_id"]);
    assert_eq!(again["version"], first["version"]);
    assert_eq!(again["rms"], first["rms"]);

    // Same key, other bytes: 422 naming the key, nothing written.
    let r = post_session(&app, &a, "D1", session_csv(2), "", key).await;
    let (_, body) = problem(r, 422).await;
    assert_eq!(body["type"], "urn:gyrocal:problem:idempotency-key-reused");
    assert!(detail(&body).contains("\"batch-7-unit-3\""), "{body}");
    assert_eq!(app.version_count("D1").await, 1);
    assert_eq!(
        app.json("/devices/D1/sessions")
            .await
            .as_array()
            .unwrap()
            .len(),
        1
    );

    // Another caller's same key is another key: its upload is its own, and it is not handed
    // station A's session id or RMS.
    let r = post_session(&app, &b, "D1", session_csv(3), "", key).await;
    assert_eq!(r.status(), 201);
    let other: Value = r.json().await.unwrap();
    assert_ne!(other["session_id"], first["session_id"]);
    assert_eq!(other["version"], 2);
    // ... and its own replay finds its own session.
    let r = post_session(&app, &b, "D1", session_csv(3), "", key).await;
    assert_eq!(r.status(), 200);
    assert_eq!(
        r.json::<Value>().await.unwrap()["session_id"],
        other["session_id"]
    );

    // The same bytes for the same device are one session whoever sends them (documented: the
    // recording is the data; storing it twice would count it twice in QA).
    let r = post_session(&app, &b, "D1", session_csv(1), "", None).await;
    assert_eq!(r.status(), 200);
    assert_eq!(
        r.json::<Value>().await.unwrap()["session_id"],
        first["session_id"]
    );
    assert_eq!(app.version_count("D1").await, 2);
    app.stop().await;
}

// --- Device-token prefixes ----------------------------------------------------------------------

fn token_cli(database: &str, args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .arg("token")
        .args(args)
        .env("GYROCAL_DATABASE", database)
        .output()
        .expect("gyrocal runs")
}

#[tokio::test]
async fn device_tokens_need_a_valid_serial_prefix_or_an_explicit_any_serial() {
    let dir = tempfile::TempDir::new().unwrap();
    let database = crate::support::test_database(dir.path()).await;
    let create = |name: &str, extra: &[&str]| {
        let mut args = vec!["create", "--role", "device", "--name", name];
        args.extend_from_slice(extra);
        token_cli(&database, &args)
    };
    for (name, extra, says) in [
        ("empty", &["--serial-prefix", ""][..], "--any-serial"),
        ("dots", &["--serial-prefix", "../x"][..], "\"../x\""),
        ("dot", &["--serial-prefix", ".GYRO"][..], "'.'"),
        ("space", &["--serial-prefix", "GY RO"][..], "' '"),
        ("none", &[][..], "--any-serial"),
    ] {
        let o = create(name, extra);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{name}: {stderr}");
        assert!(stderr.contains(says), "{name}: {stderr}");
        assert!(o.stdout.is_empty(), "{name}: no token printed");
    }
    let o = token_cli(
        &database,
        &["create", "--role", "qa", "--name", "qa-1", "--any-serial"],
    );
    assert_eq!(
        o.status.code(),
        Some(2),
        "--any-serial is for device tokens"
    );
    let o = create("both", &["--serial-prefix", "G", "--any-serial"]);
    assert_eq!(o.status.code(), Some(2), "the two conflict");

    assert!(
        create("line-1", &["--serial-prefix", "GYRO-"])
            .status
            .success()
    );
    assert!(create("line-any", &["--any-serial"]).status.success());
    let list = String::from_utf8(token_cli(&database, &["list"]).stdout).unwrap();
    let rows: Vec<(&str, &str)> = list
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split('\t').collect();
            (f[1], f[3])
        })
        .collect();
    assert_eq!(rows, [("line-1", "GYRO-"), ("line-any", "-")], "{list}");
}

// --- File modes ---------------------------------------------------------------------------------

fn mode(path: &std::path::Path) -> u32 {
    std::fs::metadata(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .permissions()
        .mode()
        & 0o777
}

#[tokio::test]
async fn the_database_its_wal_the_signing_key_and_a_backup_are_created_0600() {
    let app = spawn_app().await;
    // A write, so that the WAL and its index exist.
    assert_eq!(app.upload_csv("M1", session_csv(1), "").await.status(), 201);
    assert_eq!(
        mode(&app.dir.path().join("gyrocal-signing.key")),
        0o600,
        "signing key"
    );
    if crate::support::skip_on_postgres(
        "the rest is about SQLite's files (database, WAL, backup); PostgreSQL keeps its own",
    ) {
        app.stop().await;
        return;
    }
    for file in ["gyrocal.db", "gyrocal.db-wal", "gyrocal.db-shm"] {
        assert_eq!(mode(&app.dir.path().join(file)), 0o600, "{file}");
    }
    let out = app.dir.path().join("backup.db");
    let o = Command::new(BIN)
        .args(["backup", out.to_str().unwrap(), "--database", &app.database])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(mode(&out), 0o600, "backup");
    app.stop().await;
}

#[test]
fn a_key_file_or_database_open_to_others_is_warned_about_at_start_up() {
    if crate::support::skip_on_postgres("the SQLite database file's mode; it runs on SQLite alone")
    {
        return;
    }
    let dir = tempfile::TempDir::new().unwrap();
    let db = dir.path().join("g.db");
    let key = dir.path().join("k.key");
    let database = format!("sqlite://{}", db.display());
    // Made by gyrocal (0600), then opened up as a careless copy would.
    let o = token_cli(&database, &["create", "--role", "admin", "--name", "a"]);
    assert!(o.status.success());
    gyrocal::signing::Keypair::load_or_create(&key).unwrap();
    for path in [&db, &key] {
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o644)).unwrap();
    }
    let mut child = Command::new(BIN)
        .args(["serve", "--listen", "127.0.0.1:0", "--database", &database])
        .arg("--signing-key")
        .arg(&key)
        .env("RUST_LOG", "gyrocal=info")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            let _ = tx.send(line);
        }
    });
    // Read the log up to the line that says the server serves (an event, not a delay); the
    // outer bound only catches a hang.
    let mut log = Vec::new();
    loop {
        let line = rx
            .recv_timeout(std::time::Duration::from_secs(120))
            .expect("the server logs that it serves");
        let serving = line.contains("gyrocal serving");
        log.push(line);
        if serving {
            break;
        }
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let log = log.join("\n");
    for (what, path) in [("signing key", &key), ("database", &db)] {
        assert!(
            log.lines().any(|l| l.contains("WARN")
                && l.contains(&format!("the {what} file {} is mode 0644", path.display()))),
            "{what}: {log}"
        );
    }
}

// --- The small ones -----------------------------------------------------------------------------

#[tokio::test]
async fn two_authorization_headers_are_400() {
    let app = spawn_app().await;
    let admin = app.token(Role::Admin, "admin-2", None).await;
    for second in [admin.as_str(), "gyc_not-a-token"] {
        let r = app
            .anonymous
            .get(app.api("/devices"))
            .header("authorization", format!("Bearer {admin}"))
            .header("authorization", format!("Bearer {second}"))
            .send()
            .await
            .unwrap();
        let (_, body) = problem(r, 400).await;
        assert!(detail(&body).contains("2 Authorization headers"), "{body}");
    }
    app.stop().await;
}

#[tokio::test]
async fn json_body_errors_say_what_is_expected_without_rust_type_names() {
    let app = spawn_app().await;
    let first = app.upload_created("R1", session_csv(1)).await;
    let refit = app.refit_url(&first);
    let send = |method: reqwest::Method, url: String, body: &'static str| {
        app.client
            .request(method, url)
            .header("content-type", "application/json")
            .body(body)
            .send()
    };
    let limits = app.api("/models/M/limits");
    let model = app.api("/devices/R1/model");
    for (method, url, body, says) in [
        (
            reqwest::Method::PUT,
            &limits,
            "\"x\"",
            "expected an object of acceptance limits",
        ),
        (
            reqwest::Method::PUT,
            &limits,
            "[1]",
            "expected an object of acceptance limits",
        ),
        (
            reqwest::Method::PUT,
            &limits,
            r#"{"max_rms_stage2_dps": "a"}"#,
            "at max_rms_stage2_dps: invalid type: string \"a\", expected a number",
        ),
        (
            reqwest::Method::PUT,
            &limits,
            r#"{"max_rms_stage2_dps": {}}"#,
            "invalid type: an object, expected a number",
        ),
        (
            reqwest::Method::POST,
            &refit,
            "true",
            "expected an object of fit options",
        ),
        (
            reqwest::Method::POST,
            &refit,
            r#"{"joins": 3}"#,
            "at joins: a value of the wrong type at line 1 column 11",
        ),
        (
            reqwest::Method::PUT,
            &model,
            "7",
            "expected an object with the member `model`",
        ),
        (
            reqwest::Method::PUT,
            &model,
            r#"{"model": null}"#,
            "at model: invalid type: null, expected a string",
        ),
    ] {
        let r = send(method.clone(), url.clone(), body).await.unwrap();
        let (_, doc) = problem(r, 422).await;
        let text = detail(&doc);
        assert!(text.contains(says), "{method} {url} {body}: {text}");
        for rust in [
            "struct",
            "enum ",
            "LimitsDoc",
            "FitOptions",
            "ModelDoc",
            "JoinsParam",
            "f64",
            "u64",
            "usize",
            "map",
            "sequence",
            "unit value",
        ] {
            assert!(!text.contains(rust), "{method} {url} {body}: {text}");
        }
    }
    // Not JSON at all: 400, with the place.
    let r = send(reqwest::Method::PUT, limits.clone(), "{")
        .await
        .unwrap();
    let (_, doc) = problem(r, 400).await;
    assert!(detail(&doc).contains("line 1 column 1"), "{doc}");
    // The query's JSON segmentation gets the same words.
    let r = app
        .upload_csv("R1", session_csv(2), "?segmentation=%7B%22x%22%3A5%7D")
        .await;
    let (_, doc) = problem(r, 400).await;
    let text = detail(&doc);
    assert!(
        text.contains("segmentation") && !text.contains("AxisMap"),
        "{text}"
    );
    assert!(
        !text.contains("struct") && !text.contains("sequence"),
        "{text}"
    );
    // A query number that is not one names the parameter.
    let r = app
        .upload_csv("R1", session_csv(2), "?min_samples=abc")
        .await;
    let (_, doc) = problem(r, 400).await;
    assert!(detail(&doc).contains("min_samples"), "{doc}");
    app.stop().await;
}

#[tokio::test]
async fn a_label_that_is_not_utf8_once_percent_decoded_is_400_naming_the_parameter() {
    let app = spawn_app().await;
    for (query, name) in [
        ("?station=%FF", "station"),
        ("?operator=ab%C3", "operator"),
        ("?model=%E2%80", "model"),
        ("?revision=B%80", "revision"),
    ] {
        let r = app.upload_csv("U1", session_csv(1), query).await;
        let (_, body) = problem(r, 400).await;
        assert!(
            detail(&body).starts_with(&format!("query parameter {name}:"))
                && detail(&body).contains("not UTF-8"),
            "{query}: {body}"
        );
    }
    let r = app.get("/qa/rms-history?station=%FF").await;
    problem(r, 400).await;
    // Nothing was stored: no device U1.
    assert_eq!(app.get("/devices/U1").await.status(), 404);
    // Valid UTF-8 in percent-encoding is fine and stored as sent.
    let r = app
        .upload_csv("U1", session_csv(1), "?station=M%C3%BCnchen")
        .await;
    assert_eq!(r.status(), 201);
    let sessions = app.json("/devices/U1/sessions").await;
    assert_eq!(sessions[0]["station"], "München");
    app.stop().await;
}

#[tokio::test]
async fn bidirectional_controls_are_refused_in_labels_and_token_names_and_the_spec_says_so() {
    let app = spawn_app().await;
    // RLO, PDF, the isolates LRI and PDI, the marks RLM and ALM.
    for (c, encoded) in [
        ('\u{202E}', "%E2%80%AE"),
        ('\u{202C}', "%E2%80%AC"),
        ('\u{2066}', "%E2%81%A6"),
        ('\u{2069}', "%E2%81%A9"),
        ('\u{200F}', "%E2%80%8F"),
        ('\u{061C}', "%D8%9C"),
    ] {
        for name in ["station", "operator", "model", "revision"] {
            let r = app
                .upload_csv("B1", session_csv(1), &format!("?{name}=st1{encoded}7"))
                .await;
            let (_, body) = problem(r, 400).await;
            let code = format!("U+{:04X}", c as u32);
            assert!(
                detail(&body).starts_with(name) && detail(&body).contains(&code),
                "{name} {code}: {body}"
            );
        }
        let refused = gyrocal::service::tokens::Tokens::new(&*app.repo)
            .create_for(Role::Station, &format!("station{c}1"), None)
            .await;
        assert!(refused.is_err(), "token name with U+{:04X}", c as u32);
    }
    let r = app
        .client
        .get(app.api("/qa/summary?station=a%E2%80%AEb"))
        .send()
        .await
        .unwrap();
    problem(r, 400).await;
    assert_eq!(app.get("/devices/B1").await.status(), 404);

    // Every label parameter of the spec carries the pattern the server enforces.
    let spec = serde_json::to_value(gyrocal::http::openapi()).unwrap();
    let mut seen = 0;
    for item in spec["paths"].as_object().unwrap().values() {
        for op in item.as_object().unwrap().values() {
            for p in op["parameters"].as_array().into_iter().flatten() {
                let labels = ["station", "operator", "model", "revision"];
                if labels.contains(&p["name"].as_str().unwrap_or("")) {
                    assert_eq!(
                        p["schema"]["pattern"],
                        gyrocal::http::extract::label_pattern(),
                        "{p}"
                    );
                    seen += 1;
                }
            }
        }
    }
    // Upload: 4; QA history and summary: 2 each; the limits path: 2, and its history: 1; a
    // station's control charts: 2; a model's registration: 1.
    assert_eq!(seen, 14);
    app.stop().await;
}

#[tokio::test]
async fn with_the_database_write_locked_uploads_get_503_with_retry_after_and_readyz_fails() {
    use sqlx::{ConnectOptions, Connection};
    if crate::support::skip_on_postgres(
        "SQLite's write lock; the PostgreSQL test below holds LOCK TABLE instead",
    ) {
        return;
    }
    let app = spawn_app().await;
    assert_eq!(app.get("/readyz").await.status(), 200);
    // Another process's write lock, as an operator's `sqlite3` holding a transaction would.
    let mut locker = sqlx::sqlite::SqliteConnectOptions::new()
        .filename(app.dir.path().join("gyrocal.db"))
        .connect()
        .await
        .unwrap();
    sqlx::query("BEGIN EXCLUSIVE")
        .execute(&mut locker)
        .await
        .unwrap();

    let r = app.upload_csv("L1", session_csv(1), "?station=st1").await;
    let (headers, body) = problem(r, 503).await;
    assert_eq!(body["type"], "urn:gyrocal:problem:database-busy");
    assert_eq!(
        headers.get("retry-after").and_then(|v| v.to_str().ok()),
        Some("2")
    );
    for path in ["/readyz", "/api/v1/readyz"] {
        let r = app.anonymous.get(app.url(path)).send().await.unwrap();
        let (_, body) = problem(r, 503).await;
        assert!(detail(&body).contains("cannot take a write"), "{body}");
    }
    // Reads go on (WAL): the admin's token is looked up, the device list answers.
    assert_eq!(app.get("/devices").await.status(), 200);

    sqlx::query("ROLLBACK").execute(&mut locker).await.unwrap();
    locker.close().await.unwrap();
    assert_eq!(app.get("/readyz").await.status(), 200);
    // Nothing of the refused upload was stored; sent again, it is new.
    assert_eq!(app.get("/devices/L1").await.status(), 404);
    assert_eq!(
        app.upload_csv("L1", session_csv(1), "?station=st1")
            .await
            .status(),
        201
    );
    app.stop().await;
}

/// PostgreSQL's form of the test above: another connection (an operator's `psql`, a migration
/// run by hand) holds `LOCK TABLE` on the tables an upload writes. Uploads wait at most
/// `WRITE_BUSY_TIMEOUT` (`lock_timeout`) and get 503 with `Retry-After`, /readyz fails, and
/// nothing is stored. `EXCLUSIVE` shuts out writers only, so reads go on; `ACCESS EXCLUSIVE`
/// shuts out readers too, and a read of those tables is the same retryable 503, never a 500.
#[tokio::test]
async fn on_postgres_a_table_lock_held_by_another_connection_gets_503_with_retry_after() {
    use sqlx::Connection;
    if crate::support::test_postgres().is_none() {
        eprintln!("skipped: PostgreSQL's LOCK TABLE (GYROCAL_TEST_POSTGRES is not set)");
        return;
    }
    let app = spawn_app().await;
    assert_eq!(app.get("/readyz").await.status(), 200);
    for (n, (mode, reads_go_on)) in [("EXCLUSIVE", true), ("ACCESS EXCLUSIVE", false)]
        .into_iter()
        .enumerate()
    {
        let serial = format!("PL{n}");
        let mut locker = sqlx::postgres::PgConnection::connect(&app.database)
            .await
            .unwrap();
        sqlx::query("BEGIN").execute(&mut locker).await.unwrap();
        sqlx::query(sqlx::AssertSqlSafe(format!(
            "LOCK TABLE devices, sessions, coefficient_sets IN {mode} MODE"
        )))
        .execute(&mut locker)
        .await
        .unwrap();

        let r = app
            .upload_csv(&serial, session_csv(1), "?station=st1")
            .await;
        let (headers, body) = problem(r, 503).await;
        assert_eq!(body["type"], "urn:gyrocal:problem:database-busy", "{mode}");
        assert_eq!(
            headers.get("retry-after").and_then(|v| v.to_str().ok()),
            Some("2"),
            "{mode}"
        );
        for path in ["/readyz", "/api/v1/readyz"] {
            let r = app.anonymous.get(app.url(path)).send().await.unwrap();
            let (_, body) = problem(r, 503).await;
            assert!(
                detail(&body).contains("cannot take a write"),
                "{mode}: {body}"
            );
        }
        let r = app.get("/devices").await;
        if reads_go_on {
            assert_eq!(r.status(), 200, "{mode}: reads go on");
        } else {
            let (headers, body) = problem(r, 503).await;
            assert_eq!(body["type"], "urn:gyrocal:problem:database-busy", "{mode}");
            assert!(headers.contains_key("retry-after"), "{mode}");
        }

        sqlx::query("ROLLBACK").execute(&mut locker).await.unwrap();
        locker.close().await.unwrap();
        assert_eq!(app.get("/readyz").await.status(), 200, "{mode}");
        // Nothing of the refused upload was stored; sent again, it is new.
        assert_eq!(app.get(&format!("/devices/{serial}")).await.status(), 404);
        assert_eq!(
            app.upload_csv(&serial, session_csv(1), "?station=st1")
                .await
                .status(),
            201,
            "{mode}"
        );
    }
    app.stop().await;
}

/// On PostgreSQL the writes of one device queue on its row lock. A write of the device held for
/// 4 s, twice `WRITE_BUSY_TIMEOUT` and under `DEVICE_QUEUE_TIMEOUT` (10 s), delays an upload of
/// that device but does not refuse it: it is the device's queue, as long as a write waits for
/// SQLite's one writer, not a lock held from outside. An upload of another device meanwhile is
/// not held up at all. (With 2 s for this wait, four stations uploading one device at once got
/// a 503 on a loaded CI machine.)
#[tokio::test]
async fn on_postgres_an_upload_queues_behind_a_long_write_of_the_same_device() {
    use sqlx::Connection;
    if crate::support::test_postgres().is_none() {
        eprintln!("skipped: PostgreSQL's device row lock (GYROCAL_TEST_POSTGRES is not set)");
        return;
    }
    let app = spawn_app().await;
    assert_eq!(
        app.upload_csv("QUEUE-1", session_csv(1), "").await.status(),
        201
    );
    let mut writer = sqlx::postgres::PgConnection::connect(&app.database)
        .await
        .unwrap();
    sqlx::query("BEGIN").execute(&mut writer).await.unwrap();
    sqlx::query("SELECT 1 FROM devices WHERE serial = 'QUEUE-1' FOR NO KEY UPDATE")
        .execute(&mut writer)
        .await
        .unwrap();
    let held = std::time::Duration::from_secs(4);
    let release = tokio::spawn(async move {
        tokio::time::sleep(held).await;
        sqlx::query("COMMIT").execute(&mut writer).await.unwrap();
        writer.close().await.unwrap();
    });
    let started = std::time::Instant::now();
    let queued = app.upload_csv("QUEUE-1", session_csv(2), "");
    let other = async {
        let r = app.upload_csv("QUEUE-2", session_csv(3), "").await;
        (r.status(), started.elapsed())
    };
    let (queued, (other_status, other_took)) = tokio::join!(queued, other);
    let waited = started.elapsed();
    release.await.unwrap();
    assert_eq!(queued.status(), 201, "{}", queued.text().await.unwrap());
    // It did wait for the lock: it cannot have committed before the lock was let go.
    assert!(
        waited >= held,
        "answered after {waited:?}, before the lock was let go"
    );
    assert_eq!(other_status, 201);
    assert!(
        other_took < held,
        "another device's upload waited {other_took:?}"
    );
    let versions = app.json("/devices/QUEUE-1/coefficients/versions").await;
    assert_eq!(versions.as_array().map(Vec::len), Some(2), "{versions}");
    app.stop().await;
}
