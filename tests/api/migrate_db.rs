//! `gyrocal migrate-db`: a site built up over HTTP on SQLite, moved to PostgreSQL by the real
//! binary, is the same site: every row of every table, every raw upload's hash, everything the
//! repository reads, and the signed bytes a device fetches. Ids go on past the copied ones, and
//! a second run into the now non-empty target is refused without touching it.
//! Runs on the cluster of `GYROCAL_TEST_POSTGRES` (scripts/with-postgres.sh); without one it
//! says so and checks nothing.

use crate::support::{client_with, session_csv};
use gyrocal::auth::Role;
use gyrocal::server::{Server, ServerConfig};
use gyrocal::store::{HistoryFilter, Repository};
use serde_json::json;
use sha2::{Digest, Sha256};
use sqlx::{Column, Row};
use std::io::Write;
use std::path::Path;

/// A server on `database` with its signing key in `dir`, stopped by the returned sender.
async fn serve(
    database: &str,
    dir: &Path,
) -> (
    std::net::SocketAddr,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<()>,
) {
    let mut config = ServerConfig::new("127.0.0.1:0".parse().unwrap(), database);
    config.signing_key = Some(dir.join("gyrocal-signing.key"));
    let server = Server::bind(&config).await.unwrap();
    let addr = server.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let handle = tokio::spawn(async move {
        server
            .run(async {
                let _ = stopped.await;
            })
            .await
            .unwrap();
    });
    (addr, stop, handle)
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

fn hex_sha256(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Everything the repository reads back, in one comparable text (f64 in Debug form: exact).
async fn through_the_repository(repo: &dyn Repository) -> String {
    let mut out = String::new();
    let devices = repo.list_devices().await.unwrap();
    out += &format!("{devices:?}\n");
    let mut models = Vec::new();
    for d in &devices {
        out += &format!("{:?}\n", repo.device(&d.serial).await.unwrap());
        for s in repo.list_sessions(&d.serial).await.unwrap() {
            out += &format!("{s:?}\n{:?}\n", repo.session(s.id).await.unwrap());
            let raw = repo.raw_session(s.id).await.unwrap().unwrap();
            out += &format!(
                "raw {} {} {} {:?} stored sha256 {} sent sha256 {}\n",
                s.id,
                raw.serial,
                raw.content_type,
                raw.stored.columns().0,
                hex_sha256(raw.stored.bytes()),
                hex_sha256(&raw.original(u64::MAX).unwrap())
            );
        }
        for v in repo.versions(&d.serial).await.unwrap() {
            out += &format!(
                "{v:?}\n{:?}\n",
                repo.version(&d.serial, v.version).await.unwrap()
            );
        }
        out += &format!("{:?}\n", repo.active_version(&d.serial).await.unwrap());
        out += &format!("{:?}\n", repo.audit(&d.serial).await.unwrap());
        models.extend(d.model.clone());
    }
    for m in models {
        out += &format!("{:?}\n", repo.limits(&m).await.unwrap());
    }
    out += &format!("{:?}\n", repo.list_tokens().await.unwrap());
    let all = HistoryFilter {
        limit: 10_000,
        ..HistoryFilter::default()
    };
    out += &format!("{:?}\n", repo.history(&all).await.unwrap());
    out
}

/// Each table with the key its rows are ordered by (the same order on both databases: the
/// PostgreSQL schema orders text bytewise, as SQLite does).
const TABLES: &[(&str, &str)] = &[
    ("devices", "serial"),
    ("api_tokens", "id"),
    ("models", "name"),
    ("model_limits", "model"),
    ("model_limits_changes", "id"),
    ("sessions", "id"),
    ("coefficient_sets", "serial, version"),
    ("active_versions", "serial"),
    ("audit_events", "id"),
];

/// Columns only SQLite keeps, emptied by a migration that PostgreSQL's schema does without
/// (migrations/sqlite/20261213000002_idempotency_scope.sql): asserted NULL, left out.
const RETIRED: &[(&str, &str)] = &[("sessions", "idempotency_key")];

/// Every row of every table of the SQLite database as text: column = value, blobs by their
/// SHA-256, reals exactly, booleans as the 0/1 SQLite keeps.
async fn sqlite_rows(url: &str) -> Vec<String> {
    let pool = sqlx::SqlitePool::connect(url).await.unwrap();
    let mut out = Vec::new();
    for (table, key) in TABLES {
        let rows = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT * FROM {table} ORDER BY {key}"
        )))
        .fetch_all(&pool)
        .await
        .unwrap();
        for row in rows {
            let mut line = format!("{table}:");
            let mut columns: Vec<(String, String)> = Vec::new();
            for (i, c) in row.columns().iter().enumerate() {
                let value = if let Ok(v) = row.try_get::<Option<i64>, _>(i) {
                    format!("{v:?}")
                } else if let Ok(v) = row.try_get::<Option<f64>, _>(i) {
                    format!("{:?}", v.map(f64::to_bits))
                } else if let Ok(v) = row.try_get::<Option<String>, _>(i) {
                    format!("{v:?}")
                } else {
                    let v: Option<Vec<u8>> = row.try_get(i).unwrap();
                    format!("{:?}", v.map(|b| hex_sha256(&b)))
                };
                if RETIRED.contains(&(*table, c.name())) {
                    assert_eq!(value, "None", "{table}.{} is retired", c.name());
                    continue;
                }
                columns.push((c.name().to_string(), value));
            }
            columns.sort();
            for (c, v) in columns {
                line += &format!(" {c}={v}");
            }
            out.push(line);
        }
    }
    pool.close().await;
    out
}

/// The same for the PostgreSQL database, decoded by PostgreSQL's column types.
async fn postgres_rows(url: &str) -> Vec<String> {
    let pool = sqlx::PgPool::connect(url).await.unwrap();
    let mut out = Vec::new();
    for (table, key) in TABLES {
        let rows = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT * FROM {table} ORDER BY {key}"
        )))
        .fetch_all(&pool)
        .await
        .unwrap();
        for row in rows {
            let mut line = format!("{table}:");
            let mut columns: Vec<(String, String)> = Vec::new();
            for (i, c) in row.columns().iter().enumerate() {
                use sqlx::TypeInfo;
                let value = match c.type_info().name() {
                    "INT8" => format!("{:?}", row.try_get::<Option<i64>, _>(i).unwrap()),
                    "FLOAT8" => format!(
                        "{:?}",
                        row.try_get::<Option<f64>, _>(i).unwrap().map(f64::to_bits)
                    ),
                    "TEXT" => format!("{:?}", row.try_get::<Option<String>, _>(i).unwrap()),
                    "BOOL" => format!(
                        "{:?}",
                        row.try_get::<Option<bool>, _>(i).unwrap().map(i64::from)
                    ),
                    "BYTEA" => format!(
                        "{:?}",
                        row.try_get::<Option<Vec<u8>>, _>(i)
                            .unwrap()
                            .map(|b| hex_sha256(&b))
                    ),
                    other => panic!("column {} of {table} has the type {other}", c.name()),
                };
                columns.push((c.name().to_string(), value));
            }
            columns.sort();
            for (c, v) in columns {
                line += &format!(" {c}={v}");
            }
            out.push(line);
        }
    }
    pool.close().await;
    out
}

fn migrate_db(from: &str, to: &str) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_gyrocal"))
        .args(["migrate-db", "--from", from, "--to", to])
        .output()
        .expect("gyrocal migrate-db runs")
}

#[tokio::test]
async fn a_site_moved_from_sqlite_to_postgres_is_the_same_site_row_for_row() {
    if crate::support::test_postgres().is_none() {
        eprintln!("skipped: GYROCAL_TEST_POSTGRES is not set; run under scripts/with-postgres.sh");
        return;
    }
    let dir = tempfile::TempDir::new().unwrap();
    let sqlite = format!("sqlite://{}", dir.path().join("site.db").display());

    // The site, built over HTTP on SQLite: tokens of every kind (one revoked), limits, plain,
    // gzip and idempotent uploads on three devices, a refit, a rejected fit, an activation
    // of an older version, a model set by an admin (audited with its detail) after a version
    // was judged without one.
    let repo = gyrocal::store::connect(&sqlite).await.unwrap();
    let (admin, _) = gyrocal::service::tokens::Tokens::new(repo.as_ref())
        .create_for(Role::Admin, "adm", None)
        .await
        .unwrap();
    let (station, _) = gyrocal::service::tokens::Tokens::new(repo.as_ref())
        .create_for(Role::Station, "st-1", None)
        .await
        .unwrap();
    let (device, _) = gyrocal::service::tokens::Tokens::new(repo.as_ref())
        .create_for(Role::Device, "dev", Some("MG-"))
        .await
        .unwrap();
    gyrocal::service::tokens::Tokens::new(repo.as_ref())
        .create_for(Role::Qa, "qa-old", None)
        .await
        .unwrap();
    repo.revoke_token("qa-old").await.unwrap().unwrap();
    repo.close().await;
    let (addr, stop, handle) = serve(&sqlite, dir.path()).await;
    let api = |path: &str| format!("http://{addr}/api/v1{path}");
    let admin_client = client_with(&admin);
    let station_client = client_with(&station);
    // The models the uploads and the model change name, registered (the registry moves too).
    for model in ["MG-300", "OT-1"] {
        let r = admin_client
            .put(api(&format!("/models/{model}")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201, "{model}");
    }
    let upload = |serial: &str, seed: u64, query: &str, gzipped: bool, key: Option<&str>| {
        let mut r = station_client
            .post(api(&format!("/devices/{serial}/sessions{query}")))
            .header("content-type", "text/csv");
        let body = session_csv(seed);
        r = if gzipped {
            r.header("content-encoding", "gzip").body(gzip(&body))
        } else {
            r.body(body)
        };
        if let Some(key) = key {
            r = r.header("idempotency-key", key);
        }
        async move {
            let r = r.send().await.unwrap();
            assert_eq!(r.status(), 201);
            r.json::<serde_json::Value>().await.unwrap()
        }
    };
    let first = upload("MG-1", 1, "?model=MG-300&station=st1", false, None).await;
    upload("MG-1", 2, "?station=st2", true, Some("batch-1")).await;
    upload("MG-2", 3, "?model=MG-300&revision=B", true, None).await;
    upload("OTHER-9", 4, "?operator=ann", false, Some("k-2")).await;
    let refit = admin_client
        .post(api(&format!("/sessions/{}/fit", first["session_id"])))
        .json(&json!({"joins": "independent", "operator": "carol"}))
        .send()
        .await
        .unwrap();
    assert_eq!(refit.status(), 201);
    let r = admin_client
        .post(api("/devices/MG-1/coefficients/versions/1/activate"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let r = admin_client
        .put(api("/models/MG-300/limits"))
        .json(&json!({"max_rms_stage2_dps": 1e-9}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let rejected = upload("MG-2", 5, "", false, None).await;
    assert_eq!(rejected["status"], "rejected", "{rejected}");
    let r = admin_client
        .put(api("/devices/OTHER-9/model"))
        .json(&json!({"model": "OT-1"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    // What a device is served, signed, before the move.
    let device_client = client_with(&device);
    let fetch = |addr: std::net::SocketAddr| {
        let c = device_client.clone();
        async move {
            let r = c
                .get(format!("http://{addr}/api/v1/devices/MG-1/coefficients"))
                .header("accept", "application/octet-stream")
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), 200);
            let etag = r.headers()["etag"].to_str().unwrap().to_string();
            (etag, r.bytes().await.unwrap())
        }
    };
    let served_before = fetch(addr).await;
    let _ = stop.send(());
    handle.await.unwrap();

    // The move, by the binary.
    std::fs::create_dir(dir.path().join("pg")).unwrap();
    let postgres = crate::support::test_database(&dir.path().join("pg")).await;
    let before_rows = sqlite_rows(&sqlite).await;
    let sqlite_repo = gyrocal::store::connect(&sqlite).await.unwrap();
    let before = through_the_repository(sqlite_repo.as_ref()).await;
    sqlite_repo.close().await;
    let moved = migrate_db(&sqlite, &postgres);
    assert!(moved.status.success(), "{moved:?}");
    let report = String::from_utf8_lossy(&moved.stdout);
    assert!(report.contains("sessions\t5\n"), "{report}");
    assert!(report.contains("coefficient_sets\t6\n"), "{report}");
    assert!(report.contains("api_tokens\t4\n"), "{report}");

    // Every row and every raw hash, read straight from both databases ...
    let after_rows = postgres_rows(&postgres).await;
    assert_eq!(before_rows.len(), after_rows.len());
    for (b, a) in before_rows.iter().zip(&after_rows) {
        assert_eq!(b, a);
    }
    assert!(
        before_rows
            .iter()
            .filter(|r| r.starts_with("sessions:"))
            .count()
            == 5
            && before_rows
                .iter()
                .any(|r| r.contains("client_gzip=Some(1)"))
            && before_rows
                .iter()
                .any(|r| r.contains("scoped_idempotency_key=Some(\"batch-1\")"))
            && before_rows
                .iter()
                .any(|r| r.contains("judged_model=Some(\"MG-300\")"))
            && before_rows.iter().any(|r| {
                r.starts_with("coefficient_sets:")
                    && r.contains("serial=Some(\"OTHER-9\")")
                    && r.contains("judged_model=None")
            })
            && before_rows
                .iter()
                .any(|r| r.contains("detail=Some(\"model set to \\\"OT-1\\\"\")")),
        "the site has what the test means it to have: {before_rows:#?}"
    );
    // ... and everything the repository reads, the raw uploads' SHA-256 among it.
    let postgres_repo = gyrocal::store::connect(&postgres).await.unwrap();
    assert_eq!(before, through_the_repository(postgres_repo.as_ref()).await);
    postgres_repo.close().await;

    // The site serves on PostgreSQL: the same signed bytes and ETag to the device, its old
    // tokens, and new ids past the copied ones.
    let (addr, stop, handle) = serve(&postgres, dir.path()).await;
    assert_eq!(fetch(addr).await, served_before);
    let devices = admin_client
        .get(format!("http://{addr}/api/v1/devices"))
        .send()
        .await
        .unwrap();
    assert_eq!(devices.status(), 200);
    let new = client_with(&station)
        .post(format!("http://{addr}/api/v1/devices/MG-1/sessions"))
        .header("content-type", "text/csv")
        .body(session_csv(6))
        .send()
        .await
        .unwrap();
    assert_eq!(new.status(), 201);
    let new: serde_json::Value = new.json().await.unwrap();
    // MG-1 had versions 1, 2 and the refit 3.
    assert_eq!(new["version"], 4, "{new}");
    assert_eq!(new["session_id"], 6, "{new}");
    let repo = gyrocal::store::connect(&postgres).await.unwrap();
    let (_, token) = gyrocal::service::tokens::Tokens::new(repo.as_ref())
        .create_for(Role::Qa, "qa-new", None)
        .await
        .unwrap();
    assert_eq!(token.id, 5);
    let audit = repo.audit("MG-1").await.unwrap();
    let old_max = before_rows
        .iter()
        .filter(|r| r.starts_with("audit_events:"))
        .count() as i64;
    // The upload and fit events of the new upload (rejected by MG-300's limits, so not
    // activated): ids after the copied ones.
    let new_events: Vec<i64> = audit
        .iter()
        .filter(|e| e.session_id == Some(6) || e.version == Some(4))
        .map(|e| e.id)
        .collect();
    assert_eq!(new_events, [old_max + 1, old_max + 2]);
    repo.close().await;
    let _ = stop.send(());
    handle.await.unwrap();

    // Again into the same, now non-empty, database: refused, and nothing changed.
    let rows_now = postgres_rows(&postgres).await;
    let again = migrate_db(&sqlite, &postgres);
    assert_eq!(again.status.code(), Some(2), "{again:?}");
    let message = String::from_utf8_lossy(&again.stderr);
    assert!(message.contains("not empty"), "{message}");
    assert_eq!(postgres_rows(&postgres).await, rows_now);
}

#[tokio::test]
async fn migrate_db_refuses_urls_of_the_wrong_backend_and_a_missing_source() {
    let dir = tempfile::TempDir::new().unwrap();
    let missing = format!("sqlite://{}", dir.path().join("none.db").display());
    let wrong = migrate_db("postgres://u@127.0.0.1:1/x", "postgres://u@127.0.0.1:1/y");
    assert_eq!(wrong.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&wrong.stderr).contains("--from must be a sqlite: URL"));
    let wrong = migrate_db(&missing, &missing);
    assert_eq!(wrong.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&wrong.stderr).contains("--to must be a postgres:"));
    let gone = migrate_db(&missing, "postgres://u@127.0.0.1:1/y");
    assert_eq!(gone.status.code(), Some(2));
    assert!(
        !dir.path().join("none.db").exists(),
        "the source is never created"
    );
}

/// A value in a column SQLite keeps only because it cannot drop it (`sessions.idempotency_key`,
/// emptied by the idempotency-scope migration) would be lost in the move: refused, naming the
/// column, with nothing written to the target.
#[tokio::test]
async fn a_value_in_a_retired_sqlite_column_stops_the_move_before_anything_is_copied() {
    if crate::support::test_postgres().is_none() {
        eprintln!("skipped: GYROCAL_TEST_POSTGRES is not set; run under scripts/with-postgres.sh");
        return;
    }
    let dir = tempfile::TempDir::new().unwrap();
    let sqlite = format!("sqlite://{}", dir.path().join("site.db").display());
    let (addr, stop, handle) = {
        let repo = gyrocal::store::connect(&sqlite).await.unwrap();
        repo.close().await;
        serve(&sqlite, dir.path()).await
    };
    let repo = gyrocal::store::connect(&sqlite).await.unwrap();
    let (station, _) = gyrocal::service::tokens::Tokens::new(repo.as_ref())
        .create_for(Role::Station, "st", None)
        .await
        .unwrap();
    repo.close().await;
    let r = client_with(&station)
        .post(format!("http://{addr}/api/v1/devices/RT-1/sessions"))
        .header("content-type", "text/csv")
        .body(session_csv(1))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let _ = stop.send(());
    handle.await.unwrap();
    // As an old gyrocal's row the migration missed, or a hand edit, would leave it.
    let pool = sqlx::SqlitePool::connect(&sqlite).await.unwrap();
    sqlx::query("UPDATE sessions SET idempotency_key = 'old-key'")
        .execute(&pool)
        .await
        .unwrap();
    pool.close().await;

    std::fs::create_dir(dir.path().join("pg")).unwrap();
    let postgres = crate::support::test_database(&dir.path().join("pg")).await;
    let moved = migrate_db(&sqlite, &postgres);
    assert_eq!(moved.status.code(), Some(2), "{moved:?}");
    let message = String::from_utf8_lossy(&moved.stderr);
    assert!(
        message.contains("retired column idempotency_key") && message.contains("sessions"),
        "{message}"
    );
    assert!(
        postgres_rows(&postgres).await.is_empty(),
        "nothing was copied"
    );
}
