//! `gyrocal backup`: a consistent copy of the database while uploads run.

use crate::support::{session_csv, spawn_app};
use sqlx::sqlite::SqliteConnectOptions;
use sqlx::{ConnectOptions, Connection};

fn run_backup(database: &str, out: &std::path::Path) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_gyrocal"))
        .args(["backup", out.to_str().unwrap(), "--database", database])
        .output()
        .expect("gyrocal backup runs")
}

async fn open(path: &std::path::Path) -> sqlx::SqliteConnection {
    SqliteConnectOptions::new()
        .filename(path)
        .read_only(true)
        .connect()
        .await
        .unwrap()
}

#[tokio::test]
async fn a_backup_taken_while_uploads_run_is_consistent_and_has_the_versions() {
    if crate::support::skip_on_postgres(
        "gyrocal backup is SQLite's VACUUM INTO; tests/postgres_backend.rs checks that it names \
         pg_dump for a PostgreSQL URL",
    ) {
        return;
    }
    let app = spawn_app().await;
    for seed in 1..=2 {
        let serial = format!("BK-{seed}");
        assert_eq!(
            app.upload_csv(&serial, session_csv(seed), "")
                .await
                .status(),
            201
        );
    }
    let out_dir = tempfile::TempDir::new().unwrap();
    let during = out_dir.path().join("during.db");
    // Uploads in flight while the backup runs.
    let uploads: Vec<_> = (3..=6u64)
        .map(|seed| {
            let client = app.client.clone();
            let url = app.api(&format!("/devices/BK-{seed}/sessions"));
            tokio::spawn(async move {
                client
                    .post(url)
                    .header("content-type", "text/csv")
                    .body(session_csv(seed))
                    .send()
                    .await
                    .unwrap()
                    .status()
            })
        })
        .collect();
    let database = app.database.clone();
    let during_path = during.clone();
    let output = tokio::task::spawn_blocking(move || run_backup(&database, &during_path))
        .await
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(String::from_utf8_lossy(&output.stdout).contains("integrity ok"));
    for u in uploads {
        assert_eq!(u.await.unwrap(), 201);
    }

    let mut copy = open(&during).await;
    let check: String = sqlx::query_scalar("PRAGMA integrity_check")
        .fetch_one(&mut copy)
        .await
        .unwrap();
    assert_eq!(check, "ok");
    let versions: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM coefficient_sets")
        .fetch_one(&mut copy)
        .await
        .unwrap();
    assert!(
        (2..=6).contains(&versions),
        "the two finished uploads at least, at most all six: {versions}"
    );
    // A snapshot, not a torn copy: every version has its session and every device with versions
    // has an active one.
    let orphans: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM coefficient_sets c WHERE NOT EXISTS \
         (SELECT 1 FROM sessions s WHERE s.id = c.session_id)",
    )
    .fetch_one(&mut copy)
    .await
    .unwrap();
    assert_eq!(orphans, 0);
    let fk: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM pragma_foreign_key_check")
        .fetch_one(&mut copy)
        .await
        .unwrap();
    assert_eq!(fk, 0, "no dangling references");
    let without_active: Vec<String> = sqlx::query_scalar(
        "SELECT DISTINCT c.serial FROM coefficient_sets c WHERE NOT EXISTS \
         (SELECT 1 FROM active_versions a WHERE a.serial = c.serial)",
    )
    .fetch_all(&mut copy)
    .await
    .unwrap();
    assert!(
        without_active.is_empty(),
        "devices with versions but none active: {without_active:?}"
    );
    copy.close().await.unwrap();

    // After the uploads, a second backup has all six; an existing file is refused.
    let after = out_dir.path().join("after.db");
    assert!(run_backup(&app.database, &after).status.success());
    let mut copy = open(&after).await;
    let versions: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM coefficient_sets")
        .fetch_one(&mut copy)
        .await
        .unwrap();
    assert_eq!(versions, 6);
    copy.close().await.unwrap();
    let again = run_backup(&app.database, &after);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("exists"));
    app.stop().await;
}

/// docs/operations.md, "Restore", step by step on the real binary: back up a running server,
/// stop it, move the old database files away, copy the backup in its place (the signing key
/// stays, mode 0600), start again. The restored server is ready, serves the same public key, the
/// same signed sets and the exact raw bytes, and has nothing written after the backup.
#[cfg(unix)]
#[tokio::test]
async fn a_restored_backup_serves_the_same_signed_sets_and_raw_bytes() {
    if crate::support::skip_on_postgres(
        "restoring a SQLite backup file; PostgreSQL's is pg_restore",
    ) {
        return;
    }
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::TempDir::new().unwrap();
    let database = crate::support::database_in(dir.path());
    let station = crate::support::client_with(&crate::support::create_token_cli(
        &database, "station", "st",
    ));
    let admin =
        crate::support::client_with(&crate::support::create_token_cli(&database, "admin", "ops"));
    let mut server = crate::support::Served::start(&database, &[]).await;
    let upload = |serial: &'static str, body: Vec<u8>| {
        let request = station
            .post(server.api(&format!("/devices/{serial}/sessions")))
            .header("content-type", "text/csv")
            .body(body);
        async move {
            let r = request.send().await.unwrap();
            assert_eq!(r.status(), 201);
            r.json::<serde_json::Value>().await.unwrap()
        }
    };
    let mut uploaded = Vec::new();
    for (serial, seed) in [("RS-1", 1), ("RS-1", 2), ("RS-2", 3)] {
        let body = session_csv(seed);
        let created = upload(serial, body.clone()).await;
        uploaded.push((serial, created["session_id"].as_i64().unwrap(), body));
    }
    // Roll RS-1 back to version 1: the active version is not simply the newest.
    let r = admin
        .post(server.api("/devices/RS-1/coefficients/versions/1/activate"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let key = crate::support::signing_key(&server.url("")).await;
    let mut served = Vec::new();
    for serial in ["RS-1", "RS-2"] {
        let r = admin
            .get(server.api(&format!("/devices/{serial}/coefficients")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        served.push(r.bytes().await.unwrap());
    }

    let backups = tempfile::TempDir::new().unwrap();
    let backup = backups.path().join("gyrocal-backup.db");
    let out = run_backup(&database, &backup);
    assert!(out.status.success(), "{out:?}");
    // Written after the backup: the restore must not have it.
    upload("RS-3", session_csv(4)).await;

    // 1. Stop the server.
    server.sigterm();
    assert_eq!(server.wait_exit().await.code(), Some(0));
    // 2. Move the old database files away.
    let old = dir.path().join("old");
    std::fs::create_dir(&old).unwrap();
    for name in ["gyrocal.db", "gyrocal.db-wal", "gyrocal.db-shm"] {
        let from = dir.path().join(name);
        if from.exists() {
            std::fs::rename(&from, old.join(name)).unwrap();
        }
    }
    // 3. Copy the backup to the database path; the signing key is where it was, mode 0600.
    std::fs::copy(&backup, dir.path().join("gyrocal.db")).unwrap();
    let key_file = dir.path().join("gyrocal-signing.key");
    let mode = std::fs::metadata(&key_file).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o600, "{mode:o}");
    // 4. Start the server and check it.
    let server = crate::support::Served::start(&database, &[]).await;
    let r = reqwest::get(server.url("/readyz")).await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(
        r.json::<serde_json::Value>().await.unwrap(),
        serde_json::json!({"status": "ok"})
    );
    assert_eq!(
        crate::support::signing_key(&server.url("")).await,
        key,
        "the same public key"
    );
    // The tokens were in the backup too.
    for (serial, before) in ["RS-1", "RS-2"].iter().zip(&served) {
        let r = admin
            .get(server.api(&format!("/devices/{serial}/coefficients")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200, "{serial}");
        let after = r.bytes().await.unwrap();
        assert_eq!(
            &after, before,
            "{serial}: the same signed set, byte for byte"
        );
        let doc: serde_json::Value = serde_json::from_slice(&after).unwrap();
        let (version, _) = crate::support::verify_fetched(&key, &doc);
        assert_eq!(version, 1, "{serial}");
    }
    for (serial, session, body) in &uploaded {
        let r = admin
            .get(server.api(&format!("/sessions/{session}/raw")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200, "{serial} session {session}");
        assert!(
            r.bytes().await.unwrap() == body.as_slice(),
            "{serial} session {session}: raw bytes"
        );
    }
    let r = admin.get(server.api("/devices/RS-3")).send().await.unwrap();
    assert_eq!(r.status(), 404, "written after the backup");
    // The restored database takes new uploads.
    let r = station
        .post(server.api("/devices/RS-2/sessions"))
        .header("content-type", "text/csv")
        .body(session_csv(5))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    assert_eq!(r.json::<serde_json::Value>().await.unwrap()["version"], 2);
}
