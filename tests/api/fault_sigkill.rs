//! SIGKILL in the middle of a stream of uploads, then a restart: the database is intact, every
//! upload that got a 201 is there with its version, nothing is half-written. Runs the real
//! binary as a child process on port 0 with a temp database; tokens come from the CLI.

use crate::support::{Served, client_with, session_csv};
use std::sync::{Arc, Mutex};
use std::time::Instant;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_during_uploads_loses_no_acknowledged_upload_and_leaves_nothing_half_written() {
    let dir = tempfile::TempDir::new().unwrap();
    let database = crate::support::database_in(dir.path());
    let station = crate::support::create_token_cli(&database, "station", "station-1");
    let admin = crate::support::create_token_cli(&database, "admin", "admin-1");
    let mut server = Served::start(&database, &[]).await;
    let base = server.api("");

    // Four uploaders, each its own device, sending new sessions back to back. Each reports an
    // acknowledged upload on `acks`, and an upload that failed with the instant it started.
    let (acks, mut acked_rx) = tokio::sync::mpsc::unbounded_channel::<(String, i64, i64)>();
    let failed: Arc<Mutex<Vec<Instant>>> = Arc::default();
    let client = client_with(&station);
    let mut workers = Vec::new();
    for w in 0..4u64 {
        let (client, base, acks, failed) =
            (client.clone(), base.clone(), acks.clone(), failed.clone());
        workers.push(tokio::spawn(async move {
            for i in 0.. {
                let serial = format!("K-{w}");
                let started = Instant::now();
                let r = client
                    .post(format!("{base}/devices/{serial}/sessions"))
                    .header("content-type", "text/csv")
                    .body(session_csv(w * 10_000 + i))
                    .send()
                    .await;
                let Ok(r) = r else {
                    failed.lock().unwrap().push(started);
                    break;
                };
                if r.status() != 201 {
                    break;
                }
                let v: serde_json::Value = r.json().await.unwrap_or_default();
                if let (Some(version), Some(session)) =
                    (v["version"].as_i64(), v["session_id"].as_i64())
                {
                    let _ = acks.send((serial, version, session));
                }
            }
        }));
    }
    drop(acks);
    // Kill once 8 uploads are acknowledged: the others are in flight.
    let mut acked = Vec::new();
    while acked.len() < 8 {
        let ack = tokio::time::timeout(crate::support::HANG, acked_rx.recv())
            .await
            .expect("uploads hang")
            .expect("the uploaders stopped before 8 acknowledgements");
        acked.push(ack);
    }
    let killed_at = Instant::now();
    server.sigkill();
    for w in workers {
        w.await.unwrap();
    }
    // Acknowledged between the 8th and the kill.
    while let Ok(ack) = acked_rx.try_recv() {
        acked.push(ack);
    }
    // The kill cut at least one upload short (one started before it, and failed): otherwise it
    // fell between uploads and the test proved nothing about a crash mid-upload.
    let cut = failed
        .lock()
        .unwrap()
        .iter()
        .filter(|started| **started < killed_at)
        .count();
    assert!(cut >= 1, "no upload was in flight at the SIGKILL");

    let mut server = Served::start(&database, &[]).await;
    let base = server.api("");
    let admin = client_with(&admin);
    for (serial, version, session) in &acked {
        let r = admin
            .get(format!(
                "{base}/devices/{serial}/coefficients/versions/{version}"
            ))
            .send()
            .await
            .unwrap();
        assert_eq!(
            r.status(),
            200,
            "{serial} v{version} acknowledged, then lost"
        );
        let v: serde_json::Value = r.json().await.unwrap();
        assert_eq!(v["session_id"], *session);
    }

    let pool = sqlx::sqlite::SqlitePoolOptions::new()
        .max_connections(1)
        .connect(&database)
        .await
        .unwrap();
    let (check,): (String,) = sqlx::query_as("PRAGMA integrity_check")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(check, "ok");
    let (fk,): (i64,) = sqlx::query_as("SELECT COUNT(*) FROM pragma_foreign_key_check")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(fk, 0, "no dangling references");
    let (orphans,): (i64,) = sqlx::query_as(
        "SELECT COUNT(*) FROM sessions s WHERE NOT EXISTS \
         (SELECT 1 FROM coefficient_sets c WHERE c.session_id = s.id)",
    )
    .fetch_one(&pool)
    .await
    .unwrap();
    assert_eq!(orphans, 0, "every session has its version");
    let (unaudited,): (i64,) = sqlx::query_as(
        "SELECT COUNT(*) FROM coefficient_sets c WHERE NOT EXISTS (SELECT 1 FROM audit_events e \
         WHERE e.action = 'fit' AND e.serial = c.serial AND e.version = c.version)",
    )
    .fetch_one(&pool)
    .await
    .unwrap();
    assert_eq!(unaudited, 0, "every version has its audit event");
    // Versions 1..n per device, and the active one is the newest.
    let rows: Vec<(String, i64, i64, Option<i64>)> = sqlx::query_as(
        "SELECT c.serial, COUNT(*), MAX(c.version), a.version FROM coefficient_sets c \
         LEFT JOIN active_versions a ON a.serial = c.serial GROUP BY c.serial",
    )
    .fetch_all(&pool)
    .await
    .unwrap();
    assert!(!rows.is_empty());
    for (serial, count, max, active) in rows {
        assert_eq!(count, max, "{serial}: versions without gaps");
        assert_eq!(active, Some(max), "{serial}: the newest version is active");
    }
    pool.close().await;
    eprintln!(
        "acknowledged before SIGKILL: {}, cut by it: {cut}",
        acked.len()
    );
    server.sigkill();
}
