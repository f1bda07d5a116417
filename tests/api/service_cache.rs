//! The service keeps the signed-body cache in step with the database: a write made through the
//! service (as any front end makes it, not only the HTTP handlers) is what the real server's
//! next device fetch serves, with a new ETag.

use crate::support::{session_csv, spawn_app};
use gyrocal::auth::Role;
use gyrocal::service::{Caller, Serial};

async fn fetched(app: &crate::support::TestApp, serial: &str) -> (String, serde_json::Value) {
    let r = app.get(&format!("/devices/{serial}/coefficients")).await;
    assert_eq!(r.status(), 200);
    let etag = r.headers()["etag"].to_str().unwrap().to_string();
    (etag, r.json().await.unwrap())
}

#[tokio::test]
async fn a_write_through_the_service_is_what_the_next_fetch_serves() {
    let app = spawn_app().await;
    let serial = "SVC-1";
    app.upload_created(serial, session_csv(41)).await;
    let second = app.upload_created(serial, session_csv(42)).await;
    // Fetched once: version 2 is in the server's cache now.
    let (etag2, body) = fetched(&app, serial).await;
    assert_eq!(body["version"], 2);
    assert_eq!(app.fetch_if_none_match(serial, &etag2).await.status(), 304);

    let (_, record) = app
        .service
        .tokens()
        .create_for(Role::Admin, "svc-admin", None)
        .await
        .unwrap();
    let caller = Caller {
        token_id: record.id,
        name: record.name,
        role: record.role,
        serial_prefix: None,
    };
    let parsed = Serial::parse(serial).unwrap();

    // Roll back through the service: the server serves version 1 at once, with another ETag,
    // and the device's old ETag is no longer a match.
    let active = app.service.activate(&caller, &parsed, 1).await.unwrap();
    assert_eq!(active.version.version, 1);
    let (etag1, body) = fetched(&app, serial).await;
    assert_eq!(body["version"], 1);
    assert_ne!(etag1, etag2);
    assert_eq!(app.fetch_if_none_match(serial, &etag2).await.status(), 200);

    // A refit through the service: its new version 3 is served next.
    let params =
        gyrocal::service::FitParams::try_from(gyrocal::service::FitRequest::default()).unwrap();
    let session_id = second["session_id"].as_i64().unwrap();
    let outcome = app
        .service
        .refit(&caller, session_id, params)
        .await
        .unwrap();
    assert_eq!(outcome.version.version, 3);
    let (etag3, body) = fetched(&app, serial).await;
    assert_eq!(body["version"], 3);
    assert_eq!(body["created_by"], "svc-admin");
    assert!(etag3 != etag1 && etag3 != etag2);

    // The cache's own invalidation (what another replica's change would call) costs one reload
    // and serves the same bytes.
    app.service.cache().invalidate(serial);
    let (again, _) = fetched(&app, serial).await;
    assert_eq!(again, etag3);
    app.stop().await;
}
