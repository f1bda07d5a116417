//! SIGKILL in the middle of a stream of uploads, then a restart: the database is intact, every
//! upload that got a 201 is there with its version, nothing is half-written. Runs the real
//! binary as a child process on a free port with a temp database; tokens come from the CLI.

mod support;

use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use support::{client_with, session_csv};

const BIN: &str = env!("CARGO_BIN_EXE_gyrocal");

fn token(database: &str, role: &str, name: &str) -> String {
    let out = Command::new(BIN)
        .args([
            "token",
            "create",
            "--role",
            role,
            "--name",
            name,
            "--database",
            database,
        ])
        .output()
        .expect("gyrocal token create runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    let last = stdout.lines().last().expect("a last line").to_string();
    assert!(last.starts_with("gyc_") && !last.contains(' '), "{stdout}");
    last
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A `gyrocal serve` child process; dropped, it is killed and reaped.
struct Running(Child);

impl Running {
    /// SIGKILL (what `Child::kill` sends on Unix), then reap.
    fn sigkill(&mut self) {
        self.0.kill().expect("SIGKILL");
        self.0.wait().expect("reaped");
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

async fn start(database: &str, port: u16) -> Running {
    let server = Running(
        Command::new(BIN)
            .args([
                "serve",
                "--listen",
                &format!("127.0.0.1:{port}"),
                "--database",
                database,
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("gyrocal serve starts"),
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    let url = format!("http://127.0.0.1:{port}/healthz");
    loop {
        if let Ok(r) = reqwest::get(&url).await
            && r.status() == 200
        {
            return server;
        }
        assert!(Instant::now() < deadline, "server did not come up");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_during_uploads_loses_no_acknowledged_upload_and_leaves_nothing_half_written() {
    let dir = tempfile::TempDir::new().unwrap();
    let database = format!("sqlite://{}", dir.path().join("gyrocal.db").display());
    let station = token(&database, "station", "station-1");
    let admin = token(&database, "admin", "admin-1");
    let port = free_port();
    let mut server = start(&database, port).await;
    let base = format!("http://127.0.0.1:{port}/api/v1");

    // Four uploaders, each its own device, sending new sessions back to back.
    let acked: Arc<Mutex<Vec<(String, i64, i64)>>> = Arc::default();
    let client = client_with(&station);
    let mut workers = Vec::new();
    for w in 0..4u64 {
        let (client, base, acked) = (client.clone(), base.clone(), acked.clone());
        workers.push(tokio::spawn(async move {
            for i in 0.. {
                let serial = format!("K-{w}");
                let r = client
                    .post(format!("{base}/devices/{serial}/sessions"))
                    .header("content-type", "text/csv")
                    .body(session_csv(w * 10_000 + i))
                    .send()
                    .await;
                let Ok(r) = r else { break };
                if r.status() != 201 {
                    break;
                }
                let v: serde_json::Value = r.json().await.unwrap_or_default();
                if let (Some(version), Some(session)) =
                    (v["version"].as_i64(), v["session_id"].as_i64())
                {
                    acked.lock().unwrap().push((serial, version, session));
                }
            }
        }));
    }
    // Kill once 8 uploads are acknowledged: the others are in flight.
    let deadline = Instant::now() + Duration::from_secs(120);
    while acked.lock().unwrap().len() < 8 {
        assert!(Instant::now() < deadline, "uploads too slow");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    server.sigkill();
    for w in workers {
        w.await.unwrap();
    }
    let acked = acked.lock().unwrap().clone();

    let mut server = start(&database, port).await;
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
    eprintln!("acknowledged before SIGKILL: {}", acked.len());
    server.sigkill();
}
