//! The statements both backends run as they are: portable SQL text with the values to bind to
//! it, and the row type it reads. What differs between the dialects (locks, the upserts that
//! differ, casts, what a trigger fills on PostgreSQL and the statement fills on SQLite) stays
//! in [`super::sqlite`] and [`super::postgres`].
//!
//! Placeholders are PostgreSQL's `$1`, `$2`, ... on both backends. SQLite takes `$N` as a
//! parameter named `$N`, and sqlx-sqlite binds a parameter named `$N` (or `?N`) to the N-th
//! value bound (`SqliteArguments::bind` in sqlx-sqlite 0.9), so `$N` means the same value on
//! both, however often and in whatever order it appears.
//!
//! A [`Statement`] keeps its values in a [`Value`] each and encodes them with the backend's own
//! `Encode` of the same Rust type the backends bound before (`&str`, `i64`, `f64`, `bool`,
//! `&[u8]`, and their `Option`s), so each value reaches the database with the same type.

use super::rows::{
    self, AUDIT_SELECT, ActiveRow, AuditRow, DEVICE_SELECT, DeviceRow, HISTORY_COLUMNS,
    HISTORY_FROM, HistoryDbRow, LIMITS_CHANGES_SELECT, LIMITS_SELECT, LimitsRow, MODEL_SELECT,
    ModelRow, RAW_SELECT, RawRow, SESSION_SELECT, SessionRow, TOKEN_COLUMNS, TokenRow,
    UI_SESSION_COLUMNS, UiSessionRow, VERSION_COLUMNS, VersionRow, YieldDbRow,
};
use super::{HistoryFilter, ModelLimits, NewFit, NewToken, NewUiSession, NewUpload, StoreError};
use sqlx::query::{Map, Query};
use sqlx::{
    AssertSqlSafe, Database, Encode, Executor, FromRow, IntoArguments, Postgres, Sqlite, Type,
};
use std::borrow::Cow;
use std::marker::PhantomData;

/// One value bound to a placeholder.
pub(super) enum Value<'a> {
    Text(Cow<'a, str>),
    OptText(Option<Cow<'a, str>>),
    Int(i64),
    OptInt(Option<i64>),
    Real(f64),
    Bool(bool),
    Bytes(&'a [u8]),
}

impl<'a> From<&'a str> for Value<'a> {
    fn from(v: &'a str) -> Self {
        Value::Text(Cow::Borrowed(v))
    }
}

impl<'a> From<&'a String> for Value<'a> {
    fn from(v: &'a String) -> Self {
        Value::Text(Cow::Borrowed(v))
    }
}

impl From<String> for Value<'_> {
    fn from(v: String) -> Self {
        Value::Text(Cow::Owned(v))
    }
}

impl<'a> From<Option<&'a str>> for Value<'a> {
    fn from(v: Option<&'a str>) -> Self {
        Value::OptText(v.map(Cow::Borrowed))
    }
}

impl<'a> From<&'a Option<String>> for Value<'a> {
    fn from(v: &'a Option<String>) -> Self {
        Value::OptText(v.as_deref().map(Cow::Borrowed))
    }
}

impl From<Option<String>> for Value<'_> {
    fn from(v: Option<String>) -> Self {
        Value::OptText(v.map(Cow::Owned))
    }
}

impl From<i64> for Value<'_> {
    fn from(v: i64) -> Self {
        Value::Int(v)
    }
}

impl From<Option<i64>> for Value<'_> {
    fn from(v: Option<i64>) -> Self {
        Value::OptInt(v)
    }
}

impl From<f64> for Value<'_> {
    fn from(v: f64) -> Self {
        Value::Real(v)
    }
}

impl From<bool> for Value<'_> {
    fn from(v: bool) -> Self {
        Value::Bool(v)
    }
}

impl<'a> From<&'a [u8]> for Value<'a> {
    fn from(v: &'a [u8]) -> Self {
        Value::Bytes(v)
    }
}

/// A backend the statements run on: how it binds a [`Value`].
pub(super) trait Backend: Database<Arguments: IntoArguments<Self>> {
    fn bind(query: Query<'static, Self, Self::Arguments>, value: Value<'_>) -> RawQuery<Self>;
}

/// A sqlx query of the statement's text with owned arguments.
pub(super) type RawQuery<DB> = Query<'static, DB, <DB as Database>::Arguments>;

/// A [`RawQuery`] whose rows are read as `R`.
pub(super) type RowQuery<DB, R> = Map<
    'static,
    DB,
    fn(<DB as Database>::Row) -> Result<R, sqlx::Error>,
    <DB as Database>::Arguments,
>;

impl Backend for Sqlite {
    fn bind(query: RawQuery<Self>, value: Value<'_>) -> RawQuery<Self> {
        bind_value(query, value)
    }
}

impl Backend for Postgres {
    fn bind(query: RawQuery<Self>, value: Value<'_>) -> RawQuery<Self> {
        bind_value(query, value)
    }
}

/// Binds `value` as its Rust type, with `DB`'s encoding of it (an encoding error surfaces
/// when the query runs, as with any `bind`).
fn bind_value<DB>(query: RawQuery<DB>, value: Value<'_>) -> RawQuery<DB>
where
    DB: Database,
    for<'t> &'t str: Encode<'t, DB> + Type<DB>,
    for<'t> Option<&'t str>: Encode<'t, DB> + Type<DB>,
    for<'t> i64: Encode<'t, DB> + Type<DB>,
    for<'t> Option<i64>: Encode<'t, DB> + Type<DB>,
    for<'t> f64: Encode<'t, DB> + Type<DB>,
    for<'t> bool: Encode<'t, DB> + Type<DB>,
    for<'t> &'t [u8]: Encode<'t, DB> + Type<DB>,
{
    match value {
        Value::Text(v) => query.bind(v.as_ref()),
        Value::OptText(v) => query.bind(v.as_deref()),
        Value::Int(v) => query.bind(v),
        Value::OptInt(v) => query.bind(v),
        Value::Real(v) => query.bind(v),
        Value::Bool(v) => query.bind(v),
        Value::Bytes(v) => query.bind(v),
    }
}

fn from_row<DB: Database, R: for<'r> FromRow<'r, DB::Row>>(row: DB::Row) -> Result<R, sqlx::Error> {
    R::from_row(&row)
}

/// SQL text, its values in placeholder order, and `R`, the row it reads (`()` for none).
pub(super) struct Statement<'a, R = ()> {
    sql: Cow<'static, str>,
    values: Vec<Value<'a>>,
    row: PhantomData<fn() -> R>,
}

impl<'a, R> Statement<'a, R> {
    /// `sql` is assembled from this module's and [`super::rows`]' constants only; values are
    /// always bound, never formatted in.
    pub fn new(sql: impl Into<Cow<'static, str>>) -> Self {
        Statement {
            sql: sql.into(),
            values: Vec::new(),
            row: PhantomData,
        }
    }

    /// Binds the next placeholder.
    pub fn bind(mut self, value: impl Into<Value<'a>>) -> Self {
        self.values.push(value.into());
        self
    }

    /// The statement as a sqlx query.
    pub fn query<DB: Backend>(self) -> RawQuery<DB> {
        let query = sqlx::query(AssertSqlSafe(self.sql));
        self.values.into_iter().fold(query, DB::bind)
    }

    /// The statement as a sqlx query of rows `R`.
    pub fn query_as<DB: Backend>(self) -> RowQuery<DB, R>
    where
        R: Send + Unpin + for<'r> FromRow<'r, DB::Row>,
    {
        self.query()
            .try_map(from_row::<DB, R> as fn(DB::Row) -> Result<R, sqlx::Error>)
    }

    /// Runs it for its effect.
    pub async fn execute<'c, DB, E>(self, executor: E) -> Result<(), StoreError>
    where
        DB: Backend,
        E: Executor<'c, Database = DB>,
    {
        executor.execute(self.query::<DB>()).await?;
        Ok(())
    }

    /// The row it reads, if any, as `T`.
    pub async fn optional<'c, DB, E, T>(self, executor: E) -> Result<Option<T>, StoreError>
    where
        DB: Backend,
        E: 'c + Executor<'c, Database = DB>,
        R: Send + Unpin + for<'r> FromRow<'r, DB::Row> + 'c,
        T: TryFrom<R, Error = StoreError>,
    {
        let row = self.query_as().fetch_optional(executor).await?;
        row.map(T::try_from).transpose()
    }

    /// Every row it reads, as `T`, stopping at the first corrupt one.
    pub async fn all<'c, DB, E, T>(self, executor: E) -> Result<Vec<T>, StoreError>
    where
        DB: Backend,
        E: 'c + Executor<'c, Database = DB>,
        R: Send + Unpin + for<'r> FromRow<'r, DB::Row> + 'c,
        T: TryFrom<R, Error = StoreError>,
    {
        rows::all(self.query_as().fetch_all(executor).await?)
    }
}

impl Statement<'_, (i64,)> {
    /// Runs an insert `... RETURNING id` and returns the id; a row that breaks a unique
    /// constraint is [`StoreError::Conflict`] with `conflict`'s message.
    pub async fn insert_id<'c, DB, E>(
        self,
        executor: E,
        conflict: impl FnOnce() -> String,
    ) -> Result<i64, StoreError>
    where
        DB: Backend,
        E: 'c + Executor<'c, Database = DB>,
        (i64,): for<'r> FromRow<'r, DB::Row>,
    {
        match self.query_as().fetch_one(executor).await {
            Ok((id,)) => Ok(id),
            Err(sqlx::Error::Database(e)) if e.is_unique_violation() => {
                Err(StoreError::Conflict(conflict()))
            }
            Err(e) => Err(e.into()),
        }
    }
}

// The devices.

pub(super) fn devices() -> Statement<'static, DeviceRow> {
    Statement::new(format!("{DEVICE_SELECT} ORDER BY d.serial"))
}

pub(super) fn device(serial: &str) -> Statement<'_, DeviceRow> {
    Statement::new(format!("{DEVICE_SELECT} WHERE d.serial = $1")).bind(serial)
}

/// The first `limit` devices whose serial starts with `prefix`, from the serial's index: the
/// range from the prefix to [`rows::prefix_end`].
pub(super) fn devices_by_prefix(prefix: &str, limit: i64) -> Statement<'_, DeviceRow> {
    let end = rows::prefix_end(prefix);
    let statement = Statement::new(rows::devices_by_prefix_sql(end.is_some())).bind(prefix);
    match end {
        Some(end) => statement.bind(end),
        None => statement,
    }
    .bind(limit)
}

// The sessions.

pub(super) fn sessions_of(serial: &str) -> Statement<'_, SessionRow> {
    Statement::new(format!("{SESSION_SELECT} WHERE serial = $1 ORDER BY id")).bind(serial)
}

pub(super) fn session(id: i64) -> Statement<'static, SessionRow> {
    Statement::new(format!("{SESSION_SELECT} WHERE id = $1")).bind(id)
}

pub(super) fn raw_session(id: i64) -> Statement<'static, RawRow> {
    Statement::new(format!("{RAW_SELECT} WHERE id = $1")).bind(id)
}

/// The serial of a session (for a refit).
pub(super) fn session_serial(id: i64) -> Statement<'static, (String,)> {
    Statement::new("SELECT serial FROM sessions WHERE id = $1").bind(id)
}

/// The insert of an upload's session, returning its id. A unique violation is a session with
/// the same bytes or idempotency key.
pub(super) fn insert_session<'a>(u: &'a NewUpload, now: &'a str) -> Statement<'a, (i64,)> {
    let (codec, client_gzip, raw) = u.raw.columns();
    Statement::new(
        "INSERT INTO sessions (serial, station, operator, uploaded_at, content_type, raw, \
         client_gzip, raw_codec, sha256, size_bytes, row_count, steps_json, settings_json, \
         scoped_idempotency_key, uploaded_by) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15) \
         RETURNING id",
    )
    .bind(&u.serial)
    .bind(&u.station)
    .bind(&u.operator)
    .bind(now)
    .bind(&u.content_type)
    .bind(raw)
    .bind(client_gzip)
    .bind(codec)
    .bind(&u.sha256)
    .bind(u.size_bytes)
    .bind(u.row_count)
    .bind(&u.steps_json)
    .bind(&u.settings_json)
    .bind(&u.idempotency_key)
    .bind(u.uploaded_by)
}

// The versions.

/// The number the next version of `serial` gets.
pub(super) fn next_version(serial: &str) -> Statement<'_, (i64,)> {
    Statement::new("SELECT COALESCE(MAX(version), 0) + 1 FROM coefficient_sets WHERE serial = $1")
        .bind(serial)
}

/// A version about to be written.
pub(super) struct NewVersionRow<'a> {
    pub serial: &'a str,
    pub version: i64,
    pub session_id: i64,
    pub created_at: &'a str,
    pub created_by: &'a str,
    pub judged_model: Option<&'a str>,
    pub fit: &'a NewFit,
}

/// The insert of a version's own columns (`$1` to `$21`; `$3` is the session's id, `$6` the
/// coefficient set's JSON). `derived_columns` and `derived_values` (each empty or starting
/// with a comma) add columns whose values the statement derives from these, for a backend
/// without a trigger that fills them.
pub(super) fn insert_version<'a>(
    v: &NewVersionRow<'a>,
    derived_columns: &str,
    derived_values: &str,
) -> Statement<'a> {
    let [x, y, z] = &v.fit.rms;
    Statement::new(format!(
        "INSERT INTO coefficient_sets (serial, version, session_id, created_at, created_by, \
         coefficients_json, algorithm_version, rms_raw_x, rms_raw_y, rms_raw_z, \
         rms_stage1_x, rms_stage1_y, rms_stage1_z, rms_stage2_x, rms_stage2_y, rms_stage2_z, \
         reduction_x, reduction_y, reduction_z, rejected_reasons, judged_model{derived_columns}) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16, $17, \
         $18, $19, $20, $21{derived_values})"
    ))
    .bind(v.serial)
    .bind(v.version)
    .bind(v.session_id)
    .bind(v.created_at)
    .bind(v.created_by)
    .bind(&v.fit.coefficients_json)
    .bind(&v.fit.algorithm_version)
    .bind(x.rms_raw_dps)
    .bind(y.rms_raw_dps)
    .bind(z.rms_raw_dps)
    .bind(x.rms_stage1_dps)
    .bind(y.rms_stage1_dps)
    .bind(z.rms_stage1_dps)
    .bind(x.rms_stage2_dps)
    .bind(y.rms_stage2_dps)
    .bind(z.rms_stage2_dps)
    .bind(x.reduction_pct)
    .bind(y.reduction_pct)
    .bind(z.reduction_pct)
    .bind(
        v.fit
            .rejected_reasons
            .as_ref()
            .map(|r| rows::reasons_json(r)),
    )
    .bind(v.judged_model)
}

pub(super) fn version(serial: &str, version: i64) -> Statement<'_, VersionRow> {
    Statement::new(format!(
        "SELECT {VERSION_COLUMNS} FROM coefficient_sets c \
         LEFT JOIN active_versions a ON a.serial = c.serial AND a.version = c.version \
         WHERE c.serial = $1 AND c.version = $2"
    ))
    .bind(serial)
    .bind(version)
}

pub(super) fn versions(serial: &str) -> Statement<'_, VersionRow> {
    Statement::new(format!(
        "SELECT {VERSION_COLUMNS} FROM coefficient_sets c \
         LEFT JOIN active_versions a ON a.serial = c.serial AND a.version = c.version \
         WHERE c.serial = $1 ORDER BY c.version"
    ))
    .bind(serial)
}

pub(super) fn active_version(serial: &str) -> Statement<'_, ActiveRow> {
    Statement::new(format!(
        "SELECT {VERSION_COLUMNS}, a.generation AS generation FROM active_versions a \
         JOIN coefficient_sets c ON c.serial = a.serial AND c.version = a.version \
         WHERE a.serial = $1"
    ))
    .bind(serial)
}

/// Makes `version` the active one of `serial` with `generation`.
pub(super) fn upsert_active<'a>(
    serial: &'a str,
    version: i64,
    activated_at: &'a str,
    activated_by: &'a str,
    generation: i64,
) -> Statement<'a> {
    Statement::new(
        "INSERT INTO active_versions (serial, version, activated_at, activated_by, generation) \
         VALUES ($1, $2, $3, $4, $5) \
         ON CONFLICT (serial) DO UPDATE SET version = excluded.version, \
         activated_at = excluded.activated_at, activated_by = excluded.activated_by, \
         generation = excluded.generation",
    )
    .bind(serial)
    .bind(version)
    .bind(activated_at)
    .bind(activated_by)
    .bind(generation)
}

// The history ([`rows::history_where`] and the SQL built on it).

/// A page of the history: the filter's values, then its limit and offset.
pub(super) fn history_page(f: &HistoryFilter) -> Statement<'static, HistoryDbRow> {
    let w = rows::history_where(f);
    with_values(rows::history_page_sql(&w), w.values)
        .bind(f.limit)
        .bind(f.offset)
}

/// How many versions match the filter.
pub(super) fn history_count(f: &HistoryFilter) -> Statement<'static, (i64,)> {
    let w = rows::history_where(f);
    with_values(rows::history_count_sql(&w), w.values)
}

/// The newest `f.limit` versions matching the filter, newest first.
pub(super) fn latest_history(f: &HistoryFilter) -> Statement<'static, HistoryDbRow> {
    let w = rows::history_where(f);
    with_values(rows::history_latest_sql(&w), w.values).bind(f.limit)
}

pub(super) fn history_row(serial: &str, version: i64) -> Statement<'_, HistoryDbRow> {
    Statement::new(format!(
        "SELECT {HISTORY_COLUMNS} {HISTORY_FROM} WHERE c.serial = $1 AND c.version = $2"
    ))
    .bind(serial)
    .bind(version)
}

/// The counts per judged model and station; the limit is bound unless it is `i64::MAX`.
pub(super) fn yield_counts(f: &HistoryFilter) -> Statement<'static, YieldDbRow> {
    let w = rows::history_where(f);
    with_limit(
        with_values(rows::yield_counts_sql(&w, f.limit), w.values),
        f.limit,
    )
}

/// Each version's worst stage-2 RMS; `greatest` as [`rows::worst_stage2_sql`]'s.
pub(super) fn worst_stage2(f: &HistoryFilter, greatest: &str) -> Statement<'static, (f64,)> {
    let w = rows::history_where(f);
    let sql = rows::worst_stage2_sql(&w, f.limit, greatest);
    with_limit(with_values(sql, w.values), f.limit)
}

fn with_values<R>(sql: String, values: Vec<String>) -> Statement<'static, R> {
    values
        .into_iter()
        .fold(Statement::new(sql), Statement::bind)
}

fn with_limit<R>(statement: Statement<'static, R>, limit: i64) -> Statement<'static, R> {
    if limit == i64::MAX {
        statement
    } else {
        statement.bind(limit)
    }
}

// The audit trail.

/// The insert of an audit event, returning its id (a device's generation, for an activation).
pub(super) fn insert_audit<'a>(
    at: &'a str,
    actor: &'a str,
    action: &'a str,
    serial: &'a str,
    session_id: Option<i64>,
    version: Option<i64>,
    detail: Option<&'a str>,
) -> Statement<'a, (i64,)> {
    Statement::new(
        "INSERT INTO audit_events (at, actor, action, serial, session_id, version, detail) \
         VALUES ($1, $2, $3, $4, $5, $6, $7) RETURNING id",
    )
    .bind(at)
    .bind(actor)
    .bind(action)
    .bind(serial)
    .bind(session_id)
    .bind(version)
    .bind(detail)
}

pub(super) fn audit(serial: &str) -> Statement<'_, AuditRow> {
    Statement::new(format!("{AUDIT_SELECT} WHERE serial = $1 ORDER BY id")).bind(serial)
}

// The tokens.

/// The insert of a token, returning its id. A unique violation is a name taken.
pub(super) fn insert_token<'a>(t: &'a NewToken, created_at: &'a str) -> Statement<'a, (i64,)> {
    Statement::new(
        "INSERT INTO api_tokens (name, role, serial_prefix, token_sha256, created_at) \
         VALUES ($1, $2, $3, $4, $5) RETURNING id",
    )
    .bind(&t.name)
    .bind(t.role.as_str())
    .bind(&t.serial_prefix)
    .bind(&t.token_sha256)
    .bind(created_at)
}

pub(super) fn token_by_hash(token_sha256: &str) -> Statement<'_, TokenRow> {
    Statement::new(format!(
        "SELECT {TOKEN_COLUMNS} FROM api_tokens WHERE token_sha256 = $1"
    ))
    .bind(token_sha256)
}

pub(super) fn tokens() -> Statement<'static, TokenRow> {
    Statement::new(format!(
        "SELECT {TOKEN_COLUMNS} FROM api_tokens ORDER BY id"
    ))
}

/// Revokes the token named `name` at `now` (or keeps its earlier revocation), returning it.
pub(super) fn revoke_token<'a>(name: &'a str, now: &'a str) -> Statement<'a, TokenRow> {
    Statement::new(format!(
        "UPDATE api_tokens SET revoked_at = COALESCE(revoked_at, $1) WHERE name = $2 \
         RETURNING {TOKEN_COLUMNS}"
    ))
    .bind(now)
    .bind(name)
}

// The acceptance limits.

pub(super) fn limits(model: &str) -> Statement<'_, LimitsRow> {
    Statement::new(format!("{LIMITS_SELECT} WHERE model = $1")).bind(model)
}

pub(super) fn upsert_limits(l: &ModelLimits) -> Statement<'_> {
    Statement::new(
        "INSERT INTO model_limits (model, limits_json, updated_at, updated_by) \
         VALUES ($1, $2, $3, $4) ON CONFLICT (model) DO UPDATE SET \
         limits_json = excluded.limits_json, updated_at = excluded.updated_at, \
         updated_by = excluded.updated_by",
    )
    .bind(&l.model)
    .bind(&l.limits_json)
    .bind(&l.updated_at)
    .bind(&l.updated_by)
}

pub(super) fn insert_limits_change(l: &ModelLimits) -> Statement<'_> {
    Statement::new(
        "INSERT INTO model_limits_changes (model, limits_json, updated_at, updated_by) \
         VALUES ($1, $2, $3, $4)",
    )
    .bind(&l.model)
    .bind(&l.limits_json)
    .bind(&l.updated_at)
    .bind(&l.updated_by)
}

/// The newest `limit` changes of a model's limits, newest first.
pub(super) fn limits_changes(model: &str, limit: i64) -> Statement<'_, LimitsRow> {
    Statement::new(format!(
        "{LIMITS_CHANGES_SELECT} WHERE model = $1 ORDER BY id DESC LIMIT $2"
    ))
    .bind(model)
    .bind(limit)
}

// The registered models.

pub(super) fn models() -> Statement<'static, ModelRow> {
    Statement::new(format!("{MODEL_SELECT} ORDER BY m.name"))
}

pub(super) fn model(name: &str) -> Statement<'_, ModelRow> {
    Statement::new(format!("{MODEL_SELECT} WHERE m.name = $1")).bind(name)
}

pub(super) fn model_names() -> Statement<'static, (String,)> {
    Statement::new("SELECT name FROM models")
}

pub(super) fn insert_model<'a>(name: &'a str, at: &'a str, by: &'a str) -> Statement<'a> {
    Statement::new(
        "INSERT INTO models (name, registered_at, registered_by) VALUES ($1, $2, $3) \
         ON CONFLICT (name) DO NOTHING",
    )
    .bind(name)
    .bind(at)
    .bind(by)
}

pub(super) fn token_names() -> Statement<'static, (String,)> {
    Statement::new("SELECT name FROM api_tokens")
}

// The dashboard's sessions.

pub(super) fn delete_expired_ui_sessions(now: &str) -> Statement<'_> {
    Statement::new("DELETE FROM ui_sessions WHERE expires_at <= $1").bind(now)
}

/// Deletes `token_id`'s own sessions that expire soonest, so that one more leaves it at most
/// `per_token`: a token's sign-ins evict only its own sessions. `greatest` is the backend's
/// function of the largest argument (SQLite's `MAX`, PostgreSQL's `GREATEST`).
pub(super) fn trim_token_ui_sessions(
    token_id: i64,
    per_token: i64,
    greatest: &str,
) -> Statement<'static> {
    Statement::new(format!(
        "DELETE FROM ui_sessions WHERE id_sha256 IN (SELECT id_sha256 FROM ui_sessions \
         WHERE token_id = $1 ORDER BY expires_at, id_sha256 \
         LIMIT {greatest}((SELECT COUNT(*) FROM ui_sessions WHERE token_id = $1) - $2 + 1, 0))"
    ))
    .bind(token_id)
    .bind(per_token)
}

/// How many sessions are kept.
pub(super) fn count_ui_sessions() -> Statement<'static, (i64,)> {
    Statement::new("SELECT COUNT(*) FROM ui_sessions")
}

pub(super) fn insert_ui_session(s: &NewUiSession) -> Statement<'_> {
    Statement::new(
        "INSERT INTO ui_sessions (id_sha256, token_id, csrf, expires_at) \
         VALUES ($1, $2, $3, $4)",
    )
    .bind(&s.id_sha256)
    .bind(s.token_id)
    .bind(&s.csrf)
    .bind(&s.expires_at)
}

/// A dashboard session not expired at `now`, with its token.
pub(super) fn ui_session<'a>(id_sha256: &'a str, now: &'a str) -> Statement<'a, UiSessionRow> {
    Statement::new(format!(
        "SELECT {UI_SESSION_COLUMNS} FROM ui_sessions s \
         JOIN api_tokens t ON t.id = s.token_id \
         WHERE s.id_sha256 = $1 AND s.expires_at > $2"
    ))
    .bind(id_sha256)
    .bind(now)
}

pub(super) fn delete_ui_session(id_sha256: &str) -> Statement<'_> {
    Statement::new("DELETE FROM ui_sessions WHERE id_sha256 = $1").bind(id_sha256)
}
