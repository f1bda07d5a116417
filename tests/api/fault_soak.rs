//! 32 clients uploading and 64 fetching at once, over loopback, for `GYROCAL_SOAK_SECS` seconds
//! (default 60, as the issue asks): no error responses, no lost uploads, versions contiguous per
//! device, and every fetched body is a signed copy of the stored version, never older than the
//! newest acknowledged before the fetch. The test stops by itself: every client checks the deadline and every request has a
//! timeout.

use crate::support::{client_builder_with, session_csv, spawn_app};
use gyrocal::auth::Role;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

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
    let station = soak_client(&app.token(Role::Station, "soak-station", None).await);
    let device = soak_client(&app.token(Role::Device, "soak-line", Some("SOAK-")).await);
    // Every device has version 1 before the clock starts, so a fetch never meets a 404.
    for d in 0..DEVICES {
        let r = app
            .upload_csv(&format!("SOAK-{d}"), session_csv(d), "")
            .await;
        assert_eq!(r.status(), 201);
    }
    let key = crate::support::signing_key(&app.url("")).await;
    // The newest acknowledged version of each device: a fetch that starts after an upload was
    // acknowledged must get that version or a newer one, never a stale set.
    let newest: Arc<Vec<AtomicI64>> = Arc::new((0..DEVICES).map(|_| AtomicI64::new(1)).collect());
    // The first body fetched of each version (its signature checked then); every later fetch of
    // that version must be the same bytes.
    let bodies: Arc<Mutex<BTreeMap<(String, i64), bytes::Bytes>>> = Arc::default();
    let deadline = Instant::now() + Duration::from_secs(secs);
    let timeout = Duration::from_secs(secs + 120);
    let acked: Arc<Mutex<Vec<(String, i64)>>> = Arc::default();
    let errors: Arc<Mutex<Vec<String>>> = Arc::default();
    let fetches = Arc::new(AtomicU64::new(0));
    let mut tasks = Vec::new();
    for u in 0..UPLOADERS {
        let (client, acked, errors, newest) = (
            station.clone(),
            acked.clone(),
            errors.clone(),
            newest.clone(),
        );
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
                        let version = v["version"].as_i64().unwrap_or(-1);
                        newest[(u % DEVICES) as usize].fetch_max(version, Ordering::SeqCst);
                        acked.lock().unwrap().push((serial, version));
                    }
                    Ok(r) => {
                        let status = r.status();
                        let text = r.text().await.unwrap_or_default();
                        errors
                            .lock()
                            .unwrap()
                            .push(format!("upload {status}: {text}"));
                    }
                    Err(e) => errors.lock().unwrap().push(format!("upload: {e:?}")),
                }
            }
        }));
    }
    for f in 0..FETCHERS {
        let (client, errors, fetches, newest, bodies) = (
            device.clone(),
            errors.clone(),
            fetches.clone(),
            newest.clone(),
            bodies.clone(),
        );
        let d = (f % DEVICES) as usize;
        let serial = format!("SOAK-{d}");
        let url = app.api(&format!("/devices/{serial}/coefficients"));
        tasks.push(tokio::spawn(async move {
            let mut etag = String::new();
            let mut have = 0;
            while Instant::now() < deadline {
                let floor = newest[d].load(Ordering::SeqCst);
                let r = client
                    .get(&url)
                    .header("if-none-match", &etag)
                    .timeout(timeout)
                    .send()
                    .await;
                fetches.fetch_add(1, Ordering::Relaxed);
                let got = match r {
                    Ok(r) if r.status() == 200 => {
                        let tag = r.headers().get("etag").and_then(|v| v.to_str().ok());
                        let tag = tag.unwrap_or_default().to_string();
                        match r.bytes().await {
                            Ok(body) => check_fetched(&key, &serial, floor, have, body, &bodies)
                                .map(|version| {
                                    etag = tag;
                                    have = version;
                                }),
                            Err(e) => Err(format!("fetch body: {e}")),
                        }
                    }
                    // The set we hold is still the active one, and no newer one was
                    // acknowledged before the request.
                    Ok(r) if r.status() == 304 => {
                        let tag = r.headers().get("etag").and_then(|v| v.to_str().ok());
                        if etag.is_empty() || tag != Some(etag.as_str()) {
                            Err(format!("304 for {etag:?} with ETag {tag:?}"))
                        } else if have < floor {
                            Err(format!(
                                "{serial}: 304 for v{have} after v{floor} was acknowledged"
                            ))
                        } else {
                            Ok(())
                        }
                    }
                    Ok(r) => {
                        let status = r.status();
                        Err(format!(
                            "fetch {status}: {}",
                            r.text().await.unwrap_or_default()
                        ))
                    }
                    Err(e) => Err(format!("fetch: {e:?}")),
                };
                if let Err(e) = got {
                    errors.lock().unwrap().push(e);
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
    // Every version fetched carries the coefficients stored for it.
    let bodies = bodies.lock().unwrap().clone();
    for ((serial, version), body) in &bodies {
        let fetched: serde_json::Value = serde_json::from_slice(body).unwrap();
        let stored = app
            .json(&format!(
                "/devices/{serial}/coefficients/versions/{version}"
            ))
            .await;
        assert_eq!(
            fetched["coefficients"], stored["coefficients"],
            "{serial} v{version}"
        );
        assert_eq!(
            fetched["session_id"], stored["session_id"],
            "{serial} v{version}"
        );
    }
    assert!(
        bodies.len() as u64 >= DEVICES,
        "{} versions fetched",
        bodies.len()
    );
    // How many lookups the cache left to the database because its feed could not vouch for
    // it (PostgreSQL; the metrics are the process's, so other tests' lookups count too).
    let metrics = app
        .anonymous
        .get(app.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    let unvouched = metrics
        .lines()
        .find(|l| l.starts_with("gyrocal_active_cache_unvouched_lookups_total"))
        .and_then(|l| l.rsplit(' ').next())
        .unwrap_or("0");
    eprintln!("soak: {unvouched} cache lookups not vouched for by the feed");
    eprintln!(
        "soak {secs} s: {} uploads ({:.1}/s), {} fetches ({:.0}/s), {} versions fetched and \
         checked, 0 errors",
        acked.len(),
        acked.len() as f64 / secs as f64,
        fetches.load(Ordering::Relaxed),
        fetches.load(Ordering::Relaxed) as f64 / secs as f64,
        bodies.len()
    );
    app.stop().await;
}

/// A fetched body (200): the device's active set, signed, at least version `floor` (the newest
/// acknowledged before the request) and `have` (what this fetcher held), and byte for byte the
/// body fetched of that version before. Returns its version.
fn check_fetched(
    key: &[u8; 32],
    serial: &str,
    floor: i64,
    have: i64,
    body: bytes::Bytes,
    bodies: &Mutex<BTreeMap<(String, i64), bytes::Bytes>>,
) -> Result<i64, String> {
    let doc: serde_json::Value =
        serde_json::from_slice(&body).map_err(|e| format!("{serial}: not JSON: {e}"))?;
    let version = doc["version"]
        .as_i64()
        .ok_or(format!("{serial}: no version"))?;
    if doc["serial"] != serial || doc["status"] != "active" {
        return Err(format!("{serial}: fetched {doc}"));
    }
    if version < floor.max(have) {
        return Err(format!(
            "{serial}: fetched v{version}, stale: v{floor} was acknowledged, v{have} held"
        ));
    }
    let mut bodies = bodies.lock().unwrap();
    match bodies.get(&(serial.to_string(), version)) {
        Some(first) if *first != body => Err(format!("{serial} v{version}: another body")),
        Some(_) => Ok(version),
        None => {
            // Checked once per version: the signature, as firmware checks it.
            let (signed, _) = crate::support::verify_fetched(key, &doc);
            if i64::from(signed) != version {
                return Err(format!("{serial}: signed v{signed} for v{version}"));
            }
            bodies.insert((serial.to_string(), version), body);
            Ok(version)
        }
    }
}

/// A client whose requests are bounded by the soak's own timeout only. reqwest's default TCP
/// user timeout (30 s) aborts a connection whose sent bytes stay unacknowledged that long: with
/// 96 clients and the server in this one debug process on two loaded cores, a body was once
/// left unread past it (CI, 2026-12-21: `Os { code: 110, kind: TimedOut }` on a send), which is
/// the client's transport policy, not an answer of the server's.
fn soak_client(token: &str) -> reqwest::Client {
    client_builder_with(token)
        .tcp_user_timeout(None)
        .build()
        .expect("client")
}
