//! The main sequence of the service, over HTTP against a real server and SQLite file.

use crate::support::{device_csv, session_csv, spawn_app, spawn_app_in};
use gyrocal::auth::Role;
use gyrocal::calib::simulator::{DeviceClass, SessionPlan};

#[tokio::test]
async fn an_uploaded_session_becomes_version_1_and_devices_fetch_it_with_etag_and_304() {
    let app = spawn_app().await;
    let csv = session_csv(1);

    let r = app
        .upload_csv(
            "GYRO-0001",
            csv.clone(),
            "?station=st1&operator=alice&model=MG-300",
        )
        .await;
    assert_eq!(r.status(), 201);
    assert_eq!(
        r.headers()["location"],
        "/api/v1/devices/GYRO-0001/coefficients/versions/1"
    );
    let created: serde_json::Value = r.json().await.unwrap();
    assert_eq!(created["version"], 1);
    assert_eq!(created["status"], "active");
    assert!(created["session_id"].is_i64());
    // The paper's device has a dynamic error curve that stage 2 removes, down to the noise.
    // Stage 1 leaves the Table 2 curve, 0.0335 deg/s RMS without noise, plus the noise of the
    // step means, sigma/sqrt(n) = 0.1/sqrt(100) = 0.010 deg/s. Stage 2 in-sample leaves that
    // noise less what its ~20 parameters over 61 steps absorb: 0.010 * sqrt(41/61) = 0.0082
    // (0.0084-0.0090 measured). The RMS of 61 step errors varies by 1/sqrt(2*61) = 9%, stage 1
    // by about 4% (its cross term with the noise): the reduction 1 - 0.0082/0.035 = 77% has an
    // sd of about 0.23 * 10% = 2.4 points (72.8-80.8% measured over seeds 1-6). 60% is 7 sd
    // below; stage 2 above 0.0145 (the floor plus 5 sd of its RMS) is more than noise.
    let floor = SessionPlan::default().noise_dps / 100f64.sqrt();
    for axis in ["x", "y", "z"] {
        let rms = &created["rms"][axis];
        assert!(
            rms["reduction_pct"].as_f64().unwrap() > 60.0,
            "{axis}: {rms}"
        );
        assert!(
            rms["rms_stage2_dps"].as_f64().unwrap() < floor * 1.45,
            "{axis}: {rms}, noise floor {floor}"
        );
    }

    // A device fetches it.
    let r = app.get("/devices/GYRO-0001/coefficients").await;
    assert_eq!(r.status(), 200);
    let etag = r.headers()["etag"].to_str().unwrap().to_string();
    assert!(etag.starts_with("\"v1-"), "{etag}");
    let fetched: serde_json::Value = r.json().await.unwrap();
    assert_eq!(fetched["version"], 1);
    assert_eq!(fetched["status"], "active");
    assert_eq!(
        fetched["coefficients"]["algorithm_version"],
        gyrocal::calib::coefficients::ALGORITHM_VERSION
    );
    // The coefficients parse as the engine's type.
    let set: gyrocal::calib::coefficients::CoefficientSet =
        serde_json::from_value(fetched["coefficients"].clone()).unwrap();
    set.validate().unwrap();

    // Same ETag: 304 without a body.
    let r = app.fetch_if_none_match("GYRO-0001", &etag).await;
    assert_eq!(r.status(), 304);
    assert_eq!(r.headers()["etag"].to_str().unwrap(), etag);
    assert!(r.bytes().await.unwrap().is_empty());

    // The same bytes again: the existing result, still version 1.
    let r = app.upload_csv("GYRO-0001", csv.clone(), "").await;
    assert_eq!(r.status(), 200);
    let again: serde_json::Value = r.json().await.unwrap();
    assert_eq!(again["version"], 1);
    assert_eq!(again["session_id"], created["session_id"]);

    // A new session: version 2, active; the old ETag no longer matches.
    let r = app
        .upload_csv("GYRO-0001", session_csv(2), "?station=st1")
        .await;
    assert_eq!(r.status(), 201);
    let second: serde_json::Value = r.json().await.unwrap();
    assert_eq!(second["version"], 2);
    let r = app.fetch_if_none_match("GYRO-0001", &etag).await;
    assert_eq!(r.status(), 200);
    let fetched: serde_json::Value = r.json().await.unwrap();
    assert_eq!(fetched["version"], 2);

    // Roll back to 1 and fetch 1 (with the original ETag: the body is the same as before).
    // The audit actor is the token's name; an X-Actor header is ignored.
    let qa_bob = app.client_as(Role::Admin, "qa-bob").await;
    let r = qa_bob
        .post(app.api("/devices/GYRO-0001/coefficients/versions/1/activate"))
        .header("x-actor", "mallory")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let r = app.get("/devices/GYRO-0001/coefficients").await;
    assert_eq!(r.headers()["etag"].to_str().unwrap(), etag);
    let fetched: serde_json::Value = r.json().await.unwrap();
    assert_eq!(fetched["version"], 1);

    let versions = app.json("/devices/GYRO-0001/coefficients/versions").await;
    let statuses: Vec<_> = versions
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            (
                v["version"].as_i64().unwrap(),
                v["status"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    assert_eq!(statuses, [(1, "active".into()), (2, "inactive".into())]);

    // The audit trail names who did what.
    let audit = app.json("/devices/GYRO-0001/audit").await;
    let trail: Vec<_> = audit
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            format!(
                "{} {} {}",
                e["actor"].as_str().unwrap(),
                e["action"].as_str().unwrap(),
                e["version"]
            )
        })
        .collect();
    assert_eq!(
        trail,
        [
            "test-admin upload null",
            "test-admin fit 1",
            "test-admin activate 1",
            "test-admin upload null",
            "test-admin fit 2",
            "test-admin activate 2",
            "qa-bob activate 1"
        ]
    );
    app.stop().await;
}

#[tokio::test]
async fn the_stored_coefficients_are_served_byte_identical_to_the_version_endpoint() {
    let app = spawn_app().await;
    assert_eq!(app.upload_csv("D1", session_csv(3), "").await.status(), 201);
    let active = app
        .get("/devices/D1/coefficients")
        .await
        .bytes()
        .await
        .unwrap();
    let v1 = app
        .get("/devices/D1/coefficients/versions/1")
        .await
        .bytes()
        .await
        .unwrap();
    // The device fetch is the version document plus its `signature` member (tests/api_signing.rs).
    let unsigned = &v1[..v1.len() - 1];
    assert_eq!(&active[..unsigned.len()], unsigned);
    assert!(active[unsigned.len()..].starts_with(b",\"signature\":{"));
    app.stop().await;
}

#[tokio::test]
async fn an_idempotency_key_seen_before_returns_the_first_result() {
    let app = spawn_app().await;
    let send = |body: Vec<u8>| {
        app.client
            .post(app.api("/devices/D2/sessions"))
            .header("content-type", "text/csv")
            .header("idempotency-key", "batch-7-unit-3")
            .body(body)
            .send()
    };
    assert_eq!(send(session_csv(4)).await.unwrap().status(), 201);
    let r = send(session_csv(4)).await.unwrap();
    assert_eq!(r.status(), 200);
    let body: serde_json::Value = r.json().await.unwrap();
    assert_eq!(body["version"], 1);
    // The key again with other bytes is refused (issue 8; tests/policy.rs has the cases).
    assert_eq!(send(session_csv(5)).await.unwrap().status(), 422);
    assert_eq!(app.version_count("D2").await, 1);
    app.stop().await;
}

#[tokio::test]
async fn after_a_restart_on_the_same_file_everything_is_there_and_raw_bytes_are_identical() {
    let app = spawn_app().await;
    let csv = session_csv(6);
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    std::io::Write::write_all(&mut gz, &session_csv(7)).unwrap();
    let gz = gz.finish().unwrap();
    let first: serde_json::Value = app
        .upload_csv("GYRO-9", csv.clone(), "?model=MG-300")
        .await
        .json()
        .await
        .unwrap();
    let r = app
        .client
        .post(app.api("/devices/GYRO-9/sessions"))
        .header("content-type", "text/csv")
        .header("content-encoding", "gzip")
        .body(gz.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let second: serde_json::Value = r.json().await.unwrap();
    let coefficients_before = app
        .get("/devices/GYRO-9/coefficients")
        .await
        .bytes()
        .await
        .unwrap();
    let dir = app.stop().await;

    let app = spawn_app_in(dir, gyrocal::http::DEFAULT_BODY_LIMIT).await;
    let device = app.json("/devices/GYRO-9").await;
    assert_eq!(device["model"], "MG-300");
    assert_eq!(device["versions"], 2);
    assert_eq!(device["active_version"], 2);
    let raw = app
        .get(&format!("/sessions/{}/raw", first["session_id"]))
        .await;
    assert_eq!(raw.headers()["content-type"], "text/csv");
    assert_eq!(raw.bytes().await.unwrap().as_ref(), &csv[..]);
    // The gzip upload comes back as the very same gzip bytes (reqwest here does not decode).
    let raw = app
        .get(&format!("/sessions/{}/raw", second["session_id"]))
        .await;
    assert_eq!(raw.headers()["content-encoding"], "gzip");
    assert_eq!(raw.bytes().await.unwrap().as_ref(), &gz[..]);
    let coefficients_after = app
        .get("/devices/GYRO-9/coefficients")
        .await
        .bytes()
        .await
        .unwrap();
    assert_eq!(coefficients_before, coefficients_after);
    let session = app
        .json(&format!("/sessions/{}", first["session_id"]))
        .await;
    assert_eq!(session["row_count"], 61 * 3 * 100);
    assert_eq!(session["size_bytes"], csv.len());
    assert_eq!(session["steps"].as_array().unwrap().len(), 61 * 3);
    app.stop().await;
}

#[tokio::test]
async fn a_refit_with_other_options_makes_a_new_active_version() {
    let app = spawn_app().await;
    let up = app.upload_created("D3", session_csv(8)).await;
    let r = app
        .client
        .post(app.refit_url(&up))
        .json(&serde_json::json!({"joins": "independent", "linear_range_dps": 100.0, "operator": "carol"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let refit: serde_json::Value = r.json().await.unwrap();
    assert_eq!(refit["version"], 2);
    assert_eq!(refit["session_id"], up["session_id"]);
    let active = app.json("/devices/D3/coefficients").await;
    assert_eq!(active["version"], 2);
    assert_eq!(active["coefficients"]["settings"]["joins"], "independent");
    assert_eq!(
        active["coefficients"]["settings"]["linear_range_dps"],
        100.0
    );
    app.stop().await;
}

/// The two trend-filtering joins are reachable over HTTP as they are from the CLI: as an upload's
/// query (in the CLI's spelling `mixed-trend` too) and in a refit's body, and each version's
/// stored settings name the joins that fitted it.
#[tokio::test]
async fn uploads_and_refits_take_the_trend_filtering_joins() {
    let app = spawn_app().await;
    let r = app
        .upload_csv("D4", session_csv(9), "?joins=mixed-trend")
        .await;
    assert_eq!(r.status(), 201);
    let up: serde_json::Value = r.json().await.unwrap();
    let first = app.json("/devices/D4/coefficients").await;
    assert_eq!(first["coefficients"]["settings"]["joins"], "mixed_trend");
    let r = app
        .client
        .post(app.refit_url(&up))
        .json(&serde_json::json!({"joins": "trend", "operator": "carol"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let active = app.json("/devices/D4/coefficients").await;
    assert_eq!(active["version"], 2);
    assert_eq!(active["coefficients"]["settings"]["joins"], "trend");
    app.stop().await;
}

#[tokio::test]
async fn a_session_with_no_noise_is_stored_and_served_like_any_other() {
    // Every sample of a step the same (a logger of step means, or a noise-free simulation
    // written to five decimals): the noise floor is 0, and a jump's size over it has no finite
    // value. Such a set was stored as active and then refused by its own reader, so every fetch
    // of the device answered 500.
    let app = spawn_app().await;
    // Table 2 read literally: its curve jumps at the uncovered range, so the fit keeps jumps.
    let scenario = DeviceClass::Table2Literal.scenario(1);
    let plan = SessionPlan {
        noise_dps: 0.0,
        ..scenario.session(1)
    };
    let csv = device_csv(&scenario.device, &plan);
    let created = app.upload_created("QUIET-1", csv).await;
    assert_eq!(created["status"], "active", "{created}");

    let r = app.get("/devices/QUIET-1/coefficients").await;
    assert_eq!(r.status(), 200);
    let fetched: serde_json::Value = r.json().await.unwrap();
    let axes = &fetched["coefficients"]["metrics"]["axes"];
    let mut jumps = 0;
    for axis in ["x", "y", "z"] {
        assert_eq!(axes[axis]["noise_floor_dps"], 0.0, "{axis}: {}", axes[axis]);
        for jump in axes[axis]["jumps"].as_array().unwrap() {
            assert!(jump["size_over_noise"].is_null(), "{jump}");
            jumps += 1;
        }
    }
    assert!(jumps > 0, "the test needs a set with jumps: {axes}");
    let r = app.get("/devices/QUIET-1/coefficients/versions/1").await;
    assert_eq!(r.status(), 200);
    app.stop().await;
}
