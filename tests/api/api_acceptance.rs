//! Acceptance limits over HTTP: rejected versions are stored with reasons, never active, never
//! served to a device; QA counts the yield.

use crate::support::{TestApp, assert_problem, client_with, session_csv, spawn_app};
use gyrocal::auth::Role;
use serde_json::{Value, json};

async fn put_limits(app: &TestApp, model: &str, limits: Value) -> reqwest::Response {
    app.client
        .put(app.api(&format!("/models/{model}/limits")))
        .json(&limits)
        .send()
        .await
        .unwrap()
}

async fn upload(app: &TestApp, serial: &str, seed: u64, query: &str) -> Value {
    let r = app.upload_csv(serial, session_csv(seed), query).await;
    assert_eq!(r.status(), 201);
    r.json().await.unwrap()
}

#[tokio::test]
async fn a_fit_outside_the_limits_is_stored_rejected_with_reasons_and_never_served_to_a_device() {
    let app = spawn_app().await;
    let device = client_with(&app.token(Role::Device, "line-1", None).await);

    // No limits for the model: the fit passes and is active.
    let first = upload(&app, "GYRO-1", 1, "?model=MG-300&station=st1").await;
    assert_eq!(first["status"], "active");
    assert_eq!(
        first["acceptance"],
        json!({"passed": true, "verdict": "passed", "reasons": []})
    );

    // A limit no fit can meet (stage-2 RMS of the paper's device is about 0.1 deg/s).
    let r = put_limits(&app, "MG-300", json!({"max_rms_stage2_dps": 1e-9})).await;
    assert_eq!(r.status(), 200);

    // The device's model is remembered: no `model` on this upload.
    let second = upload(&app, "GYRO-1", 2, "?station=st1").await;
    assert_eq!(second["version"], 2);
    assert_eq!(second["status"], "rejected");
    assert_eq!(second["acceptance"]["passed"], false);
    let reasons: Vec<&str> = second["acceptance"]["reasons"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_str().unwrap())
        .collect();
    assert_eq!(reasons.len(), 3, "one per axis: {reasons:?}");
    assert!(
        reasons[0].starts_with("axis x: stage-2 RMS "),
        "{reasons:?}"
    );
    assert!(reasons[0].ends_with("is above the limit 0.000000001 deg/s (max_rms_stage2_dps)"));

    // The device still gets version 1.
    let r = device
        .get(app.api("/devices/GYRO-1/coefficients"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.json::<Value>().await.unwrap()["version"], 1);

    // Activating the rejected version is a conflict and changes nothing.
    let r = app
        .client
        .post(app.api("/devices/GYRO-1/coefficients/versions/2/activate"))
        .send()
        .await
        .unwrap();
    let headers = r.headers().clone();
    let body: Value = r.json().await.unwrap();
    assert_problem(409, &headers, &body);
    assert!(
        body["detail"]
            .as_str()
            .unwrap()
            .contains("rejected by the acceptance limits"),
        "{body}"
    );
    let r = device
        .get(app.api("/devices/GYRO-1/coefficients"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.json::<Value>().await.unwrap()["version"], 1);

    // The version list shows it rejected, with its reasons.
    let versions = app.json("/devices/GYRO-1/coefficients/versions").await;
    assert_eq!(versions[1]["status"], "rejected");
    assert_eq!(versions[1]["rejected_reasons"].as_array().unwrap().len(), 3);
    assert!(versions[0].get("rejected_reasons").is_none());

    // A new device whose first fit is rejected has nothing to fetch.
    let only = upload(&app, "GYRO-2", 3, "?model=MG-300&station=st2").await;
    assert_eq!(only["status"], "rejected");
    let r = device
        .get(app.api("/devices/GYRO-2/coefficients"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 404);

    // A refit of a rejected session is judged again (and rejected again).
    let r = app
        .client
        .post(app.api(&format!("/sessions/{}/fit", only["session_id"])))
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    assert_eq!(r.json::<Value>().await.unwrap()["status"], "rejected");

    // QA: yield per model and station.
    let summary = app.json("/qa/summary?model=MG-300").await;
    let groups: Vec<(String, u64, u64)> = summary
        .as_array()
        .unwrap()
        .iter()
        .map(|g| {
            (
                g["station"].as_str().unwrap().to_string(),
                g["passed"].as_u64().unwrap(),
                g["failed"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(groups, [("st1".into(), 1, 1), ("st2".into(), 0, 2)]);
    let history = app.json("/qa/rms-history?serial=GYRO-1").await;
    assert_eq!(history["items"][1]["status"], "rejected");
    app.stop().await;
}

#[tokio::test]
async fn a_fit_within_the_limits_becomes_active() {
    let app = spawn_app().await;
    let generous = json!({"max_rms_stage2_dps": 10.0, "max_abs_bias_dps": 100.0,
        "min_scale_factor": 0.5, "max_scale_factor": 1.5, "max_nonlinearity_ppm": 1e6,
        "min_reduction_pct": -1000.0});
    assert_eq!(put_limits(&app, "MG-300", generous).await.status(), 200);
    let r = upload(&app, "GYRO-1", 1, "?model=MG-300").await;
    assert_eq!(r["status"], "active", "{r}");
    assert_eq!(r["acceptance"]["passed"], true);
    app.stop().await;
}

#[tokio::test]
async fn limits_are_validated_and_read_back_with_who_set_them() {
    let app = spawn_app().await;
    let r = app.get("/models/MG-300/limits").await;
    assert_eq!(r.status(), 404);

    for bad in [
        json!({"max_abs_bias_dps": -1.0}),
        json!({"min_scale_factor": 1.1, "max_scale_factor": 0.9}),
    ] {
        let r = put_limits(&app, "MG-300", bad.clone()).await;
        let headers = r.headers().clone();
        let body: Value = r.json().await.unwrap();
        assert_problem(400, &headers, &body);
    }
    let r = put_limits(&app, "MG-300", json!({"max_rms": 1.0})).await;
    assert_eq!(r.status(), 422, "unknown fields are refused");

    assert_eq!(
        put_limits(&app, "MG-300", json!({"max_rms_stage2_dps": 0.2}))
            .await
            .status(),
        200
    );
    let qa = app.client_as(Role::Qa, "qa-1").await;
    let r = qa
        .get(app.api("/models/MG-300/limits"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let got: Value = r.json().await.unwrap();
    assert_eq!(got["model"], "MG-300");
    assert_eq!(got["limits"]["max_rms_stage2_dps"], 0.2);
    assert!(got["limits"]["max_abs_bias_dps"].is_null());
    assert_eq!(got["updated_by"], "test-admin");
    // QA may read but not write.
    let r = qa
        .put(app.api("/models/MG-300/limits"))
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 403);
    app.stop().await;
}

/// The binary form (`Accept: application/octet-stream`, what firmware fetches) of a rejected
/// version is never served: not after the upload that was rejected, nor after a rejected refit,
/// nor after a refused activation; a device whose only version is rejected gets 404.
#[tokio::test]
async fn the_binary_form_of_a_rejected_version_is_never_served() {
    let app = spawn_app().await;
    let device = client_with(&app.token(Role::Device, "line-bin", None).await);
    let key = crate::support::signing_key(&app.url("")).await;
    let binary = |serial: &str| {
        device
            .get(app.api(&format!("/devices/{serial}/coefficients")))
            .header("accept", "application/octet-stream")
            .send()
    };
    // Version 1 passes (no limits yet): its binary form, signed.
    let first = upload(&app, "BIN-1", 1, "?model=MG-BIN").await;
    assert_eq!(first["status"], "active");
    let r = binary("BIN-1").await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "application/octet-stream");
    let etag = r.headers()["etag"].to_str().unwrap().to_string();
    let v1 = r.bytes().await.unwrap();
    let decoded = gyrocal::signing::verify_binary(&key, &v1).expect("the binary form verifies");
    assert_eq!((decoded.serial.as_str(), decoded.version), ("BIN-1", 1));

    // A limit no fit meets: version 2 is rejected.
    let r = put_limits(&app, "MG-BIN", json!({"max_rms_stage2_dps": 1e-9})).await;
    assert_eq!(r.status(), 200);
    let second = upload(&app, "BIN-1", 2, "").await;
    assert_eq!(
        (second["version"].as_i64(), second["status"].as_str()),
        (Some(2), Some("rejected"))
    );
    // A rejected refit of its session (version 3), and a refused activation of version 2.
    let r = app
        .client
        .post(app.refit_url(&second))
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let third: Value = r.json().await.unwrap();
    assert_eq!(
        (third["version"].as_i64(), third["status"].as_str()),
        (Some(3), Some("rejected"))
    );
    let r = app
        .client
        .post(app.api("/devices/BIN-1/coefficients/versions/2/activate"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 409);

    // Still version 1, byte for byte, and the ETag of version 1 still matches.
    let r = binary("BIN-1").await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["etag"].to_str().unwrap(), etag);
    let now = r.bytes().await.unwrap();
    assert_eq!(now, v1, "the binary form is version 1's");
    let r = device
        .get(app.api("/devices/BIN-1/coefficients"))
        .header("accept", "application/octet-stream")
        .header("if-none-match", &etag)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 304);

    // A device whose first and only version is rejected: nothing to fetch, in either form.
    let only = upload(&app, "BIN-2", 3, "?model=MG-BIN").await;
    assert_eq!(only["status"], "rejected");
    let r = binary("BIN-2").await.unwrap();
    let headers = r.headers().clone();
    let body: Value = r.json().await.unwrap();
    assert_problem(404, &headers, &body);
    app.stop().await;
}

/// Every change of a model's limits is kept with who set it when, newest first; QA reads them,
/// a station does not; a refused change leaves no trace; another model's are apart.
#[tokio::test]
async fn every_change_of_a_models_limits_is_kept_with_who_set_it_when() {
    let app = spawn_app().await;
    assert_eq!(app.json("/models/MG-1/limits/history").await, json!([]));
    assert_eq!(
        put_limits(&app, "MG-1", json!({"max_rms_stage2_dps": 0.5}))
            .await
            .status(),
        200
    );
    let second_admin = app.client_as(Role::Admin, "admin-2").await;
    let r = second_admin
        .put(app.api("/models/MG-1/limits"))
        .json(&json!({"max_rms_stage2_dps": 0.2, "min_scale_factor": 0.9}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    // Refused (min above max): not kept.
    let refused = put_limits(
        &app,
        "MG-1",
        json!({"min_scale_factor": 1.1, "max_scale_factor": 0.9}),
    )
    .await;
    assert_eq!(refused.status(), 400);
    assert_eq!(
        put_limits(&app, "MG-2", json!({"max_abs_bias_dps": 1.0}))
            .await
            .status(),
        200
    );
    let qa = app.client_as(Role::Qa, "qa-1").await;
    let history: Value = qa
        .get(app.api("/models/MG-1/limits/history"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let changes = history.as_array().unwrap();
    assert_eq!(changes.len(), 2, "{history}");
    assert_eq!(changes[0]["updated_by"], "admin-2");
    assert_eq!(changes[0]["limits"]["max_rms_stage2_dps"], 0.2);
    assert_eq!(changes[0]["limits"]["min_scale_factor"], 0.9);
    assert_eq!(changes[1]["updated_by"], "test-admin");
    assert_eq!(changes[1]["limits"]["max_rms_stage2_dps"], 0.5);
    assert!(changes[1]["limits"]["min_scale_factor"].is_null());
    assert!(changes[0]["updated_at"].as_str() >= changes[1]["updated_at"].as_str());
    // The newest is the one in force.
    let current = app.json("/models/MG-1/limits").await;
    assert_eq!(current["limits"], changes[0]["limits"]);
    assert_eq!(current["updated_at"], changes[0]["updated_at"]);
    let station = app.client_as(Role::Station, "st-1").await;
    let denied = station
        .get(app.api("/models/MG-1/limits/history"))
        .send()
        .await
        .unwrap();
    assert_eq!(denied.status(), 403);
    app.stop().await;
}

/// The migration that starts the change log records the limits in force before it, so the log
/// of a model with limits is never empty (both backends).
#[tokio::test]
async fn the_change_log_starts_with_the_limits_in_force_before_it() {
    use crate::support::test_database;
    let dir = tempfile::TempDir::new().unwrap();
    let url = test_database(dir.path()).await;
    let row = "INSERT INTO model_limits (model, limits_json, updated_at, updated_by) VALUES \
               ('MG-OLD', '{\"max_rms_stage2_dps\":0.3}', '2026-12-01T00:00:00.000Z', 'ops-alice')";
    crate::support::database_before(&url, 20261216000002, 20261216000002, |_| row.to_string())
        .await;
    // Opening the store applies the rest.
    let repo = gyrocal::store::connect(&url).await.unwrap();
    let changes = repo.limits_changes("MG-OLD", 10).await.unwrap();
    assert_eq!(changes.len(), 1);
    assert_eq!(changes[0].updated_by, "ops-alice");
    assert_eq!(changes[0].updated_at, "2026-12-01T00:00:00.000Z");
    assert_eq!(changes[0].limits_json, r#"{"max_rms_stage2_dps":0.3}"#);
    repo.close().await;
}
