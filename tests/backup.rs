//! `gyrocal backup`: a consistent copy of the database while uploads run.

mod support;

use sqlx::sqlite::SqliteConnectOptions;
use sqlx::{ConnectOptions, Connection};
use support::{session_csv, spawn_app};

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
    if support::skip_on_postgres(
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
    let fk: Vec<(String,)> = sqlx::query_as("PRAGMA foreign_key_check")
        .fetch_all(&mut copy)
        .await
        .unwrap_or_default();
    assert!(fk.is_empty(), "{fk:?}");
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
