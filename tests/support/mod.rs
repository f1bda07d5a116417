//! Test harness: a real server on 127.0.0.1:0 over a real SQLite file in a temp dir, or, when
//! `GYROCAL_TEST_POSTGRES` names a PostgreSQL cluster (`scripts/with-postgres.sh` sets it), over
//! a fresh database of its own on that cluster.
#![allow(dead_code)]

use gyrocal::auth::Role;
use gyrocal::calib::simulator::{DeviceModel, SessionPlan, simulate};
use gyrocal::ingest::{CsvColumns, write_csv};
use gyrocal::server::{Server, ServerConfig};
use gyrocal::store::Repository;
use std::net::SocketAddr;
use std::sync::Arc;
use tempfile::TempDir;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

pub struct TestApp {
    pub addr: SocketAddr,
    /// Sends the admin token `test-admin` with every request.
    pub client: reqwest::Client,
    /// A client without a token.
    pub anonymous: reqwest::Client,
    /// The database, opened a second time as the CLI does (for creating tokens).
    pub repo: Arc<dyn Repository>,
    pub dir: TempDir,
    pub database: String,
    shutdown: oneshot::Sender<()>,
    handle: JoinHandle<()>,
}

impl TestApp {
    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    pub fn api(&self, path: &str) -> String {
        self.url(&format!("/api/v1{path}"))
    }

    /// Creates a token the way `gyrocal token create` does and returns it.
    pub async fn token(&self, role: Role, name: &str, serial_prefix: Option<&str>) -> String {
        gyrocal::cli::token::create_token(&*self.repo, role, name, serial_prefix)
            .await
            .expect("token created")
            .0
    }

    /// A client sending a new token of `role` named `name`.
    pub async fn client_as(&self, role: Role, name: &str) -> reqwest::Client {
        client_with(&self.token(role, name, None).await)
    }

    /// Stops the server gracefully (closing the database) and gives back its directory.
    pub async fn stop(self) -> TempDir {
        self.repo.close().await;
        let _ = self.shutdown.send(());
        self.handle.await.expect("server task");
        self.dir
    }

    pub async fn upload_csv(&self, serial: &str, body: Vec<u8>, query: &str) -> reqwest::Response {
        self.client
            .post(self.api(&format!("/devices/{serial}/sessions{query}")))
            .header("content-type", "text/csv")
            .body(body)
            .send()
            .await
            .expect("request")
    }

    /// Uploads `body` for `serial` and returns the created result (asserting 201).
    pub async fn upload_created(&self, serial: &str, body: Vec<u8>) -> serde_json::Value {
        let r = self.upload_csv(serial, body, "").await;
        assert_eq!(r.status(), 201, "upload for {serial}");
        r.json().await.expect("json")
    }

    /// `POST /api/v1/sessions/{id}/fit`, the refit URL of an upload's result.
    pub fn refit_url(&self, upload: &serde_json::Value) -> String {
        self.api(&format!("/sessions/{}/fit", upload["session_id"]))
    }

    /// `GET /api/v1{path}` with the admin client.
    pub async fn get(&self, path: &str) -> reqwest::Response {
        self.client
            .get(self.api(path))
            .send()
            .await
            .expect("request")
    }

    pub async fn json(&self, path: &str) -> serde_json::Value {
        let r = self.get(path).await;
        assert_eq!(r.status(), 200, "GET {path}");
        r.json().await.expect("json")
    }

    /// The device fetch of `serial`'s active set with `If-None-Match: etag`.
    pub async fn fetch_if_none_match(&self, serial: &str, etag: &str) -> reqwest::Response {
        self.client
            .get(self.api(&format!("/devices/{serial}/coefficients")))
            .header("if-none-match", etag)
            .send()
            .await
            .expect("request")
    }

    /// How many coefficient-set versions `serial` has.
    pub async fn version_count(&self, serial: &str) -> usize {
        let versions = self
            .json(&format!("/devices/{serial}/coefficients/versions"))
            .await;
        versions.as_array().expect("a list of versions").len()
    }
}

pub async fn spawn_app() -> TestApp {
    spawn_app_in(
        TempDir::new().expect("tempdir"),
        gyrocal::http::DEFAULT_BODY_LIMIT,
    )
    .await
}

pub async fn spawn_app_in(dir: TempDir, body_limit: usize) -> TestApp {
    let database = test_database(dir.path()).await;
    let mut config = ServerConfig::new("127.0.0.1:0".parse().expect("addr"), database.clone());
    config.body_limit = body_limit;
    // Where a SQLite database keeps it by default, whatever the backend.
    config.signing_key = Some(dir.path().join("gyrocal-signing.key"));
    let server = Server::bind(&config).await.expect("server binds");
    let addr = server.local_addr().expect("addr");
    let repo = gyrocal::store::connect(&database).await.expect("database");
    // `test-admin`; on a database reused after a restart, `test-admin-2`, ...
    let mut admin = None;
    for n in 1..100 {
        let name = match n {
            1 => "test-admin".to_string(),
            n => format!("test-admin-{n}"),
        };
        if let Ok((token, _)) =
            gyrocal::cli::token::create_token(&*repo, Role::Admin, &name, None).await
        {
            admin = Some(token);
            break;
        }
    }
    let admin = admin.expect("admin token");
    let (shutdown, rx) = oneshot::channel::<()>();
    let handle = tokio::spawn(async move {
        server
            .run(async {
                let _ = rx.await;
            })
            .await
            .expect("server runs");
    });
    TestApp {
        addr,
        client: client_with(&admin),
        anonymous: reqwest::Client::new(),
        repo,
        dir,
        database,
        shutdown,
        handle,
    }
}

/// The PostgreSQL cluster the suite runs against (`GYROCAL_TEST_POSTGRES`, an admin URL), if any.
pub fn test_postgres() -> Option<String> {
    std::env::var("GYROCAL_TEST_POSTGRES")
        .ok()
        .filter(|url| !url.is_empty())
}

/// True, after saying why, when the suite runs against PostgreSQL: for the tests that are about
/// SQLite itself (its file, its backup, its locking).
pub fn skip_on_postgres(reason: &str) -> bool {
    let skip = test_postgres().is_some();
    if skip {
        eprintln!("skipped on PostgreSQL (GYROCAL_TEST_POSTGRES is set): {reason}");
    }
    skip
}

/// The database of an app in `dir`: its SQLite file, or on PostgreSQL a fresh database
/// `test_<random>` of its own, created on the cluster; the name is kept in `dir`, so an app
/// started again in the same directory finds its data, as with SQLite.
pub async fn test_database(dir: &std::path::Path) -> String {
    use sqlx::Connection;
    let Some(admin) = test_postgres() else {
        return format!("sqlite://{}", dir.join("gyrocal.db").display());
    };
    let (cluster, _) = admin
        .rsplit_once('/')
        .expect("GYROCAL_TEST_POSTGRES is postgres://user@host:port/database");
    let kept = dir.join("postgres-database");
    if let Ok(name) = std::fs::read_to_string(&kept) {
        return format!("{cluster}/{name}");
    }
    let mut random = [0u8; 8];
    getrandom::fill(&mut random).expect("random database name");
    let name = format!("test_{}", u64::from_le_bytes(random));
    let mut connection = sqlx::postgres::PgConnection::connect(&admin)
        .await
        .expect("the PostgreSQL cluster of GYROCAL_TEST_POSTGRES answers");
    // The name is made here of digits only: nothing to quote.
    sqlx::query(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
        .execute(&mut connection)
        .await
        .expect("CREATE DATABASE");
    connection.close().await.expect("close");
    std::fs::write(&kept, &name).expect("database name kept");
    format!("{cluster}/{name}")
}

/// A client that sends `Authorization: Bearer <token>` with every request.
pub fn client_with(token: &str) -> reqwest::Client {
    let mut headers = reqwest::header::HeaderMap::new();
    headers.insert(
        reqwest::header::AUTHORIZATION,
        format!("Bearer {token}").parse().expect("header"),
    );
    reqwest::Client::builder()
        .default_headers(headers)
        .build()
        .expect("client")
}

/// A small simulated session (61 rates x 3 axes x 100 samples) as CSV; `seed` varies the noise.
pub fn session_csv(seed: u64) -> Vec<u8> {
    session_csv_with(seed, 100)
}

pub fn session_csv_with(seed: u64, samples_per_step: usize) -> Vec<u8> {
    let plan = SessionPlan {
        seed,
        samples_per_step,
        ..SessionPlan::default()
    };
    let mut out = Vec::new();
    write_csv(
        &mut out,
        simulate(&DeviceModel::paper(), &plan),
        CsvColumns {
            time: false,
            temperature: false,
            ..CsvColumns::default()
        },
    )
    .expect("csv");
    out
}

pub fn assert_problem(status: u16, headers: &reqwest::header::HeaderMap, body: &serde_json::Value) {
    assert_eq!(
        headers.get("content-type").and_then(|v| v.to_str().ok()),
        Some("application/problem+json"),
        "problem content type; body {body}"
    );
    assert_eq!(body["status"], status, "{body}");
    for field in ["type", "title", "detail", "instance"] {
        assert!(body[field].is_string(), "problem has {field}: {body}");
    }
}
