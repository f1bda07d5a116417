//! The SQLite implementation of [`Repository`]: WAL, foreign keys, a busy timeout, a pool of
//! readers and a single-connection writer pool, so writes are serialised and version numbers
//! are allocated without gaps or duplicates.
//!
//! A write waits at most [`WRITE_BUSY_TIMEOUT`] for a lock another process holds (and at most
//! [`WRITER_ACQUIRE_TIMEOUT`] for the writer connection); then it fails with
//! [`StoreError::Busy`], which the API answers 503 with `Retry-After`. Write transactions start
//! with `BEGIN IMMEDIATE`, so they wait for the lock once, up front, and never fail half-way for
//! a lock taken after their first read.
//!
//! A database file this code creates is created mode 0600 (SQLite gives its `-wal` and `-shm`
//! files the database file's mode); an existing one readable or writable by group or others is
//! warned about.

use super::rows::{self, PriorRow, VERSION_COLUMNS};
use super::sql;
use super::writes::{self, Derived, audit_in};
use super::{
    ActiveVersion, AuditEvent, CallerKey, Clash, Device, HistoryFilter, HistoryRow, ModelLimits,
    ModelRecord, NewFit, NewToken, NewUiSession, NewUpload, PriorUpload, RawSession, Repository,
    SessionMeta, StoreError, StoreResult, TokenRecord, UiSession, UploadOutcome, Version,
    YieldCount, now_rfc3339,
};
use async_trait::async_trait;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
// Every dynamic SQL string here is assembled from constants of this file and of [`super::sql`]
// and [`super::rows`] only; values are always bound, never formatted in. Placeholders are
// `$1`, `$2`, ... as in [`super::sql`].
use sqlx::{AssertSqlSafe, Sqlite, Transaction};
use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

/// How long a write waits for a lock held by another connection (the store's, for both
/// backends).
pub use super::WRITE_BUSY_TIMEOUT;

/// How long a read waits for a lock (in WAL mode reads wait only in rare cases, e.g. while
/// another process recovers the WAL).
pub const READ_BUSY_TIMEOUT: Duration = Duration::from_secs(10);

/// How long a write waits for the one writer connection, which writes one transaction at a time.
pub const WRITER_ACQUIRE_TIMEOUT: Duration = Duration::from_secs(10);

/// The page size of a database file this code creates. An upload's row holds about 1 MB of
/// compressed raw bytes in overflow pages, written once to the WAL (a frame header and a page,
/// two `pwrite`s a page) and again by the checkpoint (a `pread` and a `pwrite` a page): at
/// SQLite's default 4 KiB that was some 1,100 system calls an upload, at 16 KiB some 360, for
/// about 1.5 ms less CPU in SQLite's threads an upload (BENCHMARKS.md, "Uploads, issue 9,
/// 2026-12-21"). Larger pages cost more than they save: every small B-tree page an upload
/// changes (its device, audit, version and index entries) is written whole, and at 64 KiB that
/// added 65% to the bytes written. An existing database keeps the page size it was created with
/// (SQLite cannot change it in WAL mode), and reads and writes as before. The WAL checkpoints
/// every 1,000 pages (SQLite's default), 16 MB at this size.
pub const NEW_DATABASE_PAGE_SIZE: u32 = 16 * 1024;

/// How every write transaction starts: with the write lock, or a busy error, before any read.
const BEGIN_WRITE: &str = "BEGIN IMMEDIATE";

pub struct SqliteRepository {
    reader: SqlitePool,
    writer: SqlitePool,
    /// The database file as opened, for an on-disk database: see [`DatabaseFile`].
    file: Option<DatabaseFile>,
}

/// The path and identity of the file the pools opened. Open connections keep using the file
/// they opened even after it is moved or deleted, so `SELECT 1` on one says nothing about
/// whether a new connection (or a restarted server) would find the data. Readiness compares the
/// file at the path with the one opened.
#[derive(Debug)]
struct DatabaseFile {
    path: std::path::PathBuf,
    identity: FileIdentity,
}

/// Device and inode on unix; elsewhere only existence is compared.
#[derive(Debug, PartialEq, Eq)]
struct FileIdentity(u64, u64);

impl FileIdentity {
    fn of(path: &Path) -> std::io::Result<Self> {
        let metadata = std::fs::metadata(path)?;
        if !metadata.is_file() {
            return Err(std::io::Error::other("not a regular file"));
        }
        #[cfg(unix)]
        {
            use std::os::unix::fs::MetadataExt;
            Ok(FileIdentity(metadata.dev(), metadata.ino()))
        }
        #[cfg(not(unix))]
        Ok(FileIdentity(0, 0))
    }
}

impl DatabaseFile {
    fn check(&self) -> StoreResult<()> {
        match FileIdentity::of(&self.path) {
            Ok(identity) if identity == self.identity => Ok(()),
            Ok(_) => Err(StoreError::FileReplaced(self.path.clone())),
            Err(source) => Err(StoreError::FileGone {
                path: self.path.clone(),
                source,
            }),
        }
    }
}

impl SqliteRepository {
    /// Opens (creating it if missing) the database at `url` (`sqlite://path`) and applies the
    /// embedded migrations.
    pub async fn connect(url: &str) -> StoreResult<Self> {
        let options = SqliteConnectOptions::from_str(url)?
            .create_if_missing(true)
            // sqlx sets the page size before the journal mode, as a new database needs.
            .page_size(NEW_DATABASE_PAGE_SIZE)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .foreign_keys(true)
            .busy_timeout(WRITE_BUSY_TIMEOUT);
        let in_memory = url.contains(":memory:") || url.contains("mode=memory");
        if !in_memory {
            prepare_file(options.get_filename())?;
        }
        let writer = SqlitePoolOptions::new()
            .max_connections(1)
            .acquire_timeout(WRITER_ACQUIRE_TIMEOUT)
            .connect_with(options.clone())
            .await?;
        let path = options.get_filename();
        let file = if in_memory || path.as_os_str().is_empty() {
            None
        } else {
            let identity = FileIdentity::of(path).map_err(|source| StoreError::FileGone {
                path: path.to_path_buf(),
                source,
            })?;
            Some(DatabaseFile {
                path: path.to_path_buf(),
                identity,
            })
        };
        sqlx::migrate!("./migrations/sqlite").run(&writer).await?;
        let readers = std::thread::available_parallelism().map_or(4, |n| n.get().max(2) * 2);
        let reader = SqlitePoolOptions::new()
            .max_connections(readers as u32)
            .connect_with(options.read_only(true).busy_timeout(READ_BUSY_TIMEOUT))
            .await?;
        Ok(Self {
            reader,
            writer,
            file,
        })
    }

    /// Closes both pools (checkpointing the WAL).
    pub async fn close(&self) {
        self.reader.close().await;
        self.writer.close().await;
    }

    /// Inserts the next version of `serial` for `session_id`, judged by `judged_model`, makes it
    /// active, audits both. The device's model must be `judged_model`.
    async fn insert_version_in(
        tx: &mut Transaction<'_, Sqlite>,
        serial: &str,
        session_id: i64,
        actor: &str,
        judged_model: Option<&str>,
        fit: NewFit,
    ) -> StoreResult<UploadOutcome> {
        let (device_model,): (Option<String>,) =
            sqlx::query_as("SELECT model FROM devices WHERE serial = $1")
                .bind(serial)
                .fetch_one(&mut **tx)
                .await?;
        if device_model.as_deref() != judged_model {
            return Err(StoreError::ModelConflict {
                serial: serial.to_string(),
                device: device_model,
                request: judged_model.map(str::to_string),
            });
        }
        // The session's station and the set's scale factors and biases are kept in columns
        // for the QA queries, derived in the insert from what is stored (PostgreSQL's trigger
        // derives them there): the station from the session `$3`, the rest from the JSON `$6`.
        let derived = [
            ("x", "scale_factor"),
            ("y", "scale_factor"),
            ("z", "scale_factor"),
            ("x", "bias_dps"),
            ("y", "bias_dps"),
            ("z", "bias_dps"),
        ]
        .map(|(axis, field)| json_number("$6", &format!("$.metrics.axes.{axis}.{field}")))
        .join(", ");
        let derived = Derived {
            columns: ", station, scale_factor_x, scale_factor_y, scale_factor_z, \
                      bias_x, bias_y, bias_z",
            values: &format!(", (SELECT station FROM sessions WHERE id = $3), {derived}"),
        };
        writes::insert_version_in(tx, serial, session_id, actor, judged_model, fit, derived).await
    }
}

/// Before SQLite opens `path`: creates the file mode 0600 if it does not exist (SQLite would
/// create it 0644 under the usual umask), and warns if an existing one is open to group or
/// others.
fn prepare_file(path: &Path) -> StoreResult<()> {
    if path.as_os_str().is_empty() {
        return Ok(());
    }
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    match options.open(path) {
        // SQLite takes an empty file for an empty database.
        Ok(_) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            crate::signing::warn_if_shared(path, "database");
            Ok(())
        }
        // A missing directory and the like: SQLite reports it in its words when it opens.
        Err(_) => Ok(()),
    }
}

/// SQL of the number at `path` of the JSON text bound to `param`, NULL if the text is not JSON
/// or holds no number there (as migrations/sqlite/20261216000001_history_columns.sql backfills).
fn json_number(param: &str, path: &str) -> String {
    format!(
        "CASE WHEN json_valid({param}) AND json_type({param}, '{path}') IN ('integer', 'real') \
         THEN json_extract({param}, '{path}') END"
    )
}

#[async_trait]
impl Repository for SqliteRepository {
    async fn ping(&self) -> StoreResult<()> {
        if let Some(file) = &self.file {
            file.check()?;
        }
        sqlx::query("SELECT 1").execute(&self.reader).await?;
        Ok(())
    }

    async fn writable(&self) -> StoreResult<()> {
        let tx = self.writer.begin_with(BEGIN_WRITE).await?;
        tx.rollback().await?;
        Ok(())
    }

    async fn list_devices(&self) -> StoreResult<Vec<Device>> {
        sql::devices().all(&self.reader).await
    }

    async fn device(&self, serial: &str) -> StoreResult<Option<Device>> {
        sql::device(serial).optional(&self.reader).await
    }

    async fn devices_by_prefix(&self, prefix: &str, limit: i64) -> StoreResult<Vec<Device>> {
        sql::devices_by_prefix(prefix, limit)
            .all(&self.reader)
            .await
    }

    async fn find_upload(
        &self,
        serial: &str,
        sha256: &str,
        key: Option<CallerKey<'_>>,
    ) -> StoreResult<Option<PriorUpload>> {
        // The session found by the caller's key first, else by the bytes; of it, the version
        // first fitted from it (a refit adds later ones).
        let sql = format!(
            "SELECT {VERSION_COLUMNS}, s.sha256 AS session_sha256, \
             ($3 IS NOT NULL AND s.uploaded_by = $3 AND s.scoped_idempotency_key = $4) AS by_key \
             FROM sessions s \
             JOIN coefficient_sets c ON c.session_id = s.id \
             LEFT JOIN active_versions a ON a.serial = c.serial AND a.version = c.version \
             WHERE s.serial = $1 AND (s.sha256 = $2 \
                OR ($3 IS NOT NULL AND s.uploaded_by = $3 AND s.scoped_idempotency_key = $4)) \
             ORDER BY by_key DESC, c.version LIMIT 1"
        );
        let row = sqlx::query_as::<_, PriorRow>(AssertSqlSafe(sql))
            .bind(serial)
            .bind(sha256)
            .bind(key.map(|k| k.token_id))
            .bind(key.map(|k| k.key))
            .fetch_optional(&self.reader)
            .await?;
        row.map(PriorUpload::try_from).transpose()
    }

    async fn insert_upload(&self, u: NewUpload) -> StoreResult<UploadOutcome> {
        let mut tx = self.writer.begin_with(BEGIN_WRITE).await?;
        let now = now_rfc3339();
        // An upload gives a device its model only if it has none; [`Self::insert_version_in`]
        // then refuses a fit judged by any other model than the device's.
        sqlx::query(
            "INSERT INTO devices (serial, model, revision, first_seen) VALUES ($1, $2, $3, $4) \
             ON CONFLICT (serial) DO UPDATE SET \
             model = COALESCE(devices.model, excluded.model), \
             revision = COALESCE(excluded.revision, devices.revision)",
        )
        .bind(&u.serial)
        .bind(&u.model)
        .bind(&u.revision)
        .bind(&now)
        .execute(&mut *tx)
        .await?;
        let session_id = sql::insert_session(&u, &now)
            .insert_id(&mut *tx, || {
                "a session with these bytes or this idempotency key exists".into()
            })
            .await?;
        audit_in(
            &mut tx,
            &now,
            &u.actor,
            "upload",
            &u.serial,
            Some(session_id),
            None,
        )
        .await?;
        let outcome = Self::insert_version_in(
            &mut tx,
            &u.serial,
            session_id,
            &u.actor,
            u.model.as_deref(),
            u.fit,
        )
        .await?;
        tx.commit().await?;
        Ok(outcome)
    }

    async fn insert_refit(
        &self,
        session_id: i64,
        actor: &str,
        judged_model: Option<&str>,
        fit: NewFit,
    ) -> StoreResult<Option<UploadOutcome>> {
        let mut tx = self.writer.begin_with(BEGIN_WRITE).await?;
        let serial = sql::session_serial(session_id)
            .query_as()
            .fetch_optional(&mut *tx)
            .await?;
        let Some((serial,)) = serial else {
            return Ok(None);
        };
        let outcome =
            Self::insert_version_in(&mut tx, &serial, session_id, actor, judged_model, fit).await?;
        tx.commit().await?;
        Ok(Some(outcome))
    }

    async fn set_model(&self, serial: &str, model: &str, actor: &str) -> StoreResult<Device> {
        let mut tx = self.writer.begin_with(BEGIN_WRITE).await?;
        let now = now_rfc3339();
        let before: Option<(Option<String>,)> =
            sqlx::query_as("SELECT model FROM devices WHERE serial = $1")
                .bind(serial)
                .fetch_optional(&mut *tx)
                .await?;
        let detail = match &before {
            Some((Some(old),)) if old == model => None,
            Some((Some(old),)) => Some(format!("model {old:?} -> {model:?}")),
            Some((None,)) | None => Some(format!("model set to {model:?}")),
        };
        if let Some(detail) = &detail {
            sqlx::query(
                "INSERT INTO devices (serial, model, first_seen) VALUES ($1, $2, $3) \
                 ON CONFLICT (serial) DO UPDATE SET model = excluded.model",
            )
            .bind(serial)
            .bind(model)
            .bind(&now)
            .execute(&mut *tx)
            .await?;
            sql::insert_audit(&now, actor, "model", serial, None, None, Some(detail))
                .execute(&mut *tx)
                .await?;
        }
        let device = sql::device(serial).query_as().fetch_one(&mut *tx).await?;
        tx.commit().await?;
        device.try_into()
    }

    async fn list_sessions(&self, serial: &str) -> StoreResult<Vec<SessionMeta>> {
        sql::sessions_of(serial).all(&self.reader).await
    }

    async fn session(&self, id: i64) -> StoreResult<Option<SessionMeta>> {
        sql::session(id).optional(&self.reader).await
    }

    async fn raw_session(&self, id: i64) -> StoreResult<Option<RawSession>> {
        sql::raw_session(id).optional(&self.reader).await
    }

    async fn active_version(&self, serial: &str) -> StoreResult<Option<ActiveVersion>> {
        sql::active_version(serial).optional(&self.reader).await
    }

    async fn versions(&self, serial: &str) -> StoreResult<Vec<Version>> {
        sql::versions(serial).all(&self.reader).await
    }

    async fn version(&self, serial: &str, version: i64) -> StoreResult<Option<Version>> {
        sql::version(serial, version).optional(&self.reader).await
    }

    async fn activate(
        &self,
        serial: &str,
        version: i64,
        actor: &str,
    ) -> StoreResult<Option<ActiveVersion>> {
        let mut tx = self.writer.begin_with(BEGIN_WRITE).await?;
        let activated = writes::activate_in(&mut tx, serial, version, actor).await?;
        if activated.is_some() {
            tx.commit().await?;
        }
        Ok(activated)
    }

    async fn history(&self, f: &HistoryFilter) -> StoreResult<(Vec<HistoryRow>, i64)> {
        // Each version counts under the model it was judged by, not the device's model now.
        let found = sql::history_page(f).all(&self.reader).await?;
        let (total,) = sql::history_count(f)
            .query_as()
            .fetch_one(&self.reader)
            .await?;
        Ok((found, total))
    }

    async fn latest_history(&self, f: &HistoryFilter) -> StoreResult<Vec<HistoryRow>> {
        let mut found: Vec<HistoryRow> = sql::latest_history(f).all(&self.reader).await?;
        found.reverse();
        Ok(found)
    }

    async fn history_row(&self, serial: &str, version: i64) -> StoreResult<Option<HistoryRow>> {
        sql::history_row(serial, version)
            .optional(&self.reader)
            .await
    }

    async fn yield_counts(&self, f: &HistoryFilter) -> StoreResult<Vec<YieldCount>> {
        let rows = sql::yield_counts(f)
            .query_as()
            .fetch_all(&self.reader)
            .await?;
        Ok(rows::sorted_counts(rows))
    }

    async fn worst_stage2(&self, f: &HistoryFilter) -> StoreResult<Vec<f64>> {
        let rows = sql::worst_stage2(f, "MAX")
            .query_as()
            .fetch_all(&self.reader)
            .await?;
        Ok(rows.into_iter().map(|(worst,)| worst).collect())
    }

    async fn audit(&self, serial: &str) -> StoreResult<Vec<AuditEvent>> {
        sql::audit(serial).all(&self.reader).await
    }

    async fn insert_token(&self, t: NewToken, clash: Clash<'_>) -> StoreResult<TokenRecord> {
        let now = now_rfc3339();
        let mut tx = self.writer.begin_with(BEGIN_WRITE).await?;
        writes::check_token_name_in(&mut tx, &t.name, clash).await?;
        let id = sql::insert_token(&t, &now)
            .insert_id(&mut *tx, || {
                format!("a token named {:?} exists already", t.name)
            })
            .await?;
        tx.commit().await?;
        Ok(rows::written_token(t, id, now))
    }

    async fn token_by_hash(&self, token_sha256: &str) -> StoreResult<Option<TokenRecord>> {
        sql::token_by_hash(token_sha256)
            .optional(&self.reader)
            .await
    }

    async fn list_tokens(&self) -> StoreResult<Vec<TokenRecord>> {
        sql::tokens().all(&self.reader).await
    }

    async fn revoke_token(&self, name: &str) -> StoreResult<Option<TokenRecord>> {
        sql::revoke_token(name, &now_rfc3339())
            .optional(&self.writer)
            .await
    }

    async fn limits(&self, model: &str) -> StoreResult<Option<ModelLimits>> {
        sql::limits(model).optional(&self.reader).await
    }

    async fn set_limits(&self, l: ModelLimits, clash: Clash<'_>) -> StoreResult<bool> {
        let mut tx = self.writer.begin_with(BEGIN_WRITE).await?;
        let registered =
            writes::register_model_in(&mut tx, &l.model, &l.updated_by, &l.updated_at, clash)
                .await?;
        sql::upsert_limits(&l).execute(&mut *tx).await?;
        sql::insert_limits_change(&l).execute(&mut *tx).await?;
        tx.commit().await?;
        Ok(registered)
    }

    async fn models(&self) -> StoreResult<Vec<ModelRecord>> {
        sql::models().all(&self.reader).await
    }

    async fn model(&self, name: &str) -> StoreResult<Option<ModelRecord>> {
        sql::model(name).optional(&self.reader).await
    }

    async fn register_model(
        &self,
        name: &str,
        actor: &str,
        clash: Clash<'_>,
    ) -> StoreResult<(ModelRecord, bool)> {
        let mut tx = self.writer.begin_with(BEGIN_WRITE).await?;
        let registered =
            writes::register_model_in(&mut tx, name, actor, &now_rfc3339(), clash).await?;
        let record = sql::model(name)
            .optional(&mut *tx)
            .await?
            .ok_or_else(|| StoreError::from(sqlx::Error::RowNotFound))?;
        tx.commit().await?;
        Ok((record, registered))
    }

    async fn limits_changes(&self, model: &str, limit: i64) -> StoreResult<Vec<ModelLimits>> {
        sql::limits_changes(model, limit).all(&self.reader).await
    }

    async fn insert_ui_session(
        &self,
        session: NewUiSession,
        now: &str,
        max: i64,
        per_token: i64,
    ) -> StoreResult<bool> {
        let mut tx = self.writer.begin_with(BEGIN_WRITE).await?;
        sql::delete_expired_ui_sessions(now)
            .execute(&mut *tx)
            .await?;
        sql::trim_token_ui_sessions(session.token_id, per_token, "MAX")
            .execute(&mut *tx)
            .await?;
        let (kept,) = sql::count_ui_sessions()
            .query_as::<sqlx::Sqlite>()
            .fetch_one(&mut *tx)
            .await?;
        if kept >= max {
            return Ok(false);
        }
        sql::insert_ui_session(&session).execute(&mut *tx).await?;
        tx.commit().await?;
        Ok(true)
    }

    async fn ui_session(&self, id_sha256: &str, now: &str) -> StoreResult<Option<UiSession>> {
        sql::ui_session(id_sha256, now).optional(&self.reader).await
    }

    async fn delete_ui_session(&self, id_sha256: &str) -> StoreResult<()> {
        sql::delete_ui_session(id_sha256)
            .execute(&self.writer)
            .await
    }

    async fn close(&self) {
        SqliteRepository::close(self).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    async fn page_size(repo: &SqliteRepository) -> i64 {
        sqlx::query_scalar("PRAGMA page_size")
            .fetch_one(&repo.reader)
            .await
            .unwrap()
    }

    #[tokio::test]
    async fn a_new_database_gets_large_pages_and_an_old_one_keeps_its_own() {
        let dir = tempfile::TempDir::new().unwrap();
        let new = dir.path().join("new.db");
        let repo = SqliteRepository::connect(&format!("sqlite://{}", new.display()))
            .await
            .unwrap();
        assert_eq!(page_size(&repo).await, i64::from(NEW_DATABASE_PAGE_SIZE));
        repo.close().await;

        // A database made with SQLite's default pages, in WAL mode, as earlier versions made it.
        let old = dir.path().join("old.db");
        let url = format!("sqlite://{}", old.display());
        {
            let options = SqliteConnectOptions::from_str(&url)
                .unwrap()
                .create_if_missing(true)
                .page_size(4096)
                .journal_mode(SqliteJournalMode::Wal);
            let pool = SqlitePool::connect_with(options).await.unwrap();
            sqlx::query("CREATE TABLE before_us (x)")
                .execute(&pool)
                .await
                .unwrap();
            pool.close().await;
        }
        let repo = SqliteRepository::connect(&url).await.unwrap();
        assert_eq!(page_size(&repo).await, 4096);
        let token = repo
            .insert_token(
                NewToken {
                    name: "old-pages".into(),
                    role: crate::auth::Role::Station,
                    serial_prefix: None,
                    token_sha256: "00".repeat(32),
                },
                &|_: &str| false,
            )
            .await
            .unwrap();
        assert_eq!(
            repo.token_by_hash(&"00".repeat(32))
                .await
                .unwrap()
                .map(|t| t.id),
            Some(token.id)
        );
        repo.close().await;
        let reopened = SqliteRepository::connect(&url).await.unwrap();
        assert_eq!(page_size(&reopened).await, 4096);
    }
}
