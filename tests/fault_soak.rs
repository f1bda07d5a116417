//! 32 clients uploading and 64 fetching at once, over loopback, for `GYROCAL_SOAK_SECS` seconds
//! (default 60, as the issue asks): no error responses, no lost uploads, versions contiguous per
//! device. The test stops by itself: every client checks the deadline and every request has a
//! timeout.

mod support;

use gyrocal::auth::Role;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use support::{client_with, session_csv, spawn_app};

const UPLOADERS: u64 = 32;
const FETCHERS: u64 = 64;
const DEVICES: u64 = 8;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn thirty_two_uploaders_and_sixty_four_fetchers_for_a_minute_get_no_errors_and_lose_nothing()
{
    let secs: u64 = std::env::var("GYROCAL_SOAK_SECS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(60);
    let app = spawn_app().await;
    let station = client_with(&app.token(Role::Station, "soak-station", None).await);
    let device = client_with(&app.token(Role::Device, "soak-line", Some("SOAK-")).await);
    // Every device has version 1 before the clock starts, so a fetch never meets a 404.
    for d in 0..DEVICES {
        let r = app
            .upload_csv(&format!("SOAK-{d}"), session_csv(d), "")
            .await;
        assert_eq!(r.status(), 201);
    }
    let deadline = Instant::now() + Duration::from_secs(secs);
    let timeout = Duration::from_secs(secs + 120);
    let acked: Arc<Mutex<Vec<(String, i64)>>> = Arc::default();
    let errors: Arc<Mutex<Vec<String>>> = Arc::default();
    let fetches = Arc::new(AtomicU64::new(0));
    let mut tasks = Vec::new();
    for u in 0..UPLOADERS {
        let (client, acked, errors) = (station.clone(), acked.clone(), errors.clone());
        let base = app.api("");
        tasks.push(tokio::spawn(async move {
            let mut i = 0;
            while Instant::now() < deadline {
                let serial = format!("SOAK-{}", u % DEVICES);
                let r = client
                    .post(format!("{base}/devices/{serial}/sessions"))
                    .header("content-type", "text/csv")
                    .body(session_csv((u + 1) * 1_000_000 + i))
                    .timeout(timeout)
                    .send()
                    .await;
                i += 1;
                match r {
                    Ok(r) if r.status() == 201 => {
                        let v: serde_json::Value = r.json().await.unwrap_or_default();
                        acked
                            .lock()
                            .unwrap()
                            .push((serial, v["version"].as_i64().unwrap_or(-1)));
                    }
                    Ok(r) => {
                        let status = r.status();
                        let text = r.text().await.unwrap_or_default();
                        errors
                            .lock()
                            .unwrap()
                            .push(format!("upload {status}: {text}"));
                    }
                    Err(e) => errors.lock().unwrap().push(format!("upload: {e}")),
                }
            }
        }));
    }
    for f in 0..FETCHERS {
        let (client, errors, fetches) = (device.clone(), errors.clone(), fetches.clone());
        let url = app.api(&format!("/devices/SOAK-{}/coefficients", f % DEVICES));
        tasks.push(tokio::spawn(async move {
            let mut etag = String::new();
            while Instant::now() < deadline {
                let r = client
                    .get(&url)
                    .header("if-none-match", &etag)
                    .timeout(timeout)
                    .send()
                    .await;
                fetches.fetch_add(1, Ordering::Relaxed);
                match r {
                    Ok(r) if r.status() == 200 || r.status() == 304 => {
                        if let Some(e) = r.headers().get("etag").and_then(|v| v.to_str().ok()) {
                            etag = e.to_string();
                        }
                        let _ = r.bytes().await;
                    }
                    Ok(r) => errors.lock().unwrap().push(format!("fetch {}", r.status())),
                    Err(e) => errors.lock().unwrap().push(format!("fetch: {e}")),
                }
            }
        }));
    }
    for t in tasks {
        t.await.unwrap();
    }
    let errors = errors.lock().unwrap().clone();
    assert!(
        errors.is_empty(),
        "{} errors, first: {:?}",
        errors.len(),
        &errors[..errors.len().min(5)]
    );
    let acked = acked.lock().unwrap().clone();
    assert!(!acked.is_empty());

    // Versions 1..n per device without gap or duplicate, and every acknowledged one among them.
    let mut by_device: BTreeMap<String, Vec<i64>> = BTreeMap::new();
    for (serial, version) in &acked {
        by_device.entry(serial.clone()).or_default().push(*version);
    }
    for d in 0..DEVICES {
        let serial = format!("SOAK-{d}");
        let versions = app
            .json(&format!("/devices/{serial}/coefficients/versions"))
            .await;
        let stored: Vec<i64> = versions
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v["version"].as_i64().unwrap())
            .collect();
        let n = stored.len() as i64;
        assert_eq!(stored, (1..=n).collect::<Vec<_>>(), "{serial}");
        let mut mine = by_device.remove(&serial).unwrap_or_default();
        mine.push(1);
        mine.sort();
        assert_eq!(
            mine, stored,
            "{serial}: every stored version was acknowledged once"
        );
    }
    eprintln!(
        "soak {secs} s: {} uploads ({:.1}/s), {} fetches ({:.0}/s), 0 errors",
        acked.len(),
        acked.len() as f64 / secs as f64,
        fetches.load(Ordering::Relaxed),
        fetches.load(Ordering::Relaxed) as f64 / secs as f64
    );
    app.stop().await;
}
