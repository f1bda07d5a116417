//! Storage behind a narrow repository interface. Handlers see only [`Repository`]; the SQL of
//! each backend lives in its module alone: SQLite (the embedded default) in [`sqlite`],
//! PostgreSQL in [`postgres`]. [`connect`] picks one from the database URL's scheme.

pub mod backup;
pub mod changes;
pub mod codec;
pub mod postgres;
mod rows;
mod sql;
pub mod sqlite;
pub mod transfer;
mod writes;

use async_trait::async_trait;
use serde::Serialize;
use std::sync::Arc;

pub use codec::StoredRaw;
pub use postgres::PostgresRepository;
pub use sqlite::SqliteRepository;

/// How long a write waits for a lock another connection holds (another process: the CLI, a
/// backup, an operator's `sqlite3` or `psql`) before it fails as [`StoreError::Busy`], which
/// the API answers 503 with `Retry-After`. SQLite's busy timeout and PostgreSQL's `lock_timeout`.
pub const WRITE_BUSY_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(2);

/// The database behind a URL, named by its scheme.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    /// `sqlite:` (e.g. `sqlite://gyrocal.db`, `sqlite::memory:`).
    Sqlite,
    /// `postgres:` or `postgresql:` (e.g. `postgres://user@host:5432/gyrocal`).
    Postgres,
}

impl Backend {
    /// The backend of `url`, by its scheme; another scheme is an error naming the ones known.
    pub fn of(url: &str) -> StoreResult<Backend> {
        let scheme = url.split_once(':').map(|(s, _)| s.to_ascii_lowercase());
        match scheme.as_deref() {
            Some("sqlite") => Ok(Backend::Sqlite),
            Some("postgres" | "postgresql") => Ok(Backend::Postgres),
            // Only the scheme is shown: the rest may hold a password.
            Some(other)
                if other.len() <= 16 && other.chars().all(|c| c.is_ascii_alphanumeric()) =>
            {
                Err(StoreError::Url(format!(
                    "the database URL must start with sqlite:, postgres: or postgresql: (not \
                     {other}:)"
                )))
            }
            _ => Err(StoreError::Url(
                "the database URL must start with sqlite:, postgres: or postgresql:".into(),
            )),
        }
    }
}

/// `url` with any password replaced by `***`, for logs and messages: a PostgreSQL URL may carry
/// one in its user part (`postgres://user:secret@host/db`) or as a `password=` parameter.
pub fn redacted_url(url: &str) -> String {
    let (head, query) = match url.split_once('?') {
        Some((head, query)) => (head, Some(query)),
        None => (url, None),
    };
    let mut out = match head.split_once("://") {
        Some((scheme, rest)) => {
            let (authority, path) = rest.split_at(rest.find('/').unwrap_or(rest.len()));
            let authority = match authority.rsplit_once('@') {
                Some((user_info, host)) => match user_info.split_once(':') {
                    Some((user, _)) => format!("{user}:***@{host}"),
                    None => authority.to_string(),
                },
                None => authority.to_string(),
            };
            format!("{scheme}://{authority}{path}")
        }
        None => head.to_string(),
    };
    if let Some(query) = query {
        let parameters: Vec<String> = query
            .split('&')
            .map(|p| match p.split_once('=') {
                Some((key, _)) if key.eq_ignore_ascii_case("password") => format!("{key}=***"),
                _ => p.to_string(),
            })
            .collect();
        out = format!("{out}?{}", parameters.join("&"));
    }
    out
}

/// Opens the database at `url` with the backend its scheme names, creating (SQLite) and
/// migrating it as needed.
pub async fn connect(url: &str) -> StoreResult<Arc<dyn Repository>> {
    connect_waiting(url, std::time::Duration::ZERO).await
}

/// [`connect`], waiting up to `startup_wait` for a database server that refuses connections or
/// is starting ([`PostgresRepository::connect_waiting`]; a SQLite file has no server to wait
/// for). For `gyrocal serve`, which may start beside its database.
pub async fn connect_waiting(
    url: &str,
    startup_wait: std::time::Duration,
) -> StoreResult<Arc<dyn Repository>> {
    Ok(match Backend::of(url)? {
        Backend::Sqlite => Arc::new(SqliteRepository::connect(url).await?),
        Backend::Postgres => {
            Arc::new(PostgresRepository::connect_waiting(url, startup_wait).await?)
        }
    })
}

/// The storage layer's one error type.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// A uniqueness rule was broken (e.g. the same upload twice racing).
    #[error("conflict: {0}")]
    Conflict(String),
    /// A write would judge a device by another model than the one it has (an upload naming a
    /// different `model`, or the model changed while the fit ran).
    #[error(
        "device {serial} has the model {}; this request gives {}. A device's model is set when \
         the device is first seen, or by an admin (PUT /api/v1/devices/{serial}/model), never by \
         an upload; model names are matched exactly, case included",
        quoted(.device), quoted(.request)
    )]
    ModelConflict {
        serial: String,
        device: Option<String>,
        request: Option<String>,
    },
    /// A new name (a model, a token) that a reader could take for one that exists (the same
    /// confusable skeleton, or the same when lower-cased): nothing written.
    #[error(
        "{what} {name:?} looks like the existing {what} {existing:?} (the same characters to a \
         reader: the same UTS #39 confusable skeleton, or the same when lower-cased); use \
         {existing:?}, or a name that cannot be taken for it"
    )]
    LookAlike {
        what: &'static str,
        name: String,
        existing: String,
    },
    /// The database is locked by another connection (SQLite: SQLITE_BUSY or SQLITE_LOCKED after
    /// the busy timeout; PostgreSQL: `lock_timeout` reached, a serialization failure or a
    /// deadlock), or no connection came free in time: try again later.
    #[error("the database is busy: {0}")]
    Busy(#[source] sqlx::Error),
    /// Other uploads of the device were being written in this process all the while the upload
    /// waited for its turn ([`crate::turns`]): try again later.
    #[error("other uploads of device {serial} kept it busy past {} s", .waited.as_secs())]
    DeviceBusy {
        serial: String,
        waited: std::time::Duration,
    },
    /// The database server cannot be reached or is not taking connections now (PostgreSQL: the
    /// connection broke, the server is shutting down or starting, or has no connection slot
    /// left). Nothing was committed by the failed statement; try again later.
    #[error("the database server is not reachable: {0}")]
    Unreachable(#[source] sqlx::Error),
    /// The database answers but takes no writes (PostgreSQL: a standby in recovery, or
    /// read-only transactions by default).
    #[error("the database takes no writes: {0}")]
    ReadOnly(String),
    #[error("database error: {0}")]
    Database(#[source] sqlx::Error),
    #[error("migration error: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// A stored value breaks the schema's rules (an unknown role or content type, JSON that
    /// does not parse, a hash of the wrong length, a timestamp that is not RFC 3339): the row
    /// is named, the value never replaced by a default. The API answers a generic 500.
    #[error("stored data is corrupt: {table}.{column} of the row with {key}: {reason}")]
    Corrupt {
        table: &'static str,
        column: &'static str,
        /// The row's key, e.g. `id 12` or `serial "GYRO-1" version 3`.
        key: String,
        reason: String,
    },
    /// A stored session inflates past the bound it is read with now (a lower inflated-size
    /// limit than when it was uploaded).
    #[error("session {id} inflates to more than {limit} bytes, the server's inflated-size limit")]
    RawTooLarge { id: i64, limit: u64 },
    /// The database as a whole fails a check (a backup's integrity check, a transfer whose row
    /// counts differ, a retired column still filled).
    #[error("{0}")]
    Inconsistent(String),
    /// A database URL that names no backend, or the wrong one for the command.
    #[error("{0}")]
    Url(String),
    /// What this backend does not do (e.g. `gyrocal backup` of PostgreSQL), and what to use.
    #[error("{0}")]
    Unsupported(String),
    /// The database file the server opened is no longer at its path (moved, deleted, or not a
    /// file any more): a new connection or a restart would not find the data.
    #[error("the database file {} is gone: {source}", .path.display())]
    FileGone {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Another file now stands at the database's path.
    #[error("the database file {} was replaced by another file", .0.display())]
    FileReplaced(std::path::PathBuf),
}

pub type StoreResult<T> = Result<T, StoreError>;

impl From<sqlx::Error> for StoreError {
    fn from(e: sqlx::Error) -> Self {
        match retry_class(&e) {
            Some(Retry::Busy) => StoreError::Busy(e),
            Some(Retry::Unreachable) => StoreError::Unreachable(e),
            None => StoreError::Database(e),
        }
    }
}

/// Why a failed statement may succeed if tried again later.
enum Retry {
    /// A lock or a connection of the pool was not had in time, or the database aborted the
    /// transaction to resolve a conflict.
    Busy,
    /// The connection to the database server is gone or was refused.
    Unreachable,
}

fn retry_class(e: &sqlx::Error) -> Option<Retry> {
    match e {
        sqlx::Error::PoolTimedOut => Some(Retry::Busy),
        sqlx::Error::Database(d) => {
            if let Some(pg) = d.try_downcast_ref::<sqlx::postgres::PgDatabaseError>() {
                postgres_retry_class(pg.code())
            } else {
                sqlite_busy(d.code().as_deref()).then_some(Retry::Busy)
            }
        }
        // SQLite reports its failures as database errors: I/O errors here are a network
        // connection's (PostgreSQL's) breaking.
        sqlx::Error::Io(io) => matches!(
            io.kind(),
            std::io::ErrorKind::ConnectionRefused
                | std::io::ErrorKind::ConnectionReset
                | std::io::ErrorKind::ConnectionAborted
                | std::io::ErrorKind::NotConnected
                | std::io::ErrorKind::BrokenPipe
                | std::io::ErrorKind::UnexpectedEof
                | std::io::ErrorKind::TimedOut
        )
        .then_some(Retry::Unreachable),
        _ => None,
    }
}

/// SQLITE_BUSY (5) or SQLITE_LOCKED (6), in any of their extended forms (the low byte of an
/// extended result code is the primary code).
fn sqlite_busy(code: Option<&str>) -> bool {
    code.and_then(|c| c.parse::<i32>().ok())
        .is_some_and(|code| matches!(code & 0xff, 5 | 6))
}

/// PostgreSQL's SQLSTATEs (Appendix A of its manual) after which the same statement may
/// succeed later.
fn postgres_retry_class(sqlstate: &str) -> Option<Retry> {
    match sqlstate {
        // lock_not_available (lock_timeout), serialization_failure, deadlock_detected.
        "55P03" | "40001" | "40P01" => Some(Retry::Busy),
        // too_many_connections, admin_shutdown, crash_shutdown, cannot_connect_now.
        "53300" | "57P01" | "57P02" | "57P03" => Some(Retry::Unreachable),
        // Class 08: connection exceptions.
        s if s.starts_with("08") => Some(Retry::Unreachable),
        _ => None,
    }
}

fn quoted(model: &Option<String>) -> String {
    match model {
        Some(m) => format!("{m:?}"),
        None => "no model".into(),
    }
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Device {
    pub serial: String,
    pub model: Option<String>,
    pub revision: Option<String>,
    pub first_seen: String,
    pub active_version: Option<i64>,
    pub versions: i64,
    pub sessions: i64,
}

/// A session's metadata (without the raw bytes).
#[derive(Clone, Debug, PartialEq)]
pub struct SessionMeta {
    pub id: i64,
    pub serial: String,
    pub station: Option<String>,
    pub operator: Option<String>,
    pub uploaded_at: String,
    pub content_type: String,
    pub sha256: String,
    pub size_bytes: i64,
    pub row_count: i64,
    pub steps_json: String,
    pub settings_json: String,
    /// Id of the token that uploaded it (`None` for uploads from before access control).
    pub uploaded_by: Option<i64>,
}

/// The stored raw upload.
#[derive(Clone, Debug, PartialEq)]
pub struct RawSession {
    /// The session's id.
    pub id: i64,
    /// The device it was recorded on.
    pub serial: String,
    pub content_type: String,
    /// The bytes as stored: they give back exactly what the client sent.
    pub stored: StoredRaw,
}

impl RawSession {
    /// The exact bytes the client sent, inflated, at most `limit` bytes.
    pub fn original(&self, limit: u64) -> StoreResult<Vec<u8>> {
        self.stored
            .original(limit)
            .map_err(|e| self.decode_error(e))
    }

    /// Bytes the session readers take (plain or gzip, which they inflate themselves within
    /// their own bound), inflating zstd here to at most `limit` bytes.
    pub fn readable(&self, limit: u64) -> StoreResult<std::borrow::Cow<'_, [u8]>> {
        self.stored
            .readable(limit)
            .map_err(|e| self.decode_error(e))
    }

    fn decode_error(&self, e: codec::DecodeError) -> StoreError {
        match e {
            codec::DecodeError::Corrupt(e) => StoreError::Corrupt {
                table: "sessions",
                column: "raw",
                key: format!("id {}", self.id),
                reason: format!("does not decompress: {e}"),
            },
            codec::DecodeError::TooLarge { limit } => {
                StoreError::RawTooLarge { id: self.id, limit }
            }
        }
    }
}

/// Per-axis figures kept in columns for queries.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct AxisRms {
    pub rms_raw_dps: f64,
    pub rms_stage1_dps: f64,
    pub rms_stage2_dps: f64,
    pub reduction_pct: f64,
}

/// One coefficient-set version.
#[derive(Clone, Debug, PartialEq)]
pub struct Version {
    pub serial: String,
    pub version: i64,
    pub session_id: i64,
    pub created_at: String,
    pub created_by: String,
    pub active: bool,
    pub algorithm_version: String,
    /// The engine's coefficient-set JSON exactly as stored.
    pub coefficients_json: String,
    pub rms: [AxisRms; 3],
    /// Why the acceptance limits rejected it; `None`: accepted, or not judged
    /// ([`Version::verdict`]).
    pub rejected_reasons: Option<Vec<String>>,
    /// The model whose acceptance limits judged it; `None`: the device had no model, so no
    /// limits judged it.
    pub judged_model: Option<String>,
}

/// What the acceptance limits made of a version.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Within the limits of its model (or its model has none).
    Passed,
    /// Outside them: stored, never made active by a fit.
    Rejected,
    /// Its device had no model, so no limits judged it: never shown as a pass.
    NotJudged,
}

impl Verdict {
    /// The verdict of a version judged by `judged_model`, rejected or not.
    pub fn of(judged_model: Option<&str>, rejected: bool) -> Verdict {
        match (judged_model, rejected) {
            (_, true) => Verdict::Rejected,
            (None, false) => Verdict::NotJudged,
            (Some(_), false) => Verdict::Passed,
        }
    }

    /// How the API and the dashboard name it.
    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::Passed => "passed",
            Verdict::Rejected => "rejected",
            Verdict::NotJudged => "not_judged",
        }
    }

    /// How a page says it.
    pub fn label(self) -> &'static str {
        match self {
            Verdict::Passed => "within limits",
            Verdict::Rejected => "rejected",
            Verdict::NotJudged => "no model: not judged",
        }
    }
}

impl Version {
    pub fn verdict(&self) -> Verdict {
        Verdict::of(
            self.judged_model.as_deref(),
            self.rejected_reasons.is_some(),
        )
    }
}

/// The active version of a device, with a generation that orders changes (larger is newer).
#[derive(Clone, Debug, PartialEq)]
pub struct ActiveVersion {
    pub version: Version,
    pub generation: i64,
}

/// A new session and the version fitted from it, written in one transaction.
#[derive(Clone, Debug)]
pub struct NewUpload {
    pub serial: String,
    /// The model whose limits judged the fit (the device's, or the upload's for a device
    /// without one).
    pub model: Option<String>,
    pub revision: Option<String>,
    pub station: Option<String>,
    pub operator: Option<String>,
    pub actor: String,
    pub content_type: String,
    pub raw: StoredRaw,
    pub sha256: String,
    pub size_bytes: i64,
    pub row_count: i64,
    pub steps_json: String,
    pub settings_json: String,
    /// Scoped to `uploaded_by` and `serial`.
    pub idempotency_key: Option<String>,
    /// Id of the uploading token.
    pub uploaded_by: Option<i64>,
    pub fit: NewFit,
}

/// A new coefficient-set version.
#[derive(Clone, Debug)]
pub struct NewFit {
    pub coefficients_json: String,
    pub algorithm_version: String,
    pub rms: [AxisRms; 3],
    /// `Some(reasons)`: outside the model's acceptance limits; stored, never made active.
    pub rejected_reasons: Option<Vec<String>>,
}

/// What a write produced.
#[derive(Clone, Debug, PartialEq)]
pub struct UploadOutcome {
    pub session_id: i64,
    pub version: Version,
    pub generation: i64,
}

/// Filters of the QA history.
#[derive(Clone, Debug, Default)]
pub struct HistoryFilter {
    pub serial: Option<String>,
    pub model: Option<String>,
    pub station: Option<String>,
    pub from: Option<String>,
    pub to: Option<String>,
    pub limit: i64,
    pub offset: i64,
}

/// One row of the QA history: a version with its device and session context.
#[derive(Clone, Debug, PartialEq)]
pub struct HistoryRow {
    pub serial: String,
    /// The model whose acceptance limits judged the version (not the device's model now).
    pub model: Option<String>,
    pub station: Option<String>,
    pub operator: Option<String>,
    pub version: i64,
    pub session_id: i64,
    pub created_at: String,
    pub active: bool,
    pub rejected: bool,
    pub rms: [AxisRms; 3],
    /// Per axis `M[a][a]` of the coefficient set (its `metrics.axes.*.scale_factor`); `None`
    /// where the stored set does not hold it as a number.
    pub scale_factor: [Option<f64>; 3],
    /// Per axis the bias of the coefficient set, deg/s (`metrics.axes.*.bias_dps`); `None` as
    /// for `scale_factor`.
    pub bias_dps: [Option<f64>; 3],
}

/// The versions of one judged model and station in a set of versions, counted by the database.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct YieldCount {
    /// The model the versions were judged by.
    pub model: Option<String>,
    pub station: Option<String>,
    pub versions: i64,
    /// Distinct devices.
    pub devices: i64,
    /// Within the acceptance limits.
    pub passed: i64,
    /// Rejected by the acceptance limits.
    pub failed: i64,
    /// Of no model, so judged by no limits ([`Verdict::NotJudged`]): never counted as passed.
    pub not_judged: i64,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AuditEvent {
    pub id: i64,
    pub at: String,
    pub actor: String,
    pub action: String,
    pub serial: String,
    pub session_id: Option<i64>,
    pub version: Option<i64>,
    /// What changed, for actions whose row does not say it all (`model`: old and new model).
    pub detail: Option<String>,
}

/// An idempotency key as its caller sent it: keys are scoped to the token and the device.
#[derive(Clone, Copy, Debug)]
pub struct CallerKey<'a> {
    pub token_id: i64,
    pub key: &'a str,
}

/// An earlier upload that a new one repeats: the same bytes for the device, or the same
/// idempotency key of the same caller for the device.
#[derive(Clone, Debug, PartialEq)]
pub struct PriorUpload {
    pub outcome: UploadOutcome,
    /// SHA-256 of the earlier upload's bytes.
    pub sha256: String,
    /// Found by the caller's idempotency key (else by the bytes' SHA-256).
    pub by_key: bool,
}

/// An API token as stored (its SHA-256, never the token).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TokenRecord {
    pub id: i64,
    pub name: String,
    pub role: crate::auth::Role,
    pub serial_prefix: Option<String>,
    pub created_at: String,
    pub revoked_at: Option<String>,
}

/// A registered device model.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModelRecord {
    pub name: String,
    pub registered_at: String,
    /// The token that registered it (`migration`: in use when models came to be registered).
    pub registered_by: String,
    /// Acceptance limits are set for it.
    pub has_limits: bool,
}

/// Whether a new name must not stand beside an existing one (a look-alike): the domain's rule
/// (`service::values::LookAlike`), which a write applies to every existing name under its lock.
pub type Clash<'a> = &'a (dyn Fn(&str) -> bool + Send + Sync);

/// The acceptance limits of a device model, as stored (JSON of `calib::acceptance::Limits`).
#[derive(Clone, Debug, PartialEq)]
pub struct ModelLimits {
    pub model: String,
    pub limits_json: String,
    pub updated_at: String,
    pub updated_by: String,
}

/// A dashboard sign-in session to store.
#[derive(Clone, Debug)]
pub struct NewUiSession {
    /// SHA-256 (hex) of the session's id, which only the browser's cookie holds.
    pub id_sha256: String,
    /// The token that signed in.
    pub token_id: i64,
    pub csrf: String,
    /// RFC 3339 UTC as [`now_rfc3339`] writes it.
    pub expires_at: String,
}

/// A stored dashboard session: its CSRF token and the token behind it (revoked or not).
#[derive(Clone, Debug, PartialEq)]
pub struct UiSession {
    pub csrf: String,
    pub token: TokenRecord,
}

/// A token to store.
#[derive(Clone, Debug)]
pub struct NewToken {
    pub name: String,
    pub role: crate::auth::Role,
    pub serial_prefix: Option<String>,
    pub token_sha256: String,
}

#[async_trait]
pub trait Repository: Send + Sync + 'static {
    /// The database answers.
    async fn ping(&self) -> StoreResult<()>;
    /// The database can take a write now: it takes the locks a write takes and lets them go
    /// (SQLite: `BEGIN IMMEDIATE; ROLLBACK`; PostgreSQL: not in recovery, and `LOCK TABLE ...
    /// IN ROW EXCLUSIVE MODE` in a transaction rolled back), waiting at most
    /// [`WRITE_BUSY_TIMEOUT`].
    async fn writable(&self) -> StoreResult<()>;
    async fn list_devices(&self) -> StoreResult<Vec<Device>>;
    async fn device(&self, serial: &str) -> StoreResult<Option<Device>>;
    /// The first `limit` devices (by serial) whose serial starts with `prefix`, from the
    /// serial's index.
    async fn devices_by_prefix(&self, prefix: &str, limit: i64) -> StoreResult<Vec<Device>>;
    /// An earlier upload of this device by this caller with the same idempotency key (found
    /// first), else one with the same SHA-256 by anyone.
    async fn find_upload(
        &self,
        serial: &str,
        sha256: &str,
        key: Option<CallerKey<'_>>,
    ) -> StoreResult<Option<PriorUpload>>;
    /// Stores the session, allocates the next version, stores it and makes it active (unless
    /// rejected), with the audit events, all in one transaction. `upload.model` is the model
    /// the fit was judged by: it becomes the device's model if the device has none, and a device
    /// with another model is a [`StoreError::ModelConflict`] with nothing written.
    async fn insert_upload(&self, upload: NewUpload) -> StoreResult<UploadOutcome>;
    /// A refit of a stored session: a new version, made active, audited; one transaction.
    /// `judged_model` is the model whose limits judged it; if the device's model is another one
    /// by then, a [`StoreError::ModelConflict`].
    async fn insert_refit(
        &self,
        session_id: i64,
        actor: &str,
        judged_model: Option<&str>,
        fit: NewFit,
    ) -> StoreResult<Option<UploadOutcome>>;
    /// Sets a device's model (an admin's decision), creating the device if it is not known yet;
    /// audited as `model` when it changes. Versions stored earlier keep the model they were
    /// judged by.
    async fn set_model(&self, serial: &str, model: &str, actor: &str) -> StoreResult<Device>;
    async fn list_sessions(&self, serial: &str) -> StoreResult<Vec<SessionMeta>>;
    async fn session(&self, id: i64) -> StoreResult<Option<SessionMeta>>;
    async fn raw_session(&self, id: i64) -> StoreResult<Option<RawSession>>;
    async fn active_version(&self, serial: &str) -> StoreResult<Option<ActiveVersion>>;
    async fn versions(&self, serial: &str) -> StoreResult<Vec<Version>>;
    async fn version(&self, serial: &str, version: i64) -> StoreResult<Option<Version>>;
    /// Makes `version` the active one; `None` when the version does not exist; a conflict when
    /// it was rejected.
    async fn activate(
        &self,
        serial: &str,
        version: i64,
        actor: &str,
    ) -> StoreResult<Option<ActiveVersion>>;
    /// The page `filter.limit`, `filter.offset` of the versions matching `filter`, oldest
    /// first, and how many match in all.
    async fn history(&self, filter: &HistoryFilter) -> StoreResult<(Vec<HistoryRow>, i64)>;
    /// The newest `filter.limit` versions matching `filter` (its offset is not used), oldest
    /// first: one indexed read, where paging to the end takes a count and a page.
    async fn latest_history(&self, filter: &HistoryFilter) -> StoreResult<Vec<HistoryRow>>;
    /// The history row of one version; `None` when it does not exist.
    async fn history_row(&self, serial: &str, version: i64) -> StoreResult<Option<HistoryRow>>;
    /// Counts per judged model and station (ordered by both, no model or station first) of the
    /// newest `filter.limit` versions matching `filter` (`i64::MAX`: all of them).
    async fn yield_counts(&self, filter: &HistoryFilter) -> StoreResult<Vec<YieldCount>>;
    /// The largest of the three axes' stage-2 RMS (deg/s) of each of the newest `filter.limit`
    /// versions matching `filter`, in no particular order.
    async fn worst_stage2(&self, filter: &HistoryFilter) -> StoreResult<Vec<f64>>;
    async fn audit(&self, serial: &str) -> StoreResult<Vec<AuditEvent>>;
    async fn limits(&self, model: &str) -> StoreResult<Option<ModelLimits>>;
    /// Sets (replaces) a model's limits and keeps the change (`model_limits_changes`), in one
    /// transaction; registers the model first if it is not registered (refused as
    /// [`StoreError::LookAlike`] if `clash` holds for a registered model). `true`: registered
    /// now.
    async fn set_limits(&self, limits: ModelLimits, clash: Clash<'_>) -> StoreResult<bool>;
    /// Every registered model, by name.
    async fn models(&self) -> StoreResult<Vec<ModelRecord>>;
    /// The registered model `name`.
    async fn model(&self, name: &str) -> StoreResult<Option<ModelRecord>>;
    /// Registers `name` by `actor`, unless it is registered (then nothing changes); refused as
    /// [`StoreError::LookAlike`] if `clash` holds for a registered model. The record, and
    /// `true` if registered now.
    async fn register_model(
        &self,
        name: &str,
        actor: &str,
        clash: Clash<'_>,
    ) -> StoreResult<(ModelRecord, bool)>;
    /// The changes of a model's limits, newest first, at most `limit`.
    async fn limits_changes(&self, model: &str, limit: i64) -> StoreResult<Vec<ModelLimits>>;
    /// Stores a token; a name already taken is a conflict, and one for which `clash` holds
    /// for an existing token's name is [`StoreError::LookAlike`].
    async fn insert_token(&self, token: NewToken, clash: Clash<'_>) -> StoreResult<TokenRecord>;
    /// The token with this hash, revoked or not.
    async fn token_by_hash(&self, token_sha256: &str) -> StoreResult<Option<TokenRecord>>;
    async fn list_tokens(&self) -> StoreResult<Vec<TokenRecord>>;
    /// Revokes the token named `name`; `None` when there is none; revoking twice keeps the
    /// first time.
    async fn revoke_token(&self, name: &str) -> StoreResult<Option<TokenRecord>>;
    /// Stores a dashboard session, first dropping the sessions expired at `now` and, if its
    /// token has `per_token` or more left, that token's own sessions closest to expiry (never
    /// another token's). With `max` or more sessions left in all it stores nothing and answers
    /// `false` (the caller refuses the sign-in); `true` when stored.
    async fn insert_ui_session(
        &self,
        session: NewUiSession,
        now: &str,
        max: i64,
        per_token: i64,
    ) -> StoreResult<bool>;
    /// The session whose id has this SHA-256, unless it expired by `now`.
    async fn ui_session(&self, id_sha256: &str, now: &str) -> StoreResult<Option<UiSession>>;
    /// Ends the session whose id has this SHA-256 (none: nothing to do).
    async fn delete_ui_session(&self, id_sha256: &str) -> StoreResult<()>;
    /// Closes the connections (SQLite: checkpointing the WAL). Calls after it fail.
    async fn close(&self);
    /// What any process commits to the shared database, for the caches of a server with
    /// replicas ([`changes`]); `None` where the server is the database's only writer (SQLite).
    /// Starts a task on the current Tokio runtime, which ends when the receiver is dropped.
    fn changes(&self) -> Option<tokio::sync::mpsc::Receiver<changes::Change>> {
        None
    }
}

/// Now as RFC 3339 UTC with milliseconds, e.g. `2026-12-12T15:17:16.123Z`.
pub fn now_rfc3339() -> String {
    rfc3339(jiff::Timestamp::now())
}

/// `at` as RFC 3339 UTC with milliseconds: the one form every stored time has, so that times
/// compare bytewise.
pub fn rfc3339(at: jiff::Timestamp) -> String {
    at.strftime("%Y-%m-%dT%H:%M:%S%.3fZ").to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stored_times_are_rfc3339_utc_with_milliseconds() {
        assert_eq!(
            rfc3339(jiff::Timestamp::UNIX_EPOCH),
            "1970-01-01T00:00:00.000Z"
        );
        let at = jiff::Timestamp::from_millisecond(1_000_000_000_123).unwrap();
        assert_eq!(rfc3339(at), "2001-09-09T01:46:40.123Z");
        assert_eq!(now_rfc3339().len(), "2001-09-09T01:46:40.123Z".len());
    }

    #[test]
    fn the_backend_is_named_by_the_scheme() {
        assert_eq!(Backend::of("sqlite://g.db").unwrap(), Backend::Sqlite);
        assert_eq!(Backend::of("sqlite::memory:").unwrap(), Backend::Sqlite);
        assert_eq!(Backend::of("postgres://u@h/db").unwrap(), Backend::Postgres);
        assert_eq!(
            Backend::of("PostgreSQL://u@h/db").unwrap(),
            Backend::Postgres
        );
        for bad in ["mysql://u@h/db", "gyrocal.db", ""] {
            let e = Backend::of(bad).unwrap_err().to_string();
            assert!(
                e.contains("sqlite:, postgres: or postgresql:"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn passwords_are_redacted_from_urls() {
        assert_eq!(
            redacted_url("postgres://gyrocal:s3cret@db:5432/gyrocal?sslmode=require"),
            "postgres://gyrocal:***@db:5432/gyrocal?sslmode=require"
        );
        assert_eq!(
            redacted_url("postgresql://gyrocal@db/gyrocal?password=s3cret&sslmode=require"),
            "postgresql://gyrocal@db/gyrocal?password=***&sslmode=require"
        );
        assert_eq!(redacted_url("postgres://a:b:c@h"), "postgres://a:***@h");
        assert_eq!(redacted_url("sqlite://data/g.db"), "sqlite://data/g.db");
        assert_eq!(redacted_url("sqlite::memory:"), "sqlite::memory:");
    }
}
