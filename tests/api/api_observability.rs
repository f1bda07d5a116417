//! Request ids and Prometheus metrics.

use crate::support::{
    Served, client_with, create_token_cli, session_csv, spawn_app, test_database,
};

#[tokio::test]
async fn every_response_carries_a_request_id_and_a_callers_id_is_kept() {
    let app = spawn_app().await;
    let r = app.client.get(app.url("/healthz")).send().await.unwrap();
    let generated = r.headers()["x-request-id"].to_str().unwrap().to_string();
    assert_eq!(generated.len(), 36, "a UUID: {generated}");
    let r = app
        .client
        .get(app.api("/devices/NOPE/coefficients"))
        .header("x-request-id", "trace-me-42")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 404);
    assert_eq!(
        r.headers()["x-request-id"],
        "trace-me-42",
        "problem responses too"
    );
    let r = app.client.get(app.url("/healthz")).send().await.unwrap();
    assert_ne!(r.headers()["x-request-id"], generated.as_str());
    // An unusable id (too long, or with spaces) is replaced by a new one.
    for bad in ["x".repeat(129), "two words".to_string()] {
        let r = app
            .client
            .get(app.url("/healthz"))
            .header("x-request-id", bad.as_str())
            .send()
            .await
            .unwrap();
        let id = r.headers()["x-request-id"].to_str().unwrap();
        assert!(id != bad && id.len() == 36, "{id}");
    }
    app.stop().await;
}

fn sample(metrics: &str, name: &str, labels: &[&str]) -> Option<f64> {
    metrics
        .lines()
        .filter(|l| !l.starts_with('#'))
        .find(|l| l.starts_with(name) && labels.iter().all(|lab| l.contains(lab)))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
}

/// The counts are this test's alone: metrics are global to a process, and all the integration
/// tests share one, so this one reads them from a server process of its own.
#[tokio::test]
async fn metrics_count_requests_by_route_template_uploads_and_fits() {
    let dir = tempfile::tempdir().unwrap();
    let database = test_database(dir.path()).await;
    let admin = client_with(&create_token_cli(&database, "admin", "met-admin"));
    let app = Served::start_in(dir.path(), &database, &[]).await;
    let r = admin
        .post(app.api("/devices/MET-1/sessions"))
        .header("content-type", "text/csv")
        .body(session_csv(1))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    for _ in 0..2 {
        let r = admin
            .get(app.api("/devices/MET-1/coefficients"))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
    }
    // Refused before the handler: still counted under its route, not as unmatched.
    let r = reqwest::Client::new()
        .get(app.url("/api/v1/devices/MET-1/coefficients"))
        .bearer_auth("gyc_not-a-token")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 401);
    let r = reqwest::Client::new()
        .get(app.url("/metrics"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert!(
        r.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/plain")
    );
    let text = r.text().await.unwrap();
    let fetch = [
        "route=\"/api/v1/devices/{serial}/coefficients\"",
        "method=\"GET\"",
        "status=\"200\"",
    ];
    assert_eq!(
        sample(&text, "gyrocal_http_requests_total", &fetch),
        Some(2.0),
        "{text}"
    );
    let refused = [
        "route=\"/api/v1/devices/{serial}/coefficients\"",
        "status=\"401\"",
    ];
    assert_eq!(
        sample(&text, "gyrocal_http_requests_total", &refused),
        Some(1.0),
        "{text}"
    );
    assert!(
        !text.contains("MET-1"),
        "labels are route templates, not raw paths"
    );
    assert_eq!(
        sample(&text, "gyrocal_http_request_duration_seconds_count", &fetch),
        Some(2.0),
        "{text}"
    );
    let upload = [
        "route=\"/api/v1/devices/{serial}/sessions\"",
        "method=\"POST\"",
        "status=\"201\"",
    ];
    assert_eq!(
        sample(&text, "gyrocal_http_requests_total", &upload),
        Some(1.0)
    );
    assert_eq!(
        sample(&text, "gyrocal_uploads_total", &["status=\"201\""]),
        Some(1.0)
    );
    assert_eq!(
        sample(&text, "gyrocal_fits_total", &["outcome=\"ok\""]),
        Some(1.0)
    );
    assert_eq!(
        sample(&text, "gyrocal_fit_duration_seconds_count", &[]),
        Some(1.0)
    );
    assert_eq!(sample(&text, "gyrocal_fits_rejected_total", &[]), Some(0.0));
    assert_eq!(sample(&text, "gyrocal_db_errors_total", &[]), Some(0.0));
    drop(app);
}
