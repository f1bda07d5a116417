//! The PostgreSQL implementation of [`Repository`], for sites that outgrow one SQLite file.
//!
//! One pool of connections serves reads and writes. Version numbers are allocated without gaps
//! or duplicates, with any number of server processes on one database: every transaction that
//! adds a version or changes the active one first locks the device's row (`SELECT ... FOR NO
//! KEY UPDATE`, [`lock_device_in`]), so writes to one device are
//! serialised by the database, and writes to different devices run in parallel. The
//! `(serial, version)` primary key refuses a duplicate whatever happens.
//!
//! A write waits at most [`DEVICE_QUEUE_TIMEOUT`] for the earlier writes of its device (the
//! device's row lock), at most [`WRITE_BUSY_TIMEOUT`] for any other lock (`lock_timeout`:
//! another process's `LOCK TABLE`) and at most [`POOL_ACQUIRE_TIMEOUT`] for a connection; then
//! it fails with [`StoreError::Busy`], which the API answers 503 with
//! `Retry-After`, as on SQLite. A connection that breaks or a server that is shutting down or
//! starting is [`StoreError::Unreachable`], answered the same way.
//!
//! The methods are in the order of [`super::sqlite`], and the statements that are the same on
//! both backends are both backends' ([`super::sql`], with the rows of [`super::rows`]): what
//! is here is what PostgreSQL does its own way (the device's row lock, `lock_timeout`, the
//! upserts of an upload and a model change, the casts of `find_upload`). The SQL is portable
//! PostgreSQL (no extensions); the schema is in `migrations/postgres/`.

use super::rows::{self, PriorRow, VERSION_COLUMNS};
use super::sql;
use super::writes::{self, Derived, audit_in};
use super::{
    ActiveVersion, AuditEvent, CallerKey, Clash, Device, HistoryFilter, HistoryRow, ModelLimits,
    ModelRecord, NewFit, NewToken, NewUiSession, NewUpload, PriorUpload, RawSession, Repository,
    SessionMeta, StoreError, StoreResult, TokenRecord, UiSession, UploadOutcome, Version,
    WRITE_BUSY_TIMEOUT, YieldCount, now_rfc3339,
};
use crate::turns::Turns;
use async_trait::async_trait;
use sqlx::postgres::{PgConnectOptions, PgConnection, PgPool, PgPoolOptions};
// Every dynamic SQL string here is assembled from constants of this file and of [`super::sql`]
// and [`super::rows`] only; values are always bound, never formatted in.
use sqlx::{AssertSqlSafe, Connection, Postgres, Transaction};
use std::str::FromStr;
use std::time::Duration;

/// How long one attempt at a first connection may take (a server that accepts the TCP
/// connection but does not answer).
pub const ACQUIRE_TIMEOUT: Duration = Duration::from_secs(10);
/// How long `gyrocal serve` waits by default (`--database-wait`) for a database server that
/// refuses connections or is still starting: replicas and PostgreSQL are often started together
/// (a container's health check may pass before the server takes TCP connections).
pub const DEFAULT_STARTUP_WAIT: Duration = Duration::from_secs(30);
/// The first pause between attempts, doubled after each up to [`STARTUP_RETRY_MAX_PAUSE`].
const STARTUP_RETRY_FIRST_PAUSE: Duration = Duration::from_millis(100);
const STARTUP_RETRY_MAX_PAUSE: Duration = Duration::from_secs(1);
/// How long a request waits for a connection of the pool, a free one or a new one, before it
/// fails with [`StoreError::Busy`] (503, `Retry-After`). While the server is down a new
/// connection is refused and sqlx tries again until this time is up: short, so that writes and
/// `/readyz` answer 503 promptly through an outage rather than hang.
pub const POOL_ACQUIRE_TIMEOUT: Duration = Duration::from_secs(2);
/// Longest a statement may run (PostgreSQL's `statement_timeout`), so no query holds a
/// connection and its locks for ever.
pub const STATEMENT_TIMEOUT: &str = "30s";
/// Longest a migration at start-up waits for a lock: for another replica's migration (sqlx's
/// advisory lock) or for the readers of a table it alters, which a running server's queries
/// release within [`STATEMENT_TIMEOUT`]. Migrations run without a statement timeout: they take
/// as long as the data they rewrite.
pub const MIGRATION_LOCK_TIMEOUT: &str = "60s";

/// How long a write waits for the earlier writes of the same device (the device's row lock):
/// as long as a write waits for SQLite's one writer connection.
pub const DEVICE_QUEUE_TIMEOUT: Duration = super::sqlite::WRITER_ACQUIRE_TIMEOUT;

/// The tables an upload writes, whose write locks [`Repository::writable`] takes.
const WRITTEN_TABLES: &str = "devices, sessions, coefficient_sets, active_versions, audit_events";

pub struct PostgresRepository {
    pool: PgPool,
    /// This process's uploads, one of a device at a time (see [`crate::turns`]).
    uploads: Turns,
}

impl PostgresRepository {
    /// Connects to the database at `url` (`postgres://user:password@host:port/database`, any
    /// parameter libpq's URLs take) and applies the embedded migrations. Several processes may
    /// start at once: sqlx's migrator holds an advisory lock while it migrates. A server that
    /// is not reachable fails at once (the CLI's commands); see [`Self::connect_waiting`].
    pub async fn connect(url: &str) -> StoreResult<Self> {
        Self::connect_waiting(url, Duration::ZERO).await
    }

    /// [`Self::connect`], except that while the server refuses connections or says it is
    /// starting ([`StoreError::Unreachable`]) the first connection is tried again until
    /// `startup_wait` has passed; any other failure (a wrong password, an unknown database or
    /// host) is returned at once.
    pub async fn connect_waiting(url: &str, startup_wait: Duration) -> StoreResult<Self> {
        let base = PgConnectOptions::from_str(url)?.application_name("gyrocal");
        let lock_timeout = format!("{}ms", WRITE_BUSY_TIMEOUT.as_millis());
        let options = base.clone().options([
            ("statement_timeout", STATEMENT_TIMEOUT),
            ("lock_timeout", lock_timeout.as_str()),
        ]);
        let migrating = base.options([
            ("statement_timeout", "0"),
            ("lock_timeout", MIGRATION_LOCK_TIMEOUT),
        ]);
        // One connection first, for the migrations: a wrong host, password or database fails
        // here at once with PostgreSQL's own reason, where the pool would retry until its
        // acquire timeout and report only that it timed out.
        let mut first = first_connection(&migrating, startup_wait).await?;
        sqlx::migrate!("./migrations/postgres")
            .run(&mut first)
            .await?;
        first.close().await?;
        let pool = PgPoolOptions::new()
            .max_connections(Self::pool_size())
            .acquire_timeout(POOL_ACQUIRE_TIMEOUT)
            .connect_with(options)
            .await?;
        Ok(Self {
            pool,
            uploads: Turns::default(),
        })
    }

    /// Connections per process: twice the cores, at least 10 (sqlx's default). A connection
    /// mostly waits (for the network, for PostgreSQL's disk, for a device's earlier write), so
    /// the floor is set by concurrency, not by cores: with 4 on two cores, the soak's 96
    /// clients got 503s from the 2 s acquire timeout whenever the machine was loaded.
    /// Several replicas add up: keep the sum under the server's `max_connections` (100 by
    /// default).
    pub fn pool_size() -> u32 {
        std::thread::available_parallelism().map_or(10, |n| (n.get() * 2).max(10)) as u32
    }

    /// The pool, for the transfer from SQLite ([`super::transfer`]).
    pub(super) fn pool(&self) -> &PgPool {
        &self.pool
    }

    /// Closes the pool.
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Inserts the next version of `serial` for `session_id`, judged by `judged_model`, makes it
    /// active, audits both. The caller holds the device's row lock ([`lock_device_in`]) and
    /// gives the device's model as read under it, so no model change commits between the check
    /// and the version; the model must be `judged_model`.
    async fn insert_version_in(
        tx: &mut Transaction<'_, Postgres>,
        serial: &str,
        device_model: Option<String>,
        session_id: i64,
        actor: &str,
        judged_model: Option<&str>,
        fit: NewFit,
    ) -> StoreResult<UploadOutcome> {
        if device_model.as_deref() != judged_model {
            return Err(StoreError::ModelConflict {
                serial: serial.to_string(),
                device: device_model,
                request: judged_model.map(str::to_string),
            });
        }
        // The station, scale factors and biases: the trigger `coefficient_sets_derived`.
        let derived = Derived::NONE;
        writes::insert_version_in(tx, serial, session_id, actor, judged_model, fit, derived).await
    }
}

/// The first connection of [`PostgresRepository::connect_waiting`]: tried again, with pauses from
/// [`STARTUP_RETRY_FIRST_PAUSE`] doubling to [`STARTUP_RETRY_MAX_PAUSE`], while the server is
/// unreachable and `wait` has not passed; each attempt bounded by [`ACQUIRE_TIMEOUT`].
async fn first_connection(options: &PgConnectOptions, wait: Duration) -> StoreResult<PgConnection> {
    let deadline = tokio::time::Instant::now() + wait;
    let mut pause = STARTUP_RETRY_FIRST_PAUSE;
    loop {
        let error = match tokio::time::timeout(ACQUIRE_TIMEOUT, PgConnection::connect_with(options))
            .await
        {
            Ok(Ok(connection)) => return Ok(connection),
            Ok(Err(e)) => StoreError::from(e),
            Err(_) => StoreError::Unreachable(sqlx::Error::Io(std::io::Error::new(
                std::io::ErrorKind::TimedOut,
                format!("no connection within {} s", ACQUIRE_TIMEOUT.as_secs()),
            ))),
        };
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        if !matches!(error, StoreError::Unreachable(_)) || left.is_zero() {
            return Err(error);
        }
        tracing::warn!(
            error = %error,
            retry_in_ms = pause.as_millis() as u64,
            gives_up_in_ms = left.as_millis() as u64,
            "the database server is not taking connections yet"
        );
        tokio::time::sleep(pause.min(left)).await;
        pause = (pause * 2).min(STARTUP_RETRY_MAX_PAUSE);
    }
}

/// Locks the registry of models until the transaction ends: registrations happen one at a time
/// across replicas, so that two look-alikes cannot both pass the check (reads go on).
async fn lock_models_in(tx: &mut Transaction<'_, Postgres>) -> StoreResult<()> {
    sqlx::query("LOCK TABLE models IN SHARE ROW EXCLUSIVE MODE")
        .execute(&mut **tx)
        .await?;
    Ok(())
}

/// Locks the device's row until the transaction ends and returns the device's model: the
/// writes of one device (new versions, activations, model changes) happen one after the other,
/// in every process on the database, and the generations they allocate increase in the order
/// they commit. `None` if the device has no row.
///
/// The wait is the device's queue of writes, so it gets [`DEVICE_QUEUE_TIMEOUT`] (as long as
/// SQLite's writes wait for its one writer), not the [`WRITE_BUSY_TIMEOUT`] that every other lock
/// gets: four stations uploading one device at once queue here for each other's commits, and on
/// a loaded machine that queue outlasted 2 s (the soak's one 503 in a CI run). The timeout is
/// set for this statement only (`set_config(..., true)` lasts to the transaction's end, so it is
/// put back at once). `FOR NO KEY UPDATE`, not `FOR UPDATE`: it shuts out the other writers of
/// the device but not the foreign-key checks (`FOR KEY SHARE`) of sessions being inserted for
/// it, so an upload stores its raw bytes while an earlier upload of the device holds the lock.
async fn lock_device_in(
    tx: &mut Transaction<'_, Postgres>,
    serial: &str,
) -> StoreResult<Option<Option<String>>> {
    set_lock_timeout_in(tx, DEVICE_QUEUE_TIMEOUT).await?;
    let model: Option<(Option<String>,)> =
        sqlx::query_as("SELECT model FROM devices WHERE serial = $1 FOR NO KEY UPDATE")
            .bind(serial)
            .fetch_optional(&mut **tx)
            .await?;
    set_lock_timeout_in(tx, WRITE_BUSY_TIMEOUT).await?;
    Ok(model.map(|(m,)| m))
}

/// Sets `lock_timeout` until the transaction ends (or until set again).
async fn set_lock_timeout_in(
    tx: &mut Transaction<'_, Postgres>,
    timeout: Duration,
) -> StoreResult<()> {
    sqlx::query("SELECT set_config('lock_timeout', $1, true)")
        .bind(format!("{}ms", timeout.as_millis()))
        .execute(&mut **tx)
        .await?;
    Ok(())
}

#[async_trait]
impl Repository for PostgresRepository {
    async fn ping(&self) -> StoreResult<()> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    async fn writable(&self) -> StoreResult<()> {
        let mut tx = self.pool.begin().await?;
        let (in_recovery, read_only): (bool, String) =
            sqlx::query_as("SELECT pg_is_in_recovery(), current_setting('transaction_read_only')")
                .fetch_one(&mut *tx)
                .await?;
        if in_recovery {
            return Err(StoreError::ReadOnly(
                "the server is a standby in recovery; connect to the primary".into(),
            ));
        }
        if read_only == "on" {
            return Err(StoreError::ReadOnly(
                "transactions are read-only (default_transaction_read_only is on)".into(),
            ));
        }
        // The locks every INSERT and UPDATE takes: they wait (up to `lock_timeout`) only for a
        // lock that shuts writers out, e.g. another process's `LOCK TABLE`. Rolled back at once.
        sqlx::query(AssertSqlSafe(format!(
            "LOCK TABLE {WRITTEN_TABLES} IN ROW EXCLUSIVE MODE"
        )))
        .execute(&mut *tx)
        .await?;
        tx.rollback().await?;
        Ok(())
    }

    async fn list_devices(&self) -> StoreResult<Vec<Device>> {
        sql::devices().all(&self.pool).await
    }

    async fn device(&self, serial: &str) -> StoreResult<Option<Device>> {
        sql::device(serial).optional(&self.pool).await
    }

    async fn devices_by_prefix(&self, prefix: &str, limit: i64) -> StoreResult<Vec<Device>> {
        sql::devices_by_prefix(prefix, limit).all(&self.pool).await
    }

    async fn find_upload(
        &self,
        serial: &str,
        sha256: &str,
        key: Option<CallerKey<'_>>,
    ) -> StoreResult<Option<PriorUpload>> {
        // The session found by the caller's key first, else by the bytes; of it, the version
        // first fitted from it (a refit adds later ones). COALESCE: a session from before access
        // control has no `uploaded_by`, and NULL would sort first.
        let sql = format!(
            "SELECT {VERSION_COLUMNS}, s.sha256 AS session_sha256, \
             COALESCE($3::bigint IS NOT NULL AND s.uploaded_by = $3 \
                AND s.scoped_idempotency_key = $4::text, false) AS by_key \
             FROM sessions s \
             JOIN coefficient_sets c ON c.session_id = s.id \
             LEFT JOIN active_versions a ON a.serial = c.serial AND a.version = c.version \
             WHERE s.serial = $1 AND (s.sha256 = $2 \
                OR ($3::bigint IS NOT NULL AND s.uploaded_by = $3 \
                    AND s.scoped_idempotency_key = $4::text)) \
             ORDER BY by_key DESC, c.version LIMIT 1"
        );
        let row = sqlx::query_as::<_, PriorRow>(AssertSqlSafe(sql))
            .bind(serial)
            .bind(sha256)
            .bind(key.map(|k| k.token_id))
            .bind(key.map(|k| k.key))
            .fetch_optional(&self.pool)
            .await?;
        row.map(PriorUpload::try_from).transpose()
    }

    async fn insert_upload(&self, u: NewUpload) -> StoreResult<UploadOutcome> {
        let _turn = self
            .uploads
            .turn(&u.serial, DEVICE_QUEUE_TIMEOUT)
            .await
            .map_err(|_| StoreError::DeviceBusy {
                serial: u.serial.clone(),
                waited: DEVICE_QUEUE_TIMEOUT,
            })?;
        let mut tx = self.pool.begin().await?;
        let now = now_rfc3339();
        // The device's row, new or not, with no lock on an existing one (`DO NOTHING`): the raw
        // bytes go in before this upload queues behind the device's other writes, so the lock
        // is held for the small rows and the commit only. A new device's row is the one wait
        // here: a second first upload waits for the first's commit (within `lock_timeout`).
        sqlx::query(
            "INSERT INTO devices (serial, model, revision, first_seen) VALUES ($1, $2, $3, $4) \
             ON CONFLICT (serial) DO NOTHING",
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
        // Now the device's lock, until the commit. An upload gives a device its model only if
        // it has none (the model after the update below); [`Self::insert_version_in`] then
        // refuses a fit judged by any other model than the device's.
        let device_model = lock_device_in(&mut tx, &u.serial)
            .await?
            .ok_or_else(|| StoreError::from(sqlx::Error::RowNotFound))?
            .or_else(|| u.model.clone());
        sqlx::query(
            "UPDATE devices SET model = COALESCE(model, $2), revision = COALESCE($3, revision) \
             WHERE serial = $1 AND ((model IS NULL AND $2::text IS NOT NULL) \
             OR revision IS DISTINCT FROM COALESCE($3::text, revision))",
        )
        .bind(&u.serial)
        .bind(&u.model)
        .bind(&u.revision)
        .execute(&mut *tx)
        .await?;
        let outcome = Self::insert_version_in(
            &mut tx,
            &u.serial,
            device_model,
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
        let mut tx = self.pool.begin().await?;
        let serial = sql::session_serial(session_id)
            .query_as()
            .fetch_optional(&mut *tx)
            .await?;
        let Some((serial,)) = serial else {
            return Ok(None);
        };
        let device_model = lock_device_in(&mut tx, &serial)
            .await?
            .ok_or_else(|| StoreError::from(sqlx::Error::RowNotFound))?;
        let outcome = Self::insert_version_in(
            &mut tx,
            &serial,
            device_model,
            session_id,
            actor,
            judged_model,
            fit,
        )
        .await?;
        tx.commit().await?;
        Ok(Some(outcome))
    }

    async fn set_model(&self, serial: &str, model: &str, actor: &str) -> StoreResult<Device> {
        let mut tx = self.pool.begin().await?;
        let now = now_rfc3339();
        // The device's row, created without a model if it is new, then locked: the model read
        // is the one this change replaces, whatever uploads run beside it.
        sqlx::query(
            "INSERT INTO devices (serial, model, first_seen) VALUES ($1, NULL, $2) \
             ON CONFLICT (serial) DO NOTHING",
        )
        .bind(serial)
        .bind(&now)
        .execute(&mut *tx)
        .await?;
        let before = lock_device_in(&mut tx, serial)
            .await?
            .ok_or_else(|| StoreError::from(sqlx::Error::RowNotFound))?;
        let detail = match &before {
            Some(old) if old == model => None,
            Some(old) => Some(format!("model {old:?} -> {model:?}")),
            None => Some(format!("model set to {model:?}")),
        };
        if let Some(detail) = &detail {
            sqlx::query("UPDATE devices SET model = $2 WHERE serial = $1")
                .bind(serial)
                .bind(model)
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
        sql::sessions_of(serial).all(&self.pool).await
    }

    async fn session(&self, id: i64) -> StoreResult<Option<SessionMeta>> {
        sql::session(id).optional(&self.pool).await
    }

    async fn raw_session(&self, id: i64) -> StoreResult<Option<RawSession>> {
        sql::raw_session(id).optional(&self.pool).await
    }

    async fn active_version(&self, serial: &str) -> StoreResult<Option<ActiveVersion>> {
        sql::active_version(serial).optional(&self.pool).await
    }

    async fn versions(&self, serial: &str) -> StoreResult<Vec<Version>> {
        sql::versions(serial).all(&self.pool).await
    }

    async fn version(&self, serial: &str, version: i64) -> StoreResult<Option<Version>> {
        sql::version(serial, version).optional(&self.pool).await
    }

    async fn activate(
        &self,
        serial: &str,
        version: i64,
        actor: &str,
    ) -> StoreResult<Option<ActiveVersion>> {
        let mut tx = self.pool.begin().await?;
        lock_device_in(&mut tx, serial).await?;
        let activated = writes::activate_in(&mut tx, serial, version, actor).await?;
        if activated.is_some() {
            tx.commit().await?;
        }
        Ok(activated)
    }

    async fn history(&self, f: &HistoryFilter) -> StoreResult<(Vec<HistoryRow>, i64)> {
        // Each version counts under the model it was judged by, not the device's model now.
        let found = sql::history_page(f).all(&self.pool).await?;
        let (total,) = sql::history_count(f)
            .query_as()
            .fetch_one(&self.pool)
            .await?;
        Ok((found, total))
    }

    async fn latest_history(&self, f: &HistoryFilter) -> StoreResult<Vec<HistoryRow>> {
        let mut found: Vec<HistoryRow> = sql::latest_history(f).all(&self.pool).await?;
        found.reverse();
        Ok(found)
    }

    async fn history_row(&self, serial: &str, version: i64) -> StoreResult<Option<HistoryRow>> {
        sql::history_row(serial, version).optional(&self.pool).await
    }

    async fn yield_counts(&self, f: &HistoryFilter) -> StoreResult<Vec<YieldCount>> {
        let rows = sql::yield_counts(f)
            .query_as()
            .fetch_all(&self.pool)
            .await?;
        Ok(rows::sorted_counts(rows))
    }

    async fn worst_stage2(&self, f: &HistoryFilter) -> StoreResult<Vec<f64>> {
        let rows = sql::worst_stage2(f, "GREATEST")
            .query_as()
            .fetch_all(&self.pool)
            .await?;
        Ok(rows.into_iter().map(|(worst,)| worst).collect())
    }

    async fn audit(&self, serial: &str) -> StoreResult<Vec<AuditEvent>> {
        sql::audit(serial).all(&self.pool).await
    }

    async fn insert_token(&self, t: NewToken, clash: Clash<'_>) -> StoreResult<TokenRecord> {
        let now = now_rfc3339();
        let mut tx = self.pool.begin().await?;
        // One new token at a time across replicas, so that two look-alikes cannot both pass
        // the check (revocations wait the moment it takes).
        sqlx::query("LOCK TABLE api_tokens IN SHARE ROW EXCLUSIVE MODE")
            .execute(&mut *tx)
            .await?;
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
        sql::token_by_hash(token_sha256).optional(&self.pool).await
    }

    async fn list_tokens(&self) -> StoreResult<Vec<TokenRecord>> {
        sql::tokens().all(&self.pool).await
    }

    async fn revoke_token(&self, name: &str) -> StoreResult<Option<TokenRecord>> {
        sql::revoke_token(name, &now_rfc3339())
            .optional(&self.pool)
            .await
    }

    async fn limits(&self, model: &str) -> StoreResult<Option<ModelLimits>> {
        sql::limits(model).optional(&self.pool).await
    }

    async fn set_limits(&self, l: ModelLimits, clash: Clash<'_>) -> StoreResult<bool> {
        let mut tx = self.pool.begin().await?;
        lock_models_in(&mut tx).await?;
        let registered =
            writes::register_model_in(&mut tx, &l.model, &l.updated_by, &l.updated_at, clash)
                .await?;
        sql::upsert_limits(&l).execute(&mut *tx).await?;
        sql::insert_limits_change(&l).execute(&mut *tx).await?;
        tx.commit().await?;
        Ok(registered)
    }

    async fn models(&self) -> StoreResult<Vec<ModelRecord>> {
        sql::models().all(&self.pool).await
    }

    async fn model(&self, name: &str) -> StoreResult<Option<ModelRecord>> {
        sql::model(name).optional(&self.pool).await
    }

    async fn register_model(
        &self,
        name: &str,
        actor: &str,
        clash: Clash<'_>,
    ) -> StoreResult<(ModelRecord, bool)> {
        let mut tx = self.pool.begin().await?;
        lock_models_in(&mut tx).await?;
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
        sql::limits_changes(model, limit).all(&self.pool).await
    }

    async fn insert_ui_session(
        &self,
        session: NewUiSession,
        now: &str,
        max: i64,
        per_token: i64,
    ) -> StoreResult<bool> {
        let mut tx = self.pool.begin().await?;
        // One sign-in at a time across replicas, so that the bounds hold.
        sqlx::query("LOCK TABLE ui_sessions IN SHARE ROW EXCLUSIVE MODE")
            .execute(&mut *tx)
            .await?;
        sql::delete_expired_ui_sessions(now)
            .execute(&mut *tx)
            .await?;
        sql::trim_token_ui_sessions(session.token_id, per_token, "GREATEST")
            .execute(&mut *tx)
            .await?;
        let (kept,) = sql::count_ui_sessions()
            .query_as::<sqlx::Postgres>()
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
        sql::ui_session(id_sha256, now).optional(&self.pool).await
    }

    async fn delete_ui_session(&self, id_sha256: &str) -> StoreResult<()> {
        sql::delete_ui_session(id_sha256).execute(&self.pool).await
    }

    async fn close(&self) {
        PostgresRepository::close(self).await;
    }

    fn changes(&self) -> Option<tokio::sync::mpsc::Receiver<super::changes::Change>> {
        Some(super::changes::postgres_feed(self.pool.clone()))
    }
}
