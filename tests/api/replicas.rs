//! Several `gyrocal serve` processes on one PostgreSQL database, as behind a load balancer: the
//! real binary, started as child processes, over a fresh database of the cluster that
//! `scripts/with-postgres.sh` starts (GYROCAL_TEST_POSTGRES); the outage test starts a cluster
//! of its own, which it stops and starts again. Without GYROCAL_TEST_POSTGRES every test says so
//! and passes: the feature is PostgreSQL's.

use crate::support::{Served, client_with, create_token_cli, session_csv, test_postgres};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub(crate) fn skipped() -> bool {
    let skip = test_postgres().is_none();
    if skip {
        eprintln!("skipped: GYROCAL_TEST_POSTGRES is not set (run under scripts/with-postgres.sh)");
    }
    skip
}

/// Two replicas listening on a fresh database of the test cluster, with a station's and an
/// admin's client; `None` (said so) without GYROCAL_TEST_POSTGRES. `dir` holds the replicas'
/// files: keep it bound for the test's length.
pub(crate) struct Pair {
    pub dir: tempfile::TempDir,
    pub database: String,
    pub station: reqwest::Client,
    pub admin: reqwest::Client,
    pub a: Served,
    pub b: Served,
}

pub(crate) async fn pair() -> Option<Pair> {
    if skipped() {
        return None;
    }
    let dir = tempfile::TempDir::new().unwrap();
    let database = crate::support::test_database(dir.path()).await;
    let station = client_with(&create_token_cli(&database, "station", "station-1"));
    let admin = client_with(&create_token_cli(&database, "admin", "admin-1"));
    let (a, b) = two_replicas(dir.path(), &database).await;
    Some(Pair {
        dir,
        database,
        station,
        admin,
        a,
        b,
    })
}

/// A device token `device-1` that reads every device.
fn device_token(database: &str) -> String {
    let out = crate::support::token_cli(
        database,
        &[
            "create",
            "--role",
            "device",
            "--name",
            "device-1",
            "--any-serial",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).expect("utf-8");
    stdout.lines().last().expect("the token").to_string()
}

/// The log line of a server whose change feed listens (and has checked its caches).
pub(crate) fn feed_listening(v: &serde_json::Value) -> bool {
    v["message"]
        .as_str()
        .is_some_and(|m| m.starts_with("change feed listening"))
}

/// Two replicas on `database`, sharing the signing key in `dir` (started one after the other,
/// so that the first creates it), each with its change feed listening.
pub(crate) async fn two_replicas(dir: &Path, database: &str) -> (Served, Served) {
    let a = Served::start_in(dir, database, &[]).await;
    let b = Served::start_in(dir, database, &[]).await;
    a.wait_for_log(feed_listening).await;
    b.wait_for_log(feed_listening).await;
    (a, b)
}

pub(crate) async fn upload(
    client: &reqwest::Client,
    server: &Served,
    serial: &str,
    seed: u64,
) -> i64 {
    let r = client
        .post(server.api(&format!("/devices/{serial}/sessions")))
        .header("content-type", "text/csv")
        .body(session_csv(seed))
        .send()
        .await
        .expect("upload sent");
    assert_eq!(r.status(), 201, "upload of {serial}");
    let v: serde_json::Value = r.json().await.expect("json");
    v["version"].as_i64().expect("a version")
}

/// GET the active set: status, ETag, version (when 200).
pub(crate) async fn fetch(
    client: &reqwest::Client,
    server: &Served,
    serial: &str,
    if_none_match: Option<&str>,
) -> (u16, String, Option<i64>) {
    let mut request = client.get(server.api(&format!("/devices/{serial}/coefficients")));
    if let Some(etag) = if_none_match {
        request = request.header("if-none-match", etag);
    }
    let r = request.send().await.expect("fetch sent");
    let status = r.status().as_u16();
    let etag = r
        .headers()
        .get("etag")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    let version = if status == 200 {
        let v: serde_json::Value = r.json().await.expect("json");
        v["version"].as_i64()
    } else {
        None
    };
    (status, etag, version)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_uploads_for_one_device_through_two_replicas_number_versions_without_gaps() {
    if skipped() {
        return;
    }
    let dir = tempfile::TempDir::new().unwrap();
    let database = crate::support::test_database(dir.path()).await;
    let station = client_with(&create_token_cli(&database, "station", "station-1"));
    let (a, b) = two_replicas(dir.path(), &database).await;
    let (a, b) = (Arc::new(a), Arc::new(b));
    // Three uploaders on each replica, all for one device: each version is allocated under the
    // device's row lock in the database, whichever process asks.
    let mut tasks = Vec::new();
    for w in 0..6u64 {
        let server = if w % 2 == 0 { a.clone() } else { b.clone() };
        let station = station.clone();
        tasks.push(tokio::spawn(async move {
            let mut versions = Vec::new();
            for i in 0..3 {
                versions.push(upload(&station, &server, "REPL-1", w * 100 + i).await);
            }
            versions
        }));
    }
    let mut versions = Vec::new();
    for t in tasks {
        versions.extend(t.await.unwrap());
    }
    versions.sort_unstable();
    assert_eq!(
        versions,
        (1..=18).collect::<Vec<i64>>(),
        "no gap, no duplicate"
    );
    // Both replicas list the same 18 versions, and the last one is active on both.
    let admin = client_with(&create_token_cli(&database, "admin", "admin-1"));
    for server in [&a, &b] {
        let list: serde_json::Value = admin
            .get(server.api("/devices/REPL-1/coefficients/versions"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let numbers: Vec<i64> = list
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v["version"].as_i64().unwrap())
            .collect();
        assert_eq!(numbers, (1..=18).collect::<Vec<i64>>());
        let (status, _, version) = fetch(&admin, server, "REPL-1", None).await;
        assert_eq!((status, version), (200, Some(18)));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_set_activated_through_one_replica_is_served_by_the_other_within_a_second() {
    let Some(Pair {
        dir: _dir,
        database: _,
        station,
        admin,
        a,
        b,
    }) = pair().await
    else {
        return;
    };
    assert_eq!(upload(&station, &a, "REPL-2", 1).await, 1);
    assert_eq!(upload(&station, &a, "REPL-2", 2).await, 2);

    // B renders and caches version 2; A's rendering of it is the same bytes (the same key, and
    // Ed25519 signatures are deterministic), so the ETag of one is good at the other.
    let (status, etag2, version) = fetch(&admin, &b, "REPL-2", None).await;
    assert_eq!((status, version), (200, Some(2)));
    let (_, etag2_a, _) = fetch(&admin, &a, "REPL-2", None).await;
    assert_eq!(
        etag2, etag2_a,
        "one ETag for one set, whichever replica renders it"
    );
    assert_eq!(fetch(&admin, &b, "REPL-2", Some(&etag2)).await.0, 304);
    assert_eq!(fetch(&admin, &a, "REPL-2", Some(&etag2)).await.0, 304);

    // Roll back to version 1 through A; B has version 2 cached.
    let r = admin
        .post(a.api("/devices/REPL-2/coefficients/versions/1/activate"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let activated = Instant::now();
    // The issue's bound: a change through one replica is served by every other within 1 s. The
    // notification takes milliseconds on loopback; 1 s leaves the rest to a loaded machine.
    let deadline = activated + Duration::from_secs(1);
    let (etag1, seen_after) = loop {
        let (status, etag, version) = fetch(&admin, &b, "REPL-2", Some(&etag2)).await;
        if status == 200 && version == Some(1) {
            break (etag, activated.elapsed());
        }
        assert_eq!(
            status, 304,
            "B serves version 2 until it hears of the change"
        );
        assert!(
            Instant::now() < deadline,
            "B still serves version 2 one second after A activated version 1"
        );
        // Paces the polling only; the deadline is what is checked.
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    eprintln!(
        "B served the rollback {} ms after A answered",
        seen_after.as_millis()
    );
    assert_ne!(etag1, etag2);
    let (_, etag1_a, version) = fetch(&admin, &a, "REPL-2", None).await;
    assert_eq!((etag1_a.as_str(), version), (etag1.as_str(), Some(1)));
    assert_eq!(fetch(&admin, &b, "REPL-2", Some(&etag1)).await.0, 304);
    assert_eq!(fetch(&admin, &a, "REPL-2", Some(&etag2)).await.0, 200);

    // A version added through B is what A serves within the same bound.
    assert_eq!(upload(&station, &b, "REPL-2", 3).await, 3);
    let added = Instant::now();
    loop {
        let (status, _, version) = fetch(&admin, &a, "REPL-2", Some(&etag1)).await;
        if status == 200 && version == Some(3) {
            break;
        }
        assert!(
            added.elapsed() < Duration::from_secs(1),
            "A still serves version 1 one second after B stored version 3"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_revoked_token_is_refused_by_every_replica_within_the_token_window() {
    if skipped() {
        return;
    }
    let dir = tempfile::TempDir::new().unwrap();
    let database = crate::support::test_database(dir.path()).await;
    let station = client_with(&create_token_cli(&database, "station", "station-1"));
    let admin = client_with(&create_token_cli(&database, "admin", "admin-1"));
    let device = client_with(&device_token(&database));
    let (a, b) = two_replicas(dir.path(), &database).await;
    upload(&station, &a, "REPL-3", 1).await;
    // Both replicas have looked the token up and keep the lookup.
    for server in [&a, &b] {
        assert_eq!(fetch(&device, server, "REPL-3", None).await.0, 200);
    }
    // Revoked through replica A's API.
    let r = admin
        .delete(a.api("/tokens/device-1"))
        .send()
        .await
        .expect("revoke sent");
    assert_eq!(r.status(), 200);
    let revoked = Instant::now();
    let doc: serde_json::Value = r.json().await.unwrap();
    assert!(doc["revoked_at"].is_string(), "{doc}");
    // A forgot its lookups when it revoked: refused at once.
    assert_eq!(fetch(&device, &a, "REPL-3", None).await.0, 401);
    // docs/operations.md: a revoked token is refused within TOKEN_CACHE_TTL (2 s) at the most;
    // the change feed makes it milliseconds.
    let window = gyrocal::http::auth::TOKEN_CACHE_TTL;
    for server in [&a, &b] {
        loop {
            let status = fetch(&device, server, "REPL-3", None).await.0;
            if status == 401 {
                break;
            }
            assert_eq!(status, 200);
            assert!(
                revoked.elapsed() < window,
                "{} still accepts the revoked token after {window:?}",
                server.addr
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        eprintln!(
            "{} refused the revoked token {} ms after the revoke",
            server.addr,
            revoked.elapsed().as_millis()
        );
    }
}

/// The database's own view of what the uploads wrote: nothing half-written, versions 1..n per
/// device with the newest active (the uploads here never roll back).
async fn assert_consistent(database: &str) {
    let pool = sqlx::postgres::PgPoolOptions::new()
        .max_connections(1)
        .connect(database)
        .await
        .unwrap();
    let count = |sql: &'static str| {
        let pool = pool.clone();
        async move {
            let (n,): (i64,) = sqlx::query_as(sql).fetch_one(&pool).await.unwrap();
            n
        }
    };
    assert_eq!(
        count(
            "SELECT COUNT(*) FROM sessions s WHERE NOT EXISTS \
             (SELECT 1 FROM coefficient_sets c WHERE c.session_id = s.id)"
        )
        .await,
        0,
        "every session has its version"
    );
    assert_eq!(
        count(
            "SELECT COUNT(*) FROM coefficient_sets c WHERE NOT EXISTS (SELECT 1 FROM \
             audit_events e WHERE e.action = 'fit' AND e.serial = c.serial AND \
             e.version = c.version)"
        )
        .await,
        0,
        "every version has its audit event"
    );
    let rows: Vec<(String, i64, i64, Option<i64>)> = sqlx::query_as(
        "SELECT c.serial, COUNT(*), MAX(c.version), a.version FROM coefficient_sets c \
         LEFT JOIN active_versions a ON a.serial = c.serial GROUP BY c.serial, a.version",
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
}

/// Uploads of new sessions back to back through `base`, for `serial`; every 201 is sent on
/// `acks` as (serial, version, session). Ends at the first request without a 201, true if it
/// got no answer at all (the server went away in the middle of it).
fn uploader(
    client: reqwest::Client,
    base: String,
    serial: String,
    seed: u64,
    acks: tokio::sync::mpsc::UnboundedSender<(String, i64, i64)>,
) -> tokio::task::JoinHandle<bool> {
    tokio::spawn(async move {
        for i in 0.. {
            let r = client
                .post(format!("{base}/devices/{serial}/sessions"))
                .header("content-type", "text/csv")
                .body(session_csv(seed + i))
                .send()
                .await;
            let Ok(r) = r else { return true };
            if r.status() != 201 {
                return false;
            }
            let v: serde_json::Value = r.json().await.unwrap_or_default();
            if let (Some(version), Some(session)) =
                (v["version"].as_i64(), v["session_id"].as_i64())
                && acks.send((serial.clone(), version, session)).is_err()
            {
                return false;
            }
        }
        false
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_killed_mid_upload_loses_nothing_acknowledged_and_leaves_nothing_half_written() {
    let Some(Pair {
        dir,
        database,
        station,
        admin,
        mut a,
        b,
    }) = pair().await
    else {
        return;
    };
    let (acks, mut acked_rx) = tokio::sync::mpsc::unbounded_channel();
    // Two uploaders on A (one shares its device with B's uploader), one on B.
    let on_a = [
        uploader(station.clone(), a.api(""), "KILL-A".into(), 0, acks.clone()),
        uploader(
            station.clone(),
            a.api(""),
            "KILL-AB".into(),
            1_000,
            acks.clone(),
        ),
    ];
    let on_b = uploader(
        station.clone(),
        b.api(""),
        "KILL-AB".into(),
        2_000,
        acks.clone(),
    );
    drop(acks);
    let mut acked = Vec::new();
    while acked.iter().filter(|(s, _, _)| s != "KILL-AB").count() < 3 {
        let ack = tokio::time::timeout(crate::support::HANG, acked_rx.recv())
            .await
            .expect("uploads hang")
            .expect("the uploaders stopped early");
        acked.push(ack);
    }
    a.sigkill();
    let mut cut = 0;
    for t in on_a {
        cut += usize::from(t.await.unwrap());
    }
    // Both of A's uploaders send back to back, so the kill falls inside an upload; if it fell
    // between two, the test would prove nothing about a crash mid-upload.
    assert!(cut >= 1, "no upload was in flight at the SIGKILL");
    // B goes on serving the device A shared with it: two more of its uploads after the kill.
    let after_kill = acked.len();
    while acked.len() < after_kill + 2 {
        let ack = tokio::time::timeout(crate::support::HANG, acked_rx.recv())
            .await
            .expect("B's uploads hang after A was killed")
            .expect("B's uploader stopped");
        acked.push(ack);
    }
    on_b.abort();
    let _ = on_b.await;
    while let Ok(ack) = acked_rx.try_recv() {
        acked.push(ack);
    }
    for (serial, version, session) in &acked {
        let r = admin
            .get(b.api(&format!(
                "/devices/{serial}/coefficients/versions/{version}"
            )))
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
    assert_consistent(&database).await;
    // A comes back and goes on numbering after what B stored meanwhile.
    let a = Served::start_in(dir.path(), &database, &[]).await;
    let before = acked.iter().filter(|(s, _, _)| s == "KILL-AB").count() as i64;
    let next = upload(&station, &a, "KILL-AB", 9_999).await;
    assert!(next > before, "version {next} after {before} acknowledged");
    assert_consistent(&database).await;
    eprintln!("acknowledged: {}", acked.len());
}

/// A PostgreSQL cluster of the test's own, which it may stop and start: initdb into a temp
/// dir, as the `postgres` user when run as root (as scripts/with-postgres.sh does).
struct Cluster {
    dir: tempfile::TempDir,
    bindir: PathBuf,
    port: u16,
}

impl Cluster {
    fn bindir() -> PathBuf {
        if let Some(dir) = std::env::var_os("PG_BINDIR") {
            return PathBuf::from(dir);
        }
        let mut dirs: Vec<PathBuf> = std::fs::read_dir("/usr/lib/postgresql")
            .expect("PostgreSQL under /usr/lib/postgresql (or PG_BINDIR)")
            .filter_map(|e| e.ok().map(|e| e.path().join("bin")))
            .filter(|d| d.join("initdb").exists())
            .collect();
        dirs.sort();
        dirs.pop()
            .expect("an initdb under /usr/lib/postgresql/*/bin")
    }

    fn command(&self, program: &str) -> std::process::Command {
        let path = self.bindir.join(program);
        // SAFETY: getuid has no preconditions.
        if unsafe { libc::getuid() } == 0 {
            let mut c = std::process::Command::new("runuser");
            c.args(["-u", "postgres", "--"]).arg(path);
            c
        } else {
            std::process::Command::new(path)
        }
    }

    fn run(&self, mut command: std::process::Command, what: &str) {
        let out = command.output().unwrap_or_else(|e| panic!("{what}: {e}"));
        assert!(
            out.status.success(),
            "{what}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    fn data(&self) -> PathBuf {
        self.dir.path().join("data")
    }

    fn new() -> Cluster {
        let dir = tempfile::TempDir::new().unwrap();
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let cluster = Cluster {
            dir,
            bindir: Cluster::bindir(),
            port,
        };
        std::fs::create_dir(cluster.data()).unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(cluster.dir.path(), std::fs::Permissions::from_mode(0o755))
            .unwrap();
        // SAFETY: getuid has no preconditions.
        if unsafe { libc::getuid() } == 0 {
            let mut chown = std::process::Command::new("chown");
            chown
                .arg("postgres")
                .arg(cluster.dir.path())
                .arg(cluster.data());
            cluster.run(chown, "chown postgres");
        }
        let mut initdb = cluster.command("initdb");
        initdb.arg("-D").arg(cluster.data()).args([
            "-U",
            "postgres",
            "--auth=trust",
            "--encoding=UTF8",
        ]);
        cluster.run(initdb, "initdb");
        cluster.start();
        cluster
    }

    fn start(&self) {
        let mut start = self.command("pg_ctl");
        start
            .arg("-D")
            .arg(self.data())
            .arg("-l")
            .arg(self.dir.path().join("postgres.log"))
            .args(["-w", "-t", "60", "-o"])
            .arg(format!(
                "-p {} -k {} -c listen_addresses=127.0.0.1 -c fsync=off",
                self.port,
                self.dir.path().display()
            ))
            .arg("start");
        self.run(start, "pg_ctl start");
    }

    /// A fast shutdown: sessions are ended, transactions in flight rolled back.
    fn stop(&self) {
        let mut stop = self.command("pg_ctl");
        stop.arg("-D")
            .arg(self.data())
            .args(["-m", "fast", "-w", "stop"]);
        self.run(stop, "pg_ctl stop");
    }

    fn url(&self) -> String {
        format!("postgres://postgres@127.0.0.1:{}/postgres", self.port)
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let mut stop = self.command("pg_ctl");
        stop.arg("-D")
            .arg(self.data())
            .args(["-m", "immediate", "-w", "stop"]);
        let _ = stop.output();
    }
}

/// A replica started while PostgreSQL is down (as in a compose file whose database's health
/// check passed early) waits for it, for `--database-wait`, and serves once it is up; a
/// database that does not exist is not worth waiting for, and fails start-up at once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_started_before_postgresql_waits_for_it_and_a_wrong_database_fails_at_once() {
    if skipped() {
        return;
    }
    let cluster = Cluster::new();
    cluster.stop();
    let dir = tempfile::TempDir::new().unwrap();
    let database = cluster.url();
    let starting = {
        let (dir, database) = (dir.path().to_path_buf(), database.clone());
        tokio::spawn(async move {
            Served::start_in(&dir, &database, &["--database-wait", "600s"]).await
        })
    };
    // Long enough for a server that does not wait to have exited (its log would close and
    // `Served::start` panic); the warning checked below shows that it did wait.
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert!(
        !starting.is_finished(),
        "the replica did not serve without its database"
    );
    cluster.start();
    let served = starting
        .await
        .expect("the replica serves once PostgreSQL is up");
    assert!(
        served.logs().iter().any(|v| v["fields"]["message"]
            == "the database server is not taking connections yet"
            || v["message"] == "the database server is not taking connections yet"),
        "the replica said it was waiting: {:?}",
        served.logs()
    );
    let ready = reqwest::get(served.url("/readyz")).await.unwrap();
    assert_eq!(ready.status(), 200);

    let wrong = format!(
        "postgres://postgres@127.0.0.1:{}/no_such_database",
        cluster.port
    );
    let key = dir.path().join("gyrocal-signing.key");
    let mut child = std::process::Command::new(crate::support::BIN)
        .args(["serve", "--listen", "127.0.0.1:0", "--database", &wrong])
        .args(["--database-wait", "600s", "--signing-key"])
        .arg(&key)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Far inside the 600 s it would wait for a server that is not up.
    let deadline = Instant::now() + crate::support::HANG;
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!(
                "a wrong database did not fail start-up within {:?}",
                crate::support::HANG
            );
        }
        // Polling the process state: the event is its exit, this only paces the checks.
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("no_such_database") && stderr.contains("does not exist"),
        "PostgreSQL's reason is given: {stderr}"
    );
}

/// One answer seen under load.
#[derive(Debug)]
struct Seen {
    kind: &'static str,
    started: Instant,
    finished: Instant,
    /// 0: no answer (the connection failed).
    status: u16,
    problem_json: bool,
    retry_after: bool,
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_postgresql_stopped_under_load_writes_get_503_and_it_recovers_by_itself() {
    if skipped() {
        return;
    }
    let cluster = Cluster::new();
    let dir = tempfile::TempDir::new().unwrap();
    let database = cluster.url();
    let station = client_with(&create_token_cli(&database, "station", "station-1"));
    let device = client_with(&device_token(&database));
    let (a, b) = two_replicas(dir.path(), &database).await;
    for (n, server) in [&a, &b].into_iter().enumerate() {
        let serial = format!("CACHED-{n}");
        upload(&station, server, &serial, n as u64).await;
        // Cached by the replica (and the device token's lookup with it).
        assert_eq!(fetch(&device, server, &serial, None).await.0, 200);
    }

    let seen: Arc<Mutex<Vec<Seen>>> = Arc::default();
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut load = Vec::new();
    for (n, server) in [&a, &b].into_iter().enumerate() {
        let jobs: [(&'static str, reqwest::Client, String); 3] = [
            (
                "upload",
                station.clone(),
                server.api(&format!("/devices/LOAD-{n}/sessions")),
            ),
            (
                "fetch",
                device.clone(),
                server.api(&format!("/devices/CACHED-{n}/coefficients")),
            ),
            ("readyz", reqwest::Client::new(), server.url("/readyz")),
        ];
        for (kind, client, url) in jobs {
            let (seen, stop) = (seen.clone(), stop.clone());
            load.push(tokio::spawn(async move {
                let mut seed = 10_000 * (n as u64 + 1);
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    let started = Instant::now();
                    let request = if kind == "upload" {
                        seed += 1;
                        client
                            .post(&url)
                            .header("content-type", "text/csv")
                            .body(session_csv(seed))
                    } else {
                        client.get(&url)
                    };
                    let r = request.timeout(crate::support::HANG).send().await;
                    let finished = Instant::now();
                    let entry = match r {
                        Ok(r) => Seen {
                            kind,
                            started,
                            finished,
                            status: r.status().as_u16(),
                            problem_json: r
                                .headers()
                                .get("content-type")
                                .is_some_and(|v| v.as_bytes() == b"application/problem+json"),
                            retry_after: r.headers().contains_key("retry-after"),
                        },
                        Err(_) => Seen {
                            kind,
                            started,
                            finished,
                            status: 0,
                            problem_json: false,
                            retry_after: false,
                        },
                    };
                    seen.lock().unwrap().push(entry);
                    // Paces the probes and fetches only (uploads run back to back), so that
                    // they do not take the two cores from the fits.
                    match kind {
                        "readyz" => tokio::time::sleep(Duration::from_millis(200)).await,
                        "fetch" => tokio::time::sleep(Duration::from_millis(20)).await,
                        _ => {}
                    }
                }
            }));
        }
    }
    // Load before the outage, then PostgreSQL away for ten seconds.
    tokio::time::sleep(Duration::from_secs(3)).await;
    cluster.stop();
    let stopped = Instant::now();
    tokio::time::sleep(Duration::from_secs(10)).await;
    let restarting = Instant::now();
    cluster.start();
    let started = Instant::now();
    // Recovered by itself: uploads answered 201 and readiness 200 on both replicas, for
    // requests started after the database was back.
    let recovered = |seen: &[Seen], kind: &str, status: u16| {
        seen.iter()
            .filter(|s| s.kind == kind && s.started > started && s.status == status)
            .count()
            >= 2
    };
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        {
            let seen = seen.lock().unwrap();
            if recovered(&seen, "upload", 201) && recovered(&seen, "readyz", 200) {
                break;
            }
        }
        assert!(
            Instant::now() < deadline,
            "not recovered 60 s after PostgreSQL came back"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for t in load {
        t.await.unwrap();
    }
    let seen = Arc::try_unwrap(seen).unwrap().into_inner().unwrap();
    let during = |s: &Seen| s.started >= stopped && s.finished <= restarting;
    let tally = |kind: &str, status: u16, pick: &dyn Fn(&Seen) -> bool| {
        seen.iter()
            .filter(|s| s.kind == kind && s.status == status && pick(s))
            .count()
    };
    eprintln!(
        "during the outage: uploads 503 {}, fetches 200 {} / 503 {}, readyz 503 {}; in all {} \
         answers",
        tally("upload", 503, &during),
        tally("fetch", 200, &during),
        tally("fetch", 503, &during),
        tally("readyz", 503, &during),
        seen.len()
    );
    for s in &seen {
        let allowed: &[u16] = match s.kind {
            "upload" => &[201, 503],
            "fetch" => &[200, 503],
            _ => &[200, 503],
        };
        assert!(allowed.contains(&s.status), "{s:?}: no other answer");
        if s.status == 503 {
            assert!(s.problem_json, "{s:?}: a 503 is problem+json");
            if s.kind == "upload" {
                assert!(s.retry_after, "{s:?}: a refused write says when to retry");
            }
        }
        if during(s) && s.kind != "fetch" {
            assert_eq!(
                s.status, 503,
                "{s:?}: no write or readiness without the database"
            );
        }
    }
    assert!(tally("upload", 503, &during) >= 2, "uploads were refused");
    assert!(tally("readyz", 503, &during) >= 2, "readiness failed");
    // The feed is lost with the database: from then on a replica does not answer from its
    // cache (issue 18: it cannot hear changes, and another replica may still reach the
    // database), so fetches read the database and get 503 like everything else. None begun
    // later than the feed's bound into the outage is answered from the cache.
    let bound = gyrocal::store::changes::BOUND;
    for s in seen
        .iter()
        .filter(|s| s.kind == "fetch" && during(s) && s.started >= stopped + bound)
    {
        assert_eq!(s.status, 503, "{s:?}: a fetch answered from a deaf cache");
    }
    assert!(
        tally("fetch", 503, &during) >= 2,
        "fetches read the database"
    );
    for server in [&a, &b] {
        assert!(
            server
                .logs()
                .iter()
                .all(|v| v["fields"]["message"] != "internal error"
                    && v["message"] != "internal error"),
            "no internal error logged"
        );
    }
    let mut a = a;
    let mut b = b;
    for server in [&mut a, &mut b] {
        assert!(
            server.child.try_wait().unwrap().is_none(),
            "the replica is still running (no panic, no exit)"
        );
    }
    assert_consistent(&database).await;
    eprintln!(
        "PostgreSQL stopped {} ms, recovered {} ms after it started",
        restarting.duration_since(stopped).as_millis(),
        started.elapsed().as_millis()
    );
}

/// A client that does not follow redirects (the dashboard answers "not signed in" with one).
fn browser() -> reqwest::Client {
    reqwest::Client::builder()
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .unwrap()
}

/// Signs in on `server` with `token`; the cookie pair (`gyrocal_session=<id>`) it sets.
async fn sign_in(server: &Served, token: &str) -> String {
    let r = browser()
        .post(server.url("/ui/login"))
        // A token is `gyc_` and hex digits: nothing to percent-encode.
        .header("content-type", "application/x-www-form-urlencoded")
        .body(format!("token={token}"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 303, "sign-in on {}", server.addr);
    let set_cookie = r.headers()["set-cookie"].to_str().unwrap();
    set_cookie.split(';').next().unwrap().to_string()
}

/// The status and body of a dashboard page on `server` with `cookie`.
async fn page(server: &Served, cookie: &str, path: &str) -> (u16, String) {
    let r = browser()
        .get(server.url(path))
        .header("cookie", cookie)
        .send()
        .await
        .unwrap();
    (r.status().as_u16(), r.text().await.unwrap())
}

/// The CSRF token of a signed-in page (its sign-out form's hidden field).
fn csrf_of(body: &str) -> String {
    let at = body.find(r#"name="csrf" value=""#).expect("a CSRF field") + 19;
    body[at..at + 64].to_string()
}

#[tokio::test]
async fn a_browser_signed_in_through_one_replica_is_signed_in_on_every_replica_until_it_ends() {
    if skipped() {
        return;
    }
    let dir = tempfile::TempDir::new().unwrap();
    let database = crate::support::test_database(dir.path()).await;
    let qa = create_token_cli(&database, "qa", "qa-1");
    let (a, b) = two_replicas(dir.path(), &database).await;

    let cookie = sign_in(&a, &qa).await;
    let (status, on_a) = page(&a, &cookie, "/ui/").await;
    assert_eq!(status, 200);
    let (status, on_b) = page(&b, &cookie, "/ui/").await;
    assert_eq!(status, 200, "the other replica knows the session");
    assert_eq!(
        csrf_of(&on_a),
        csrf_of(&on_b),
        "one session, one CSRF token"
    );
    // A made-up session id is no session on either replica.
    let made_up = format!("gyrocal_session={}", "0".repeat(64));
    for server in [&a, &b] {
        assert_eq!(page(server, &made_up, "/ui/").await.0, 303);
    }
    // The database holds the id's SHA-256, not the id.
    let id = cookie.strip_prefix("gyrocal_session=").unwrap();
    let pool = sqlx::PgPool::connect(&database).await.unwrap();
    let stored: Vec<String> = sqlx::query_scalar("SELECT id_sha256 FROM ui_sessions")
        .fetch_all(&pool)
        .await
        .unwrap();
    assert_eq!(stored, [gyrocal::auth::token_hash(id)]);

    // Signed out through B: signed out on A too.
    let r = browser()
        .post(b.url("/ui/logout"))
        .header("cookie", &cookie)
        .header("content-type", "application/x-www-form-urlencoded")
        .body(format!("csrf={}", csrf_of(&on_b)))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 303);
    assert_eq!(page(&a, &cookie, "/ui/").await.0, 303);
    assert_eq!(page(&b, &cookie, "/ui/").await.0, 303);

    // An expired session is no session (expiry is the database's row, read on every page).
    let again = sign_in(&b, &qa).await;
    assert_eq!(page(&a, &again, "/ui/").await.0, 200);
    sqlx::query("UPDATE ui_sessions SET expires_at = '2000-01-01T00:00:00.000Z'")
        .execute(&pool)
        .await
        .unwrap();
    assert_eq!(page(&a, &again, "/ui/").await.0, 303);

    // Revoking the token ends its sessions on every replica at once.
    let third = sign_in(&a, &qa).await;
    assert_eq!(page(&b, &third, "/ui/").await.0, 200);
    let out = crate::support::token_cli(&database, &["revoke", "qa-1"]);
    assert!(out.status.success());
    assert_eq!(page(&a, &third, "/ui/").await.0, 303);
    assert_eq!(page(&b, &third, "/ui/").await.0, 303);
    pool.close().await;
}
