//! Version allocation under concurrent uploads.

use crate::support::{session_csv, spawn_app};
use std::collections::BTreeSet;

/// Uploads a CSV session; the status and the version the answer names.
async fn upload_status_and_version(
    client: reqwest::Client,
    url: String,
    body: Vec<u8>,
) -> (u16, Option<i64>) {
    let r = client
        .post(url)
        .header("content-type", "text/csv")
        .body(body)
        .send()
        .await
        .unwrap();
    (
        r.status().as_u16(),
        r.json::<serde_json::Value>().await.unwrap()["version"].as_i64(),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn sixteen_concurrent_uploads_for_one_device_get_versions_1_to_16_without_gap_or_duplicate() {
    let app = spawn_app().await;
    let bodies: Vec<Vec<u8>> = (0..16).map(|i| session_csv(100 + i)).collect();
    let requests = bodies.into_iter().map(|body| {
        let client = app.client.clone();
        let url = app.api("/devices/SAME-1/sessions");
        tokio::spawn(async move {
            let (status, version) = upload_status_and_version(client, url, body).await;
            assert_eq!(status, 201);
            version.unwrap()
        })
    });
    let mut versions = Vec::new();
    for handle in requests.collect::<Vec<_>>() {
        versions.push(handle.await.unwrap());
    }
    versions.sort();
    assert_eq!(versions, (1..=16).collect::<Vec<i64>>());
    let listed = app.json("/devices/SAME-1/coefficients/versions").await;
    let listed: Vec<i64> = listed
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["version"].as_i64().unwrap())
        .collect();
    assert_eq!(listed, (1..=16).collect::<Vec<i64>>());
    let active: Vec<_> = app
        .json("/devices/SAME-1/coefficients/versions")
        .await
        .as_array()
        .unwrap()
        .iter()
        .filter(|v| v["status"] == "active")
        .map(|v| v["version"].clone())
        .collect();
    assert_eq!(active.len(), 1, "exactly one active version");
    // The cache serves the version the database says is active.
    let fetched = app.json("/devices/SAME-1/coefficients").await;
    assert_eq!(fetched["version"], active[0]);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn concurrent_uploads_for_different_devices_all_succeed() {
    let app = spawn_app().await;
    let handles: Vec<_> = (0..12u64)
        .map(|i| {
            let client = app.client.clone();
            let url = app.api(&format!("/devices/DEV-{i}/sessions"));
            let body = session_csv(200 + i);
            tokio::spawn(async move { upload_status_and_version(client, url, body).await })
        })
        .collect();
    for h in handles {
        assert_eq!(h.await.unwrap(), (201, Some(1)));
    }
    let devices = app.json("/devices").await;
    let serials: BTreeSet<_> = devices
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["serial"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(serials, (0..12).map(|i| format!("DEV-{i}")).collect());
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_same_bytes_uploaded_concurrently_make_one_version() {
    let app = spawn_app().await;
    let body = session_csv(300);
    let handles: Vec<_> = (0..6)
        .map(|_| {
            let client = app.client.clone();
            let url = app.api("/devices/TWIN/sessions");
            let body = body.clone();
            tokio::spawn(async move { upload_status_and_version(client, url, body).await })
        })
        .collect();
    let mut statuses = Vec::new();
    for h in handles {
        let (status, version) = h.await.unwrap();
        assert_eq!(version, Some(1));
        statuses.push(status);
    }
    statuses.sort();
    assert_eq!(statuses, [200, 200, 200, 200, 200, 201]);
    app.stop().await;
}
