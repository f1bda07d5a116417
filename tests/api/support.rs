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
    /// The server's own service (the one its handlers call: same cache, same fit pool).
    pub service: Arc<gyrocal::service::Service>,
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
        gyrocal::service::tokens::Tokens::new(&*self.repo)
            .create_for(role, name, serial_prefix)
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

    /// `PUT /api/v1/models/{model}` as the admin: registers `model` (idempotent).
    pub async fn register_model(&self, model: &str) -> reqwest::Response {
        register_model_at(&self.client, &self.api("/models"), model).await
    }

    /// Uploads `body` for `serial` with `query`, first registering the model the query names
    /// (`model=`), as an admin does before a station uploads for a model: an upload naming an
    /// unregistered model is refused (422), which tests of that upload directly.
    pub async fn upload_csv(&self, serial: &str, body: Vec<u8>, query: &str) -> reqwest::Response {
        // A model the label rule refuses is not registered: the upload's answer says why.
        for model in query_models(query) {
            self.register_model(&model).await;
        }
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
    spawn_app_with(dir, |config| config.body_limit = body_limit).await
}

/// [`spawn_app_in`] with the server's configuration as `configure` leaves it.
pub async fn spawn_app_with(dir: TempDir, configure: impl FnOnce(&mut ServerConfig)) -> TestApp {
    let database = test_database(dir.path()).await;
    let mut config = ServerConfig::new("127.0.0.1:0".parse().expect("addr"), database.clone());
    configure(&mut config);
    // Where a SQLite database keeps it by default, whatever the backend.
    config.signing_key = Some(dir.path().join("gyrocal-signing.key"));
    let server = Server::bind(&config).await.expect("server binds");
    let addr = server.local_addr().expect("addr");
    let service = server.service();
    let repo = gyrocal::store::connect(&database).await.expect("database");
    // `test-admin`; on a database reused after a restart, `test-admin-2`, ...
    let mut admin = None;
    for n in 1..100 {
        let name = match n {
            1 => "test-admin".to_string(),
            n => format!("test-admin-{n}"),
        };
        if let Ok((token, _)) = gyrocal::service::tokens::Tokens::new(&*repo)
            .create_for(Role::Admin, &name, None)
            .await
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
        service,
        dir,
        database,
        shutdown,
        handle,
    }
}

/// A dashboard sign-in of a new token of `role` named `name`: its cookie.
pub struct UiSession {
    client: reqwest::Client,
    cookie: String,
}

pub async fn ui_session(app: &TestApp, role: Role, name: &str) -> UiSession {
    let token = app.token(role, name, None).await;
    let client = reqwest::Client::builder()
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .expect("client");
    let r = client
        .post(app.url("/ui/login"))
        .header("content-type", "application/x-www-form-urlencoded")
        .body(format!("token={token}"))
        .send()
        .await
        .expect("sign-in");
    assert_eq!(r.status(), 303, "{role} signs in");
    let cookie = r.headers()["set-cookie"]
        .to_str()
        .expect("cookie")
        .split(';')
        .next()
        .expect("name=value")
        .to_string();
    UiSession { client, cookie }
}

impl UiSession {
    /// The page at `path` (asserting 200).
    pub async fn page(&self, app: &TestApp, path: &str) -> String {
        let r = self
            .client
            .get(app.url(path))
            .header("cookie", &self.cookie)
            .send()
            .await
            .expect("GET");
        assert_eq!(r.status(), 200, "{path}");
        r.text().await.expect("body")
    }
}

/// `PUT {models}/{model}` with `client` (an admin's): registers `model`; `models` is the URL of
/// `/api/v1/models`.
pub async fn register_model_at(
    client: &reqwest::Client,
    models: &str,
    model: &str,
) -> reqwest::Response {
    let mut url = reqwest::Url::parse(models).expect("models URL");
    url.path_segments_mut().expect("a base URL").push(model);
    client.put(url).send().await.expect("request")
}

/// The models a query string (`?a=b&model=MG-300`) names, percent-decoded; none where the query
/// does not decode as UTF-8 (a test of that sends it as it is).
pub fn query_models(query: &str) -> Vec<String> {
    let Ok(url) = reqwest::Url::parse(&format!("http://x/{query}")) else {
        return Vec::new();
    };
    url.query_pairs()
        .filter(|(k, v)| k == "model" && !v.is_empty() && !v.contains('\u{FFFD}'))
        .map(|(_, v)| v.into_owned())
        .collect()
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

/// The database at `url` (from [`test_database`]) with the migrations applied up to and with
/// `sqlite_version` (SQLite) or `postgres_version` (PostgreSQL), then the statements that
/// `rows(on_postgres)` gives run on it: a schema and its rows as they were before a later
/// migration, which opening the store then applies.
pub async fn database_before(
    url: &str,
    sqlite_version: i64,
    postgres_version: i64,
    rows: impl Fn(bool) -> String,
) {
    if test_postgres().is_some() {
        let pool = sqlx::PgPool::connect(url).await.unwrap();
        sqlx::migrate!("./migrations/postgres")
            .run_to(postgres_version, &pool)
            .await
            .unwrap();
        sqlx::raw_sql(sqlx::AssertSqlSafe(rows(true)))
            .execute(&pool)
            .await
            .unwrap();
        pool.close().await;
    } else {
        let options = url
            .parse::<sqlx::sqlite::SqliteConnectOptions>()
            .unwrap()
            .create_if_missing(true);
        let pool = sqlx::SqlitePool::connect_with(options).await.unwrap();
        sqlx::migrate!("./migrations/sqlite")
            .run_to(sqlite_version, &pool)
            .await
            .unwrap();
        sqlx::raw_sql(sqlx::AssertSqlSafe(rows(false)))
            .execute(&pool)
            .await
            .unwrap();
        pool.close().await;
    }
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
    client_builder_with(token).build().expect("client")
}

/// A client builder that sends `token` as the bearer token on every request.
pub fn client_builder_with(token: &str) -> reqwest::ClientBuilder {
    let mut headers = reqwest::header::HeaderMap::new();
    headers.insert(
        reqwest::header::AUTHORIZATION,
        format!("Bearer {token}").parse().expect("header"),
    );
    reqwest::Client::builder().default_headers(headers)
}

/// A small simulated session (61 rates x 3 axes x 100 samples) as CSV; `seed` varies the noise.
pub fn session_csv(seed: u64) -> Vec<u8> {
    session_csv_with(seed, 100)
}

pub fn session_csv_with(seed: u64, samples_per_step: usize) -> Vec<u8> {
    device_csv(
        &DeviceModel::paper(),
        &SessionPlan {
            seed,
            samples_per_step,
            ..SessionPlan::default()
        },
    )
}

/// `device` run through `plan`, as CSV with five decimals a value.
pub fn device_csv(device: &DeviceModel, plan: &SessionPlan) -> Vec<u8> {
    let mut out = Vec::new();
    write_csv(
        &mut out,
        simulate(device, plan),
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

/// The `gyrocal` binary under test.
pub const BIN: &str = env!("CARGO_BIN_EXE_gyrocal");

/// A `sqlite://` URL for `gyrocal.db` in `dir`.
pub fn database_in(dir: &std::path::Path) -> String {
    format!("sqlite://{}", dir.join("gyrocal.db").display())
}

/// Runs `gyrocal token ARGS --database DATABASE` as a user would, in another process.
pub fn token_cli(database: &str, args: &[&str]) -> std::process::Output {
    std::process::Command::new(BIN)
        .arg("token")
        .args(args)
        .args(["--database", database])
        .output()
        .expect("gyrocal token runs")
}

/// `gyrocal token create --role ROLE --name NAME`: the token, from the last line of stdout.
pub fn create_token_cli(database: &str, role: &str, name: &str) -> String {
    let out = token_cli(database, &["create", "--role", role, "--name", name]);
    assert!(
        out.status.success(),
        "token create: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).expect("utf-8");
    let last = stdout.lines().last().expect("a last line").to_string();
    assert!(last.starts_with("gyc_") && !last.contains(' '), "{stdout}");
    last
}

/// The outer bound of every wait on an event of a child server: long enough that only a hang
/// reaches it on a loaded 2-core machine.
pub const HANG: std::time::Duration = std::time::Duration::from_secs(120);

/// A `gyrocal serve` child process on 127.0.0.1:0 with JSON logs on a pipe, which a thread
/// collects so that a test can wait for a line. Dropped, it is killed (SIGKILL) and reaped.
pub struct Served {
    pub child: std::process::Child,
    pub addr: SocketAddr,
    log: Log,
}

type Log = std::sync::Arc<(std::sync::Mutex<LogState>, tokio::sync::Notify)>;

#[derive(Default)]
struct LogState {
    lines: Vec<String>,
    /// stdout reached its end: the process exited (or closed it).
    closed: bool,
}

impl Served {
    /// [`Served::start`] with `--signing-key DIR/gyrocal-signing.key`: where a SQLite database
    /// in `dir` keeps its key by default, and where a PostgreSQL one (which has no directory of
    /// its own) must be told to keep it. For tests over [`test_database`].
    pub async fn start_in(dir: &std::path::Path, database: &str, extra: &[&str]) -> Served {
        Served::start_in_with_env(dir, database, extra, &[]).await
    }

    /// [`Served::start_in`] with the variables `env` set for the child (only).
    pub async fn start_in_with_env(
        dir: &std::path::Path,
        database: &str,
        extra: &[&str],
        env: &[(&str, &str)],
    ) -> Served {
        let key = dir.join("gyrocal-signing.key");
        let mut args = vec!["--signing-key", key.to_str().expect("a UTF-8 temp dir")];
        args.extend_from_slice(extra);
        Served::start_with_env(database, &args, env).await
    }

    /// Starts `gyrocal serve --database DATABASE EXTRA...` and waits for its "serving" line,
    /// which carries the bound address.
    pub async fn start(database: &str, extra: &[&str]) -> Served {
        Served::start_with_env(database, extra, &[]).await
    }

    /// [`Served::start`] with the variables `env` set for the child (only).
    pub async fn start_with_env(database: &str, extra: &[&str], env: &[(&str, &str)]) -> Served {
        let mut child = std::process::Command::new(BIN)
            .args(["serve", "--listen", "127.0.0.1:0", "--database", database])
            .args(["--log-format", "json"])
            .args(extra)
            .envs(env.iter().copied())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::inherit())
            .spawn()
            .expect("gyrocal serve starts");
        let stdout = child.stdout.take().expect("piped stdout");
        let log: Log = Default::default();
        let writer = log.clone();
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(stdout)
                .lines()
                .map_while(Result::ok)
            {
                writer.0.lock().unwrap().lines.push(line);
                writer.1.notify_waiters();
            }
            writer.0.lock().unwrap().closed = true;
            writer.1.notify_waiters();
        });
        let mut served = Served {
            child,
            addr: "0.0.0.0:0".parse().unwrap(),
            log,
        };
        let line = served
            .wait_for_log(|v| v["message"] == "gyrocal serving" && v["addr"].is_string())
            .await;
        served.addr = line["addr"].as_str().unwrap().parse().expect("an address");
        served
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    pub fn api(&self, path: &str) -> String {
        self.url(&format!("/api/v1{path}"))
    }

    /// Every line logged so far, parsed (lines that are not JSON are skipped).
    pub fn logs(&self) -> Vec<serde_json::Value> {
        let state = self.log.0.lock().unwrap();
        state
            .lines
            .iter()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }

    /// Waits for the first log line (from the start) that `matches`, up to [`HANG`]; panics if
    /// the process closes its output first.
    pub async fn wait_for_log(
        &self,
        matches: impl Fn(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        let wait = async {
            loop {
                let notified = self.log.1.notified();
                tokio::pin!(notified);
                notified.as_mut().enable();
                {
                    let state = self.log.0.lock().unwrap();
                    if let Some(v) = state
                        .lines
                        .iter()
                        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
                        .find(|v| matches(v))
                    {
                        return v;
                    }
                    assert!(
                        !state.closed,
                        "the server's log ended without the line: {:?}",
                        state.lines
                    );
                }
                notified.await;
            }
        };
        tokio::time::timeout(HANG, wait)
            .await
            .unwrap_or_else(|_| panic!("no such log line within {HANG:?}: {:?}", self.logs()))
    }

    /// Sends SIGTERM (graceful shutdown).
    pub fn sigterm(&self) {
        let pid = libc::pid_t::try_from(self.child.id()).expect("a pid");
        // SAFETY: kill(2) with a pid of our own child and a valid signal number.
        assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0, "SIGTERM");
    }

    /// SIGKILL (what `Child::kill` sends on Unix), then reap.
    pub fn sigkill(&mut self) {
        self.child.kill().expect("SIGKILL");
        self.child.wait().expect("reaped");
    }

    /// Waits for the process to exit (up to [`HANG`]) and returns its status.
    pub async fn wait_exit(&mut self) -> std::process::ExitStatus {
        let deadline = std::time::Instant::now() + HANG;
        loop {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                return status;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "the server did not exit within {HANG:?}"
            );
            // Polling the process state: the event is its exit, this only paces the checks.
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        }
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Waits until a new TCP connection to `addr` is refused: every listening socket is closed.
/// Up to [`HANG`]; the connections made while polling are closed at once.
pub async fn wait_until_refused(addr: SocketAddr) {
    let deadline = std::time::Instant::now() + HANG;
    while tokio::net::TcpStream::connect(addr).await.is_ok() {
        assert!(
            std::time::Instant::now() < deadline,
            "{addr} still accepts connections after {HANG:?}"
        );
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
}

/// The public key served at `/api/v1/signing-key` (no token needed).
pub async fn signing_key(base_url: &str) -> [u8; 32] {
    let doc: serde_json::Value = reqwest::get(format!("{base_url}/api/v1/signing-key"))
        .await
        .expect("request")
        .json()
        .await
        .expect("json");
    gyrocal::hex::decode(doc["public_key"].as_str().expect("a public key"))
        .expect("hex")
        .try_into()
        .expect("32 bytes")
}

/// Checks the signature of a fetched coefficient document (`GET .../coefficients`, JSON) the way
/// firmware does, from its fields, and returns its version and coefficient set.
pub fn verify_fetched(
    public_key: &[u8; 32],
    doc: &serde_json::Value,
) -> (u32, gyrocal::calib::coefficients::CoefficientSet) {
    let set: gyrocal::calib::coefficients::CoefficientSet =
        serde_json::from_value(doc["coefficients"].clone()).expect("a coefficient set");
    let version = u32::try_from(doc["version"].as_u64().expect("a version")).expect("u32");
    let fields = gyrocal::firmware::FirmwareSet::from_set(
        doc["serial"].as_str().expect("a serial"),
        version,
        &set,
    );
    let signature: [u8; 64] =
        gyrocal::hex::decode(doc["signature"]["value"].as_str().expect("a signature"))
            .expect("hex")
            .try_into()
            .expect("64 bytes");
    gyrocal::signing::verify_fields(public_key, &fields, &signature)
        .unwrap_or_else(|e| panic!("the signature does not verify ({e:?}): {doc}"));
    (version, set)
}
