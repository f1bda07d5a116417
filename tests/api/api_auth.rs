//! Access control over HTTP: every route against every kind of caller.

use crate::support::{Served, TestApp, assert_problem, client_with, session_csv, spawn_app};
use gyrocal::auth::Role;
use reqwest::Method;
use std::collections::BTreeSet;

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Who {
    Nobody,
    BadToken,
    Revoked,
    Station,
    Device,
    DeviceOtherPrefix,
    Qa,
    Admin,
}

const EVERYONE: &[Who] = &[
    Who::Nobody,
    Who::BadToken,
    Who::Revoked,
    Who::Station,
    Who::Device,
    Who::DeviceOtherPrefix,
    Who::Qa,
    Who::Admin,
];

#[derive(Clone, Copy)]
enum Body {
    None,
    Csv(u64),
    Json(&'static str),
}

struct Case {
    method: Method,
    /// The route as in the spec (to check coverage).
    route: &'static str,
    path: String,
    body: Body,
    /// Who gets a success; the others with a token get 403, those without 401.
    allowed: &'static [Who],
}

struct World {
    app: TestApp,
    clients: Vec<(Who, reqwest::Client)>,
    /// Uploaded by the station token.
    own_session: i64,
    /// Uploaded by the admin.
    other_session: i64,
}

async fn world() -> World {
    let app = spawn_app().await;
    let station = app.token(Role::Station, "station-1", None).await;
    let device = app.token(Role::Device, "line-a", Some("DEV-A")).await;
    let device_other = app.token(Role::Device, "line-b", Some("OTHER-")).await;
    let qa = app.token(Role::Qa, "qa-1", None).await;
    // Revoked by the admin's DELETE /tokens/{name} case, after every denied attempt at it.
    app.token(Role::Station, "to-revoke", None).await;
    let revoked = app.token(Role::Admin, "old-admin", None).await;
    gyrocal::store::Repository::revoke_token(&*app.repo, "old-admin")
        .await
        .unwrap()
        .unwrap();
    let admin_client = app.client.clone();
    let r = admin_client
        .put(app.api("/models/M0/limits"))
        .json(&serde_json::json!({"max_rms_stage2_dps": 1.0}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    // The model the admin's model change below names.
    assert_eq!(app.register_model("M9").await.status(), 201);
    // DEV-A1 uploaded by the admin; DEV-A2 by the station.
    let r = app
        .upload_csv("DEV-A1", session_csv(1), "?model=M1&station=S1")
        .await;
    assert_eq!(r.status(), 201);
    let other_session = r.json::<serde_json::Value>().await.unwrap()["session_id"]
        .as_i64()
        .unwrap();
    let r = client_with(&station)
        .post(app.api("/devices/DEV-A2/sessions?model=M1"))
        .header("content-type", "text/csv")
        .body(session_csv(2))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let own_session = r.json::<serde_json::Value>().await.unwrap()["session_id"]
        .as_i64()
        .unwrap();
    let clients = vec![
        (Who::Nobody, reqwest::Client::new()),
        (
            Who::BadToken,
            client_with(&format!("gyc_{}", "0".repeat(64))),
        ),
        (Who::Revoked, client_with(&revoked)),
        (Who::Station, client_with(&station)),
        (Who::Device, client_with(&device)),
        (Who::DeviceOtherPrefix, client_with(&device_other)),
        (Who::Qa, client_with(&qa)),
        (Who::Admin, admin_client),
    ];
    World {
        app,
        clients,
        own_session,
        other_session,
    }
}

fn cases(w: &World) -> Vec<Case> {
    use Who::*;
    let own = w.own_session;
    let other = w.other_session;
    let c = |method: Method, route: &'static str, path: String, body: Body, allowed| Case {
        method,
        route,
        path,
        body,
        allowed,
    };
    const READERS: &[Who] = &[Qa, Admin];
    vec![
        c(
            Method::GET,
            "/api/v1/healthz",
            "/api/v1/healthz".into(),
            Body::None,
            EVERYONE,
        ),
        c(
            Method::GET,
            "/api/v1/readyz",
            "/api/v1/readyz".into(),
            Body::None,
            EVERYONE,
        ),
        c(Method::GET, "", "/healthz".into(), Body::None, EVERYONE),
        c(Method::GET, "", "/readyz".into(), Body::None, EVERYONE),
        c(
            Method::GET,
            "",
            "/api/v1/openapi.json".into(),
            Body::None,
            EVERYONE,
        ),
        c(Method::GET, "", "/docs/".into(), Body::None, EVERYONE),
        c(Method::GET, "", "/metrics".into(), Body::None, EVERYONE),
        c(
            Method::GET,
            "/api/v1/signing-key",
            "/api/v1/signing-key".into(),
            Body::None,
            EVERYONE,
        ),
        c(
            Method::GET,
            "/api/v1/devices",
            "/api/v1/devices".into(),
            Body::None,
            READERS,
        ),
        c(
            Method::GET,
            "/api/v1/devices/{serial}",
            "/api/v1/devices/DEV-A1".into(),
            Body::None,
            READERS,
        ),
        c(
            Method::GET,
            "/api/v1/devices/{serial}/audit",
            "/api/v1/devices/DEV-A1/audit".into(),
            Body::None,
            READERS,
        ),
        c(
            Method::POST,
            "/api/v1/devices/{serial}/sessions",
            "/api/v1/devices/DEV-A3/sessions?model=M1".into(),
            Body::Csv(100),
            &[Station, Admin],
        ),
        c(
            Method::GET,
            "/api/v1/devices/{serial}/sessions",
            "/api/v1/devices/DEV-A1/sessions".into(),
            Body::None,
            READERS,
        ),
        c(
            Method::GET,
            "/api/v1/sessions/{id}",
            format!("/api/v1/sessions/{own}"),
            Body::None,
            &[Station, Qa, Admin],
        ),
        c(
            Method::GET,
            "",
            format!("/api/v1/sessions/{other}"),
            Body::None,
            READERS,
        ),
        c(
            Method::GET,
            "/api/v1/sessions/{id}/raw",
            format!("/api/v1/sessions/{own}/raw"),
            Body::None,
            &[Station, Qa, Admin],
        ),
        c(
            Method::GET,
            "",
            format!("/api/v1/sessions/{other}/raw"),
            Body::None,
            READERS,
        ),
        c(
            Method::POST,
            "/api/v1/sessions/{id}/fit",
            format!("/api/v1/sessions/{own}/fit"),
            Body::Json("{}"),
            &[Admin],
        ),
        c(
            Method::GET,
            "/api/v1/devices/{serial}/coefficients",
            "/api/v1/devices/DEV-A1/coefficients".into(),
            Body::None,
            &[Device, Qa, Admin],
        ),
        c(
            Method::GET,
            "/api/v1/devices/{serial}/coefficients/versions",
            "/api/v1/devices/DEV-A1/coefficients/versions".into(),
            Body::None,
            READERS,
        ),
        c(
            Method::GET,
            "/api/v1/devices/{serial}/coefficients/versions/{version}",
            "/api/v1/devices/DEV-A1/coefficients/versions/1".into(),
            Body::None,
            READERS,
        ),
        c(
            Method::POST,
            "/api/v1/devices/{serial}/coefficients/versions/{version}/activate",
            "/api/v1/devices/DEV-A1/coefficients/versions/1/activate".into(),
            Body::None,
            &[Admin],
        ),
        c(
            Method::GET,
            "/api/v1/qa/rms-history",
            "/api/v1/qa/rms-history".into(),
            Body::None,
            READERS,
        ),
        c(
            Method::GET,
            "/api/v1/qa/summary",
            "/api/v1/qa/summary".into(),
            Body::None,
            READERS,
        ),
        c(
            Method::GET,
            "/api/v1/qa/stations/{station}/control",
            "/api/v1/qa/stations/S1/control".into(),
            Body::None,
            READERS,
        ),
        c(
            Method::GET,
            "/api/v1/models/{model}/limits",
            "/api/v1/models/M0/limits".into(),
            Body::None,
            READERS,
        ),
        c(
            Method::GET,
            "/api/v1/models/{model}/limits/history",
            "/api/v1/models/M0/limits/history".into(),
            Body::None,
            READERS,
        ),
        c(
            Method::PUT,
            "/api/v1/models/{model}/limits",
            "/api/v1/models/M0/limits".into(),
            Body::Json(r#"{"max_rms_stage2_dps": 5.0}"#),
            &[Admin],
        ),
        c(
            Method::GET,
            "/api/v1/models",
            "/api/v1/models".into(),
            Body::None,
            READERS,
        ),
        c(
            Method::PUT,
            "/api/v1/models/{model}",
            "/api/v1/models/M7".into(),
            Body::None,
            &[Admin],
        ),
        c(
            Method::PUT,
            "/api/v1/devices/{serial}/model",
            "/api/v1/devices/DEV-A9/model".into(),
            Body::Json(r#"{"model": "M9"}"#),
            &[Admin],
        ),
        c(
            Method::GET,
            "/api/v1/tokens",
            "/api/v1/tokens".into(),
            Body::None,
            &[Admin],
        ),
        c(
            Method::POST,
            "/api/v1/tokens",
            "/api/v1/tokens".into(),
            Body::Json(r#"{"role": "admin", "name": "made-in-the-matrix"}"#),
            &[Admin],
        ),
        c(
            Method::DELETE,
            "/api/v1/tokens/{name}",
            "/api/v1/tokens/to-revoke".into(),
            Body::None,
            &[Admin],
        ),
    ]
}

async fn send(app: &TestApp, client: &reqwest::Client, case: &Case, who: Who) -> reqwest::Response {
    let mut req = client.request(case.method.clone(), app.url(&case.path));
    match case.body {
        Body::None => {}
        // Each caller uploads other bytes, so an allowed upload is a new one.
        Body::Csv(seed) => {
            req = req
                .header("content-type", "text/csv")
                .body(session_csv(seed + who as u64))
        }
        Body::Json(text) => req = req.header("content-type", "application/json").body(text),
    }
    req.send().await.unwrap()
}

/// Everything a request could change, as the admin sees it.
async fn snapshot(app: &TestApp) -> Vec<serde_json::Value> {
    let mut out = vec![
        app.json("/devices").await,
        app.json("/models/M0/limits").await,
        app.json("/models").await,
        app.json("/tokens").await,
    ];
    for serial in ["DEV-A1", "DEV-A2"] {
        out.push(app.json(&format!("/devices/{serial}/audit")).await);
        out.push(
            app.json(&format!("/devices/{serial}/coefficients/versions"))
                .await,
        );
    }
    out
}

#[tokio::test]
async fn every_role_against_every_route_gets_success_401_or_403_and_denied_requests_change_nothing()
{
    let w = world().await;
    let cases = cases(&w);
    let before = snapshot(&w.app).await;
    // First every denied request, then check nothing changed, then the allowed ones.
    for case in &cases {
        for (who, client) in &w.clients {
            if case.allowed.contains(who) {
                continue;
            }
            let r = send(&w.app, client, case, *who).await;
            let status = r.status().as_u16();
            let headers = r.headers().clone();
            let body: serde_json::Value = r.json().await.unwrap();
            let expected = match who {
                Who::Nobody | Who::BadToken | Who::Revoked => 401,
                _ => 403,
            };
            assert_eq!(
                status, expected,
                "{who:?} {} {}: {body}",
                case.method, case.path
            );
            assert_problem(expected, &headers, &body);
            if expected == 401 {
                assert!(headers.contains_key("www-authenticate"));
            }
        }
    }
    assert_eq!(
        snapshot(&w.app).await,
        before,
        "denied requests changed nothing"
    );
    for case in &cases {
        for (who, client) in &w.clients {
            if !case.allowed.contains(who) {
                continue;
            }
            let r = send(&w.app, client, case, *who).await;
            assert!(
                r.status().is_success(),
                "{who:?} {} {}: {} {}",
                case.method,
                case.path,
                r.status(),
                r.text().await.unwrap_or_default()
            );
        }
    }
    w.app.stop().await;
}

#[tokio::test]
async fn the_role_matrix_covers_every_operation_of_the_spec() {
    let w = world().await;
    let covered: BTreeSet<(String, String)> = cases(&w)
        .iter()
        .filter(|c| !c.route.is_empty())
        .map(|c| (c.method.as_str().to_lowercase(), c.route.to_string()))
        .collect();
    let spec = serde_json::to_value(gyrocal::http::openapi()).unwrap();
    for (path, item) in spec["paths"].as_object().unwrap() {
        for method in item.as_object().unwrap().keys() {
            assert!(
                covered.contains(&(method.clone(), path.clone())),
                "{method} {path} is not in the role matrix"
            );
        }
    }
    w.app.stop().await;
}

#[tokio::test]
async fn the_spec_declares_bearer_security_and_the_role_of_every_protected_operation() {
    let spec = serde_json::to_value(gyrocal::http::openapi()).unwrap();
    assert_eq!(
        spec["components"]["securitySchemes"]["bearer"]["scheme"],
        "bearer"
    );
    for (path, item) in spec["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            let public = path.ends_with("/healthz")
                || path.ends_with("/readyz")
                || path == "/api/v1/signing-key";
            let description = op["description"].as_str().unwrap_or("");
            if public {
                assert!(op.get("security").is_none(), "{method} {path}");
                continue;
            }
            assert_eq!(
                op["security"],
                serde_json::json!([{"bearer": []}]),
                "{method} {path}"
            );
            assert!(
                description.contains("Role: "),
                "{method} {path}: {description}"
            );
            assert!(op["responses"]["401"].is_object() && op["responses"]["403"].is_object());
        }
    }
    let upload = &spec["paths"]["/api/v1/devices/{serial}/sessions"]["post"];
    assert!(
        upload["description"]
            .as_str()
            .unwrap()
            .contains("Role: station or admin."),
        "{upload}"
    );
}

/// A fresh `gyrocal serve` over a new database, with no token in it (its start-up warning says
/// so): 401 for everything protected, until `gyrocal token create` in another process makes one.
#[tokio::test]
async fn a_fresh_server_answers_401_until_a_token_exists() {
    let dir = tempfile::TempDir::new().unwrap();
    let database = crate::support::test_database(dir.path()).await;
    let server = Served::start_in(dir.path(), &database, &[]).await;
    server
        .wait_for_log(|v| {
            v["level"] == "WARN"
                && v["message"]
                    .as_str()
                    .is_some_and(|m| m.starts_with("no API tokens exist"))
        })
        .await;
    let anonymous = reqwest::Client::new();
    let made_up = client_with(&format!("gyc_{}", "0".repeat(64)));
    for client in [&anonymous, &made_up] {
        for path in ["/devices", "/qa/summary", "/devices/X/coefficients"] {
            let r = client.get(server.api(path)).send().await.unwrap();
            let headers = r.headers().clone();
            let status = r.status().as_u16();
            let body: serde_json::Value = r.json().await.unwrap();
            assert_eq!(status, 401, "{path}: {body}");
            assert_problem(401, &headers, &body);
            assert!(headers.contains_key("www-authenticate"), "{path}");
        }
    }
    // Public routes answer without one.
    let r = anonymous.get(server.url("/readyz")).send().await.unwrap();
    assert_eq!(r.status(), 200);

    let token = crate::support::create_token_cli(&database, "qa", "first-qa");
    let qa = client_with(&token);
    let r = qa.get(server.api("/devices")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(
        r.json::<serde_json::Value>().await.unwrap(),
        serde_json::json!([])
    );
    let r = anonymous.get(server.api("/devices")).send().await.unwrap();
    assert_eq!(r.status(), 401, "still 401 without the token");
}

/// `gyrocal token revoke` in another process, against a running server: the token stops working
/// within `TOKEN_CACHE_TTL` (docs/operations.md, "Revocation takes up to 2 seconds").
///
/// No deadline that load could break: the server caches a lookup when it makes it, and every
/// lookup made before the revoke committed was made before the CLI exited, so it has expired for
/// any request that starts more than the TTL after that exit, however slowly anything runs. A
/// 200 to such a request is a revoked token outliving the documented window; otherwise the test
/// waits for the 401, bounded only against a hang.
#[tokio::test]
async fn a_token_revoked_through_the_cli_stops_working_within_the_cache_time() {
    let dir = tempfile::TempDir::new().unwrap();
    let database = crate::support::test_database(dir.path()).await;
    let token = crate::support::create_token_cli(&database, "qa", "qa-temp");
    let server = Served::start_in(dir.path(), &database, &[]).await;
    let qa = client_with(&token);
    // Accepted, and so cached.
    let r = qa.get(server.api("/devices")).send().await.unwrap();
    assert_eq!(r.status(), 200);

    let revoke = crate::support::token_cli(&database, &["revoke", "qa-temp"]);
    let revoked_by = std::time::Instant::now();
    assert!(
        revoke.status.success(),
        "{}",
        String::from_utf8_lossy(&revoke.stderr)
    );
    let window = gyrocal::http::auth::TOKEN_CACHE_TTL;
    let mut accepted_after_revoke = 0;
    loop {
        let started = std::time::Instant::now();
        let status = qa
            .get(server.api("/devices"))
            .send()
            .await
            .unwrap()
            .status();
        if status == 401 {
            break;
        }
        assert_eq!(status, 200);
        accepted_after_revoke += 1;
        assert!(
            started.duration_since(revoked_by) <= window,
            "a request started {:?} after the revoke was still accepted (window {window:?})",
            started.duration_since(revoked_by)
        );
        // Paces the polling only; the assertion is on the answers.
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    eprintln!("accepted {accepted_after_revoke} times after the revoke, then 401");
    // And it stays revoked.
    let r = qa.get(server.api("/devices")).send().await.unwrap();
    assert_eq!(r.status(), 401);
}
