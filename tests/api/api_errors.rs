//! Bad requests get the right status and an RFC 9457 problem document, and write nothing.

use crate::support::{TestApp, assert_problem, session_csv, spawn_app, spawn_app_in};

async fn problem(r: reqwest::Response) -> (u16, reqwest::header::HeaderMap, serde_json::Value) {
    let status = r.status().as_u16();
    let headers = r.headers().clone();
    let body = r.json().await.expect("problem body is JSON");
    (status, headers, body)
}

/// The problem's `detail` names what is wrong: it contains every one of `needles`.
fn assert_detail(body: &serde_json::Value, needles: &[&str]) {
    let detail = body["detail"].as_str().expect("a detail");
    for needle in needles {
        assert!(detail.contains(needle), "{needle:?} not in {detail:?}");
    }
}

async fn assert_nothing_written(app: &TestApp) {
    assert_eq!(app.json("/devices").await, serde_json::json!([]));
    assert_eq!(app.json("/qa/rms-history").await["total"], 0);
}

#[tokio::test]
async fn an_empty_body_is_400_and_writes_nothing() {
    let app = spawn_app().await;
    let (status, headers, body) = problem(app.upload_csv("D1", Vec::new(), "").await).await;
    assert_eq!(status, 400);
    assert_problem(400, &headers, &body);
    assert!(body["detail"].as_str().unwrap().contains("empty"), "{body}");
    assert_eq!(body["instance"], "/api/v1/devices/D1/sessions");
    assert_nothing_written(&app).await;
    app.stop().await;
}

#[tokio::test]
async fn a_wrong_or_missing_content_type_is_415_and_writes_nothing() {
    let app = spawn_app().await;
    for content_type in [Some("application/xml"), None] {
        let mut req = app
            .client
            .post(app.api("/devices/D1/sessions"))
            .body(session_csv(1));
        if let Some(ct) = content_type {
            req = req.header("content-type", ct);
        }
        let (status, headers, body) = problem(req.send().await.unwrap()).await;
        assert_eq!(status, 415, "{content_type:?}");
        assert_problem(415, &headers, &body);
        assert_detail(&body, &["text/csv", "application/json"]);
        if let Some(ct) = content_type {
            assert_detail(&body, &[ct]);
        }
    }
    let r = app
        .client
        .post(app.api("/devices/D1/sessions"))
        .header("content-type", "text/csv")
        .header("content-encoding", "br")
        .body(session_csv(1))
        .send()
        .await
        .unwrap();
    let (status, headers, body) = problem(r).await;
    assert_eq!(status, 415);
    assert_problem(415, &headers, &body);
    assert_detail(&body, &["br"]);
    assert_nothing_written(&app).await;
    app.stop().await;
}

#[tokio::test]
async fn a_csv_error_is_400_naming_line_and_column_and_writes_nothing() {
    let app = spawn_app().await;
    let csv = String::from_utf8(session_csv(1)).unwrap();
    let mut lines: Vec<String> = csv.lines().map(str::to_string).collect();
    // Line 17 (1-based, the header is line 1), column 3 is gx.
    let mut fields: Vec<String> = lines[16].split(',').map(str::to_string).collect();
    fields[2] = "12.3.4".into();
    lines[16] = fields.join(",");
    let bad = lines.join("\n") + "\n";
    let (status, headers, body) = problem(app.upload_csv("D1", bad.into_bytes(), "").await).await;
    assert_eq!(status, 400);
    assert_problem(400, &headers, &body);
    let detail = body["detail"].as_str().unwrap();
    assert!(detail.contains("line 17, column 3"), "{detail}");
    assert!(detail.contains("12.3.4"), "{detail}");
    assert_nothing_written(&app).await;
    app.stop().await;
}

#[tokio::test]
async fn a_body_over_the_limit_is_413_and_writes_nothing() {
    let app = spawn_app_in(tempfile::TempDir::new().unwrap(), 64 * 1024).await;
    let body = session_csv(1);
    assert!(body.len() > 64 * 1024);
    let length = body.len().to_string();
    let (status, headers, problem_body) = problem(app.upload_csv("D1", body, "").await).await;
    assert_eq!(status, 413);
    assert_problem(413, &headers, &problem_body);
    // Both sizes: the body's and the limit's.
    assert_detail(&problem_body, &[&format!("{length} bytes"), "65536 bytes"]);
    assert_nothing_written(&app).await;
    app.stop().await;
}

#[tokio::test]
async fn a_session_that_parses_but_cannot_be_fitted_is_422_with_the_engines_message() {
    let app = spawn_app().await;
    // Rates are 10 deg/s apart: within 5 deg/s only the zero-rate step is left for stage 1.
    let (status, headers, body) = problem(
        app.upload_csv("D1", session_csv(1), "?linear_range_dps=5")
            .await,
    )
    .await;
    assert_eq!(status, 422, "{body}");
    assert_problem(422, &headers, &body);
    assert_eq!(body["type"], "urn:gyrocal:problem:unfittable-session");
    // The engine's own message: which axis, the range, how many rates it has and needs.
    assert_detail(
        &body,
        &[
            "axis x",
            "1 distinct rates",
            "linear range of 5 deg/s",
            "at least 3",
        ],
    );
    assert_nothing_written(&app).await;
    app.stop().await;
}

#[tokio::test]
async fn invalid_serials_and_parameters_are_400_naming_the_rule() {
    let app = spawn_app().await;
    let long = "A".repeat(65);
    for (serial, needle) in [
        ("bad%20serial", "only A-Z"),
        (long.as_str(), "at most 64"),
        (".hidden", "start with"),
    ] {
        let (status, headers, body) =
            problem(app.upload_csv(serial, session_csv(1), "").await).await;
        assert_eq!(status, 400, "{serial}");
        assert_problem(400, &headers, &body);
        assert!(
            body["detail"].as_str().unwrap().contains(needle),
            "{serial}: {body}"
        );
    }
    // Each names the parameter and what is wrong with it.
    for (query, needles) in [
        ("?min_samples=abc", &["min_samples", "invalid digit"][..]),
        ("?joins=zigzag", &["joins", "zigzag", "continuous"][..]),
        (
            "?linear_range_dps=-1",
            &["linear_range_dps", "0.001 to 100000"][..],
        ),
        (
            "?segmentation=%7Bnot-json",
            &["segmentation", "line 1 column 2"][..],
        ),
        ("?max_segments=0", &["max_segments", "from 1 to 64"][..]),
        // A step's noise is estimated from its own samples: one sample has none.
        ("?min_samples=1", &["min_samples", "from 2 to 10000000"][..]),
    ] {
        let (status, headers, body) =
            problem(app.upload_csv("D1", session_csv(1), query).await).await;
        assert_eq!(status, 400, "{query}: {body}");
        assert_problem(400, &headers, &body);
        assert_detail(&body, needles);
    }
    assert_nothing_written(&app).await;
    app.stop().await;
}

#[tokio::test]
async fn unknown_devices_sessions_versions_and_routes_are_404_problems() {
    let app = spawn_app().await;
    for (path, needles) in [
        ("/api/v1/devices/NOPE", &["\"NOPE\""][..]),
        ("/api/v1/devices/NOPE/coefficients", &["\"NOPE\""][..]),
        (
            "/api/v1/devices/NOPE/coefficients/versions",
            &["\"NOPE\""][..],
        ),
        (
            "/api/v1/devices/NOPE/coefficients/versions/1",
            &["\"NOPE\"", "version 1"][..],
        ),
        ("/api/v1/devices/NOPE/sessions", &["\"NOPE\""][..]),
        ("/api/v1/sessions/42", &["session with id 42"][..]),
        ("/api/v1/sessions/42/raw", &["session with id 42"][..]),
        ("/api/v1/nothing-here", &["GET /api/v1/nothing-here"][..]),
    ] {
        let (status, headers, body) =
            problem(app.client.get(app.url(path)).send().await.unwrap()).await;
        assert_eq!(status, 404, "{path}");
        assert_problem(404, &headers, &body);
        assert_eq!(body["instance"], path);
        assert_detail(&body, needles);
    }
    let (status, headers, body) = problem(
        app.client
            .post(app.api("/devices/NOPE/coefficients/versions/1/activate"))
            .send()
            .await
            .unwrap(),
    )
    .await;
    assert_eq!(status, 404);
    assert_problem(404, &headers, &body);
    app.stop().await;
}

#[tokio::test]
async fn a_wrong_method_is_a_405_problem_and_a_bad_path_parameter_a_400_problem() {
    let app = spawn_app().await;
    let (status, headers, body) =
        problem(app.client.delete(app.api("/devices")).send().await.unwrap()).await;
    assert_eq!(status, 405);
    assert_problem(405, &headers, &body);
    assert_detail(&body, &["DELETE", "/api/v1/devices"]);
    let (status, headers, body) = problem(app.get("/sessions/not-a-number").await).await;
    assert_eq!(status, 400);
    assert_problem(400, &headers, &body);
    // In the API's words: the parameter and what it must be, no Rust type name.
    assert_detail(&body, &["`id`", "`not-a-number`", "an integer"]);
    let detail = body["detail"].as_str().unwrap();
    assert!(!detail.contains("i64"), "{detail}");
    app.stop().await;
}

#[tokio::test]
async fn refit_body_rejections_are_problems() {
    let app = spawn_app().await;
    let up = app.upload_created("D1", session_csv(1)).await;
    let url = app.refit_url(&up);
    let cases: [(Option<&str>, &str, u16, &[&str]); 4] = [
        (
            Some("application/json"),
            "{not json",
            400,
            &["line 1 column 2"],
        ),
        (
            Some("application/json"),
            "{\"unknown_option\": 1}",
            422,
            &["unknown field `unknown_option`"],
        ),
        (
            Some("application/json"),
            "{\"segmentation\": \"sideways\"}",
            422,
            &["segmentation", "sideways"],
        ),
        (None, "{}", 415, &["application/json"]),
    ];
    for (content_type, body, expected, needles) in cases {
        let mut req = app.client.post(&url).body(body);
        if let Some(ct) = content_type {
            req = req.header("content-type", ct);
        }
        let (status, headers, problem_body) = problem(req.send().await.unwrap()).await;
        assert_eq!(status, expected, "{body}: {problem_body}");
        assert_problem(expected, &headers, &problem_body);
        assert_detail(&problem_body, needles);
    }
    // Nothing but the first version was written.
    assert_eq!(app.version_count("D1").await, 1);
    app.stop().await;
}

/// What schemathesis found: the spec's integer options include `3.0`, and a refit that the
/// stored session cannot meet is 422 (cannot be fitted with these options), not 400.
#[tokio::test]
async fn refit_options_are_read_as_the_spec_states() {
    let app = spawn_app().await;
    let up = app.upload_created("D1", session_csv(1)).await;
    let url = app.refit_url(&up);
    let post = |body: &'static str| {
        app.client
            .post(&url)
            .header("content-type", "application/json")
            .body(body)
            .send()
    };
    let r = post("{\"min_samples\": 100.0, \"min_steps_per_segment\": 3.0, \"max_segments\": 4.0}")
        .await
        .unwrap();
    assert_eq!(r.status(), 201, "{}", r.text().await.unwrap());
    let (status, headers, body) = problem(post("{\"min_samples\": 2.5}").await.unwrap()).await;
    assert_eq!(status, 422, "{body}");
    assert_problem(422, &headers, &body);
    assert_eq!(body["type"], "urn:gyrocal:problem:invalid-body", "{body}");
    assert_detail(&body, &["min_samples", "2.5", "integer"]);
    let (status, headers, body) = problem(post("{\"min_samples\": 10000000}").await.unwrap()).await;
    assert_eq!(status, 422, "{body}");
    assert_problem(422, &headers, &body);
    assert_eq!(
        body["type"], "urn:gyrocal:problem:unfittable-session",
        "{body}"
    );
    // The engine names the first step short of samples, where it is, and both counts.
    assert_detail(
        &body,
        &[
            "axis x, rate -300 deg/s",
            "line 2",
            "100 sample(s)",
            "at least 10000000",
        ],
    );
    app.stop().await;
}

#[tokio::test]
async fn health_and_readiness_answer_ok_as_json() {
    let app = spawn_app().await;
    for path in ["/healthz", "/readyz", "/api/v1/healthz", "/api/v1/readyz"] {
        let r = app.anonymous.get(app.url(path)).send().await.unwrap();
        assert_eq!(r.status(), 200, "{path}");
        assert_eq!(r.headers()["content-type"], "application/json", "{path}");
        let body: serde_json::Value = r.json().await.unwrap();
        assert_eq!(body, serde_json::json!({"status": "ok"}), "{path}");
    }
    app.stop().await;
}

/// The database file taken away under a running server (moved, a directory in its place): a
/// new connection cannot open it, and requests that need one fail with 500, so readiness must
/// say 503. `SELECT 1` on an idle pooled connection never touches the file, so `ping` also
/// compares the file at the path with the one it opened (`store::sqlite`).
#[tokio::test]
async fn readiness_fails_when_the_database_file_is_gone() {
    if crate::support::skip_on_postgres("the SQLite database file moved away under the server") {
        return;
    }
    let app = spawn_app().await;
    app.upload_created("D1", session_csv(1)).await;
    let moved = app.dir.path().join("moved");
    std::fs::create_dir(&moved).unwrap();
    for name in ["gyrocal.db", "gyrocal.db-wal", "gyrocal.db-shm"] {
        let from = app.dir.path().join(name);
        if from.exists() {
            std::fs::rename(&from, moved.join(name)).unwrap();
        }
    }
    std::fs::create_dir(app.dir.path().join("gyrocal.db")).unwrap();
    // Readiness may notice at its next check of the database: wait for it, bounded against a
    // hang only.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let (status, headers, body) = loop {
        let r = app.anonymous.get(app.url("/readyz")).send().await.unwrap();
        if r.status() != 200 || std::time::Instant::now() > deadline {
            break problem(r).await;
        }
        // Paces the probe; the assertion is on its answer.
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    };
    assert_eq!(status, 503, "{body}");
    assert_problem(503, &headers, &body);
    assert_detail(&body, &["database"]);
}

#[tokio::test]
async fn uploads_refused_before_their_body_is_read_leave_the_connection_usable() {
    let app = spawn_app().await;
    // One pooled connection: every request reuses it, so a connection the server closed after
    // refusing an unread body would fail the next request with a broken pipe or a reset.
    let client = reqwest::Client::builder()
        .pool_max_idle_per_host(1)
        .build()
        .unwrap();
    let (station, _) = gyrocal::service::tokens::Tokens::new(&*app.repo)
        .create_for(gyrocal::auth::Role::Station, "st", None)
        .await
        .unwrap();
    let body = session_csv(1);
    for round in 0..10 {
        for (query, token, status) in [
            ("?joins=zigzag", Some(station.as_str()), 400),
            ("", None, 401),
            ("", Some("gyc_not-a-token"), 401),
        ] {
            let mut request = client
                .post(app.api(&format!("/devices/D1/sessions{query}")))
                .header("content-type", "text/csv")
                .body(body.clone());
            if let Some(token) = token {
                request = request.bearer_auth(token);
            }
            let response = request
                .send()
                .await
                .unwrap_or_else(|e| panic!("round {round}, {query:?}: {e:?}"));
            assert_eq!(response.status(), status, "round {round}, {query:?}");
        }
        let health = client.get(app.url("/healthz")).send().await.unwrap();
        assert_eq!(health.status(), 200);
    }
    assert_nothing_written(&app).await;
    app.stop().await;
}
