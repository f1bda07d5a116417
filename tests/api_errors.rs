//! Bad requests get the right status and an RFC 9457 problem document, and write nothing.

mod support;

use support::{TestApp, assert_problem, session_csv, spawn_app, spawn_app_in};

async fn problem(r: reqwest::Response) -> (u16, reqwest::header::HeaderMap, serde_json::Value) {
    let status = r.status().as_u16();
    let headers = r.headers().clone();
    let body = r.json().await.expect("problem body is JSON");
    (status, headers, body)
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
        assert!(
            body["detail"].as_str().unwrap().contains("text/csv"),
            "{body}"
        );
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
    assert_eq!(r.status(), 415);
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
    let (status, headers, problem_body) = problem(app.upload_csv("D1", body, "").await).await;
    assert_eq!(status, 413);
    assert_problem(413, &headers, &problem_body);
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
    for query in [
        "?min_samples=abc",
        "?joins=zigzag",
        "?linear_range_dps=-1",
        "?segmentation=%7Bnot-json",
        "?max_segments=0",
    ] {
        let (status, headers, body) =
            problem(app.upload_csv("D1", session_csv(1), query).await).await;
        assert_eq!(status, 400, "{query}: {body}");
        assert_problem(400, &headers, &body);
    }
    assert_nothing_written(&app).await;
    app.stop().await;
}

#[tokio::test]
async fn unknown_devices_sessions_versions_and_routes_are_404_problems() {
    let app = spawn_app().await;
    for path in [
        "/api/v1/devices/NOPE",
        "/api/v1/devices/NOPE/coefficients",
        "/api/v1/devices/NOPE/coefficients/versions",
        "/api/v1/devices/NOPE/coefficients/versions/1",
        "/api/v1/devices/NOPE/sessions",
        "/api/v1/sessions/42",
        "/api/v1/sessions/42/raw",
        "/api/v1/nothing-here",
    ] {
        let (status, headers, body) =
            problem(app.client.get(app.url(path)).send().await.unwrap()).await;
        assert_eq!(status, 404, "{path}");
        assert_problem(404, &headers, &body);
        assert_eq!(body["instance"], path);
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
    let (status, headers, body) = problem(app.get("/sessions/not-a-number").await).await;
    assert_eq!(status, 400);
    assert_problem(400, &headers, &body);
    app.stop().await;
}

#[tokio::test]
async fn refit_body_rejections_are_problems() {
    let app = spawn_app().await;
    let up = app.upload_created("D1", session_csv(1)).await;
    let url = app.refit_url(&up);
    let cases: [(Option<&str>, &str, u16); 4] = [
        (Some("application/json"), "{not json", 400),
        (Some("application/json"), "{\"unknown_option\": 1}", 422),
        (
            Some("application/json"),
            "{\"segmentation\": \"sideways\"}",
            422,
        ),
        (None, "{}", 415),
    ];
    for (content_type, body, expected) in cases {
        let mut req = app.client.post(&url).body(body);
        if let Some(ct) = content_type {
            req = req.header("content-type", ct);
        }
        let (status, headers, problem_body) = problem(req.send().await.unwrap()).await;
        assert_eq!(status, expected, "{body}: {problem_body}");
        assert_problem(expected, &headers, &problem_body);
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
    let (status, headers, body) = problem(post("{\"min_samples\": 10000000}").await.unwrap()).await;
    assert_eq!(status, 422, "{body}");
    assert_problem(422, &headers, &body);
    assert_eq!(
        body["type"], "urn:gyrocal:problem:unfittable-session",
        "{body}"
    );
    app.stop().await;
}

#[tokio::test]
async fn health_and_readiness_answer() {
    let app = spawn_app().await;
    for path in ["/healthz", "/readyz", "/api/v1/healthz", "/api/v1/readyz"] {
        let r = app.client.get(app.url(path)).send().await.unwrap();
        assert_eq!(r.status(), 200, "{path}");
    }
    app.stop().await;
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
    let (station, _) =
        gyrocal::cli::token::create_token(&*app.repo, gyrocal::auth::Role::Station, "st", None)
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
