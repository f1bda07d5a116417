//! The rows both backends read, and their one conversion each into the store's records. The
//! column lists and the history's SQL here are portable (placeholders `$1`, `$2`, ... as in
//! [`super::sql`]), so [`super::sqlite`] and [`super::postgres`] select the same columns into
//! the same rows.
//!
//! A conversion checks what the database's types cannot: a known role or content type, a
//! SHA-256 of 64 lowercase hex digits, JSON that parses, an RFC 3339 timestamp. A row that fails
//! is a [`StoreError::Corrupt`] naming its table, column and key, never a silent default: the
//! API answers a generic 500 and the log says which row to look at.
//!
//! JSON columns are TEXT on both backends and are read as text, checked with serde_json
//! ([`RawValue`] for the documents passed through as stored, `Vec<String>` for
//! `rejected_reasons`), not decoded by `sqlx::types::Json` in the row: a decode error there
//! would name a column index but not the row, and PostgreSQL's `Json` is `jsonb`, whose text
//! output reorders keys and respaces a document, where the coefficient sets must stay byte for
//! byte what was signed. Written JSON is serde_json's, never assembled by hand.

use super::codec::StoredRaw;
use super::{
    AuditEvent, AxisRms, Device, HistoryFilter, HistoryRow, ModelLimits, ModelRecord, NewFit,
    NewToken, PriorUpload, RawSession, SessionMeta, StoreError, StoreResult, TokenRecord,
    UploadOutcome, Version, YieldCount,
};
use serde_json::value::RawValue;
use sqlx::FromRow;

pub(super) const VERSION_COLUMNS: &str = "c.serial, c.version, c.session_id, c.created_at, \
    c.created_by, c.coefficients_json, c.algorithm_version, \
    c.rms_raw_x, c.rms_raw_y, c.rms_raw_z, c.rms_stage1_x, c.rms_stage1_y, c.rms_stage1_z, \
    c.rms_stage2_x, c.rms_stage2_y, c.rms_stage2_z, c.reduction_x, c.reduction_y, c.reduction_z, \
    c.rejected_reasons, c.judged_model, (a.version IS NOT NULL) AS active";

pub(super) const DEVICE_SELECT: &str = "SELECT d.serial, d.model, d.revision, d.first_seen, \
    a.version AS active_version, \
    (SELECT COUNT(*) FROM coefficient_sets c WHERE c.serial = d.serial) AS versions, \
    (SELECT COUNT(*) FROM sessions s WHERE s.serial = d.serial) AS sessions \
    FROM devices d LEFT JOIN active_versions a ON a.serial = d.serial";

pub(super) const SESSION_SELECT: &str = "SELECT id, serial, station, operator, uploaded_at, \
    content_type, sha256, size_bytes, row_count, steps_json, settings_json, uploaded_by \
    FROM sessions";

pub(super) const RAW_SELECT: &str =
    "SELECT id, serial, content_type, raw, client_gzip, raw_codec FROM sessions";

pub(super) const TOKEN_COLUMNS: &str = "id, name, role, serial_prefix, created_at, revoked_at";

pub(super) const AUDIT_SELECT: &str =
    "SELECT id, at, actor, action, serial, session_id, version, detail FROM audit_events";

pub(super) const LIMITS_SELECT: &str =
    "SELECT model, limits_json, updated_at, updated_by FROM model_limits";
pub(super) const LIMITS_CHANGES_SELECT: &str =
    "SELECT model, limits_json, updated_at, updated_by FROM model_limits_changes";

pub(super) const MODEL_SELECT: &str = "SELECT m.name, m.registered_at, m.registered_by, \
     (l.model IS NOT NULL) AS has_limits FROM models m LEFT JOIN model_limits l ON l.model = m.name";

/// The content types a session is stored with (the upload's `Content-Type` essence).
const CONTENT_TYPES: [&str; 2] = ["text/csv", "application/json"];

/// The error for a stored value that breaks the schema's rules.
pub(super) fn corrupt(
    table: &'static str,
    column: &'static str,
    key: impl std::fmt::Display,
    reason: impl Into<String>,
) -> StoreError {
    StoreError::Corrupt {
        table,
        column,
        key: key.to_string(),
        reason: reason.into(),
    }
}

/// Checks that `value` is an RFC 3339 timestamp (as [`super::now_rfc3339`] writes them).
fn timestamp(
    table: &'static str,
    column: &'static str,
    key: &dyn std::fmt::Display,
    value: String,
) -> StoreResult<String> {
    match time::OffsetDateTime::parse(&value, &time::format_description::well_known::Rfc3339) {
        Ok(_) => Ok(value),
        Err(e) => Err(corrupt(
            table,
            column,
            key,
            format!("{value:?} is not an RFC 3339 timestamp: {e}"),
        )),
    }
}

fn optional_timestamp(
    table: &'static str,
    column: &'static str,
    key: &dyn std::fmt::Display,
    value: Option<String>,
) -> StoreResult<Option<String>> {
    value.map(|v| timestamp(table, column, key, v)).transpose()
}

/// Checks that `value` is one JSON document; it is kept as the text stored.
fn json_text(
    table: &'static str,
    column: &'static str,
    key: &dyn std::fmt::Display,
    value: String,
) -> StoreResult<String> {
    match serde_json::from_str::<&RawValue>(&value) {
        Ok(_) => Ok(value),
        Err(e) => Err(corrupt(table, column, key, format!("not JSON: {e}"))),
    }
}

/// Checks that `value` is a SHA-256 as stored: 64 lowercase hex digits.
fn sha256(
    table: &'static str,
    column: &'static str,
    key: &dyn std::fmt::Display,
    value: String,
) -> StoreResult<String> {
    let hex = value.len() == 64
        && value
            .bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
    if hex {
        Ok(value)
    } else {
        Err(corrupt(
            table,
            column,
            key,
            format!(
                "{} characters, not a SHA-256 of 64 lowercase hex digits",
                value.chars().count()
            ),
        ))
    }
}

fn content_type(
    table: &'static str,
    key: &dyn std::fmt::Display,
    value: String,
) -> StoreResult<String> {
    if CONTENT_TYPES.contains(&value.as_str()) {
        Ok(value)
    } else {
        Err(corrupt(
            table,
            "content_type",
            key,
            format!("unknown content type {value:?}; expected text/csv or application/json"),
        ))
    }
}

/// The JSON of `rejected_reasons`: an array of strings.
pub(super) fn reasons_json(reasons: &[String]) -> String {
    serde_json::Value::from(reasons).to_string()
}

/// The twelve RMS columns of a version, per axis (`c.rms_raw_x` ... `c.reduction_z`), in
/// both [`VersionRow`] and [`HistoryDbRow`].
#[derive(FromRow)]
pub(super) struct RmsColumns {
    rms_raw_x: f64,
    rms_raw_y: f64,
    rms_raw_z: f64,
    rms_stage1_x: f64,
    rms_stage1_y: f64,
    rms_stage1_z: f64,
    rms_stage2_x: f64,
    rms_stage2_y: f64,
    rms_stage2_z: f64,
    reduction_x: f64,
    reduction_y: f64,
    reduction_z: f64,
}

impl RmsColumns {
    fn axes(&self) -> [AxisRms; 3] {
        let axis = |raw, stage1, stage2, reduction| AxisRms {
            rms_raw_dps: raw,
            rms_stage1_dps: stage1,
            rms_stage2_dps: stage2,
            reduction_pct: reduction,
        };
        [
            axis(
                self.rms_raw_x,
                self.rms_stage1_x,
                self.rms_stage2_x,
                self.reduction_x,
            ),
            axis(
                self.rms_raw_y,
                self.rms_stage1_y,
                self.rms_stage2_y,
                self.reduction_y,
            ),
            axis(
                self.rms_raw_z,
                self.rms_stage1_z,
                self.rms_stage2_z,
                self.reduction_z,
            ),
        ]
    }
}

#[derive(FromRow)]
pub(super) struct VersionRow {
    serial: String,
    version: i64,
    session_id: i64,
    created_at: String,
    created_by: String,
    coefficients_json: String,
    algorithm_version: String,
    #[sqlx(flatten)]
    rms: RmsColumns,
    rejected_reasons: Option<String>,
    judged_model: Option<String>,
    active: bool,
}

impl TryFrom<VersionRow> for Version {
    type Error = StoreError;
    fn try_from(r: VersionRow) -> StoreResult<Self> {
        const TABLE: &str = "coefficient_sets";
        let key = format!("serial {:?} version {}", r.serial, r.version);
        let rejected_reasons = match r.rejected_reasons {
            None => None,
            Some(json) => Some(serde_json::from_str::<Vec<String>>(&json).map_err(|e| {
                corrupt(
                    TABLE,
                    "rejected_reasons",
                    &key,
                    format!("not a JSON array of strings: {e}"),
                )
            })?),
        };
        Ok(Version {
            created_at: timestamp(TABLE, "created_at", &key, r.created_at)?,
            coefficients_json: json_text(TABLE, "coefficients_json", &key, r.coefficients_json)?,
            rms: r.rms.axes(),
            rejected_reasons,
            judged_model: r.judged_model,
            serial: r.serial,
            version: r.version,
            session_id: r.session_id,
            created_by: r.created_by,
            active: r.active,
            algorithm_version: r.algorithm_version,
        })
    }
}

/// The version a write has just stored, as written: nothing to read back.
pub(super) fn written_version(
    serial: &str,
    version: i64,
    session_id: i64,
    created_at: String,
    actor: &str,
    judged_model: Option<&str>,
    fit: NewFit,
) -> Version {
    Version {
        serial: serial.to_string(),
        version,
        session_id,
        created_at,
        created_by: actor.to_string(),
        active: fit.rejected_reasons.is_none(),
        algorithm_version: fit.algorithm_version,
        coefficients_json: fit.coefficients_json,
        rms: fit.rms,
        rejected_reasons: fit.rejected_reasons,
        judged_model: judged_model.map(str::to_string),
    }
}

/// The token an insert has just stored with `id`, as written.
pub(super) fn written_token(t: NewToken, id: i64, created_at: String) -> TokenRecord {
    TokenRecord {
        id,
        name: t.name,
        role: t.role,
        serial_prefix: t.serial_prefix,
        created_at,
        revoked_at: None,
    }
}

/// Why a rejected version cannot be made active.
pub(super) fn rejected_conflict(serial: &str, version: i64, reasons: &[String]) -> StoreError {
    StoreError::Conflict(format!(
        "version {version} of {serial:?} was rejected by the acceptance limits ({}); a rejected \
         version cannot be activated",
        reasons.join("; ")
    ))
}

/// The active version with its generation ([`VERSION_COLUMNS`] and `a.generation`).
#[derive(FromRow)]
pub(super) struct ActiveRow {
    #[sqlx(flatten)]
    v: VersionRow,
    generation: i64,
}

impl TryFrom<ActiveRow> for super::ActiveVersion {
    type Error = StoreError;
    fn try_from(r: ActiveRow) -> StoreResult<Self> {
        Ok(super::ActiveVersion {
            version: r.v.try_into()?,
            generation: r.generation,
        })
    }
}

/// An earlier upload found by its bytes or its key ([`VERSION_COLUMNS`], the session's hash, and
/// whether the key matched).
#[derive(FromRow)]
pub(super) struct PriorRow {
    #[sqlx(flatten)]
    v: VersionRow,
    session_sha256: String,
    by_key: bool,
}

impl TryFrom<PriorRow> for PriorUpload {
    type Error = StoreError;
    fn try_from(r: PriorRow) -> StoreResult<Self> {
        let v = Version::try_from(r.v)?;
        let key = format!("id {}", v.session_id);
        Ok(PriorUpload {
            sha256: sha256("sessions", "sha256", &key, r.session_sha256)?,
            outcome: UploadOutcome {
                session_id: v.session_id,
                version: v,
                generation: 0,
            },
            by_key: r.by_key,
        })
    }
}

#[derive(FromRow)]
pub(super) struct DeviceRow {
    serial: String,
    model: Option<String>,
    revision: Option<String>,
    first_seen: String,
    active_version: Option<i64>,
    versions: i64,
    sessions: i64,
}

impl TryFrom<DeviceRow> for Device {
    type Error = StoreError;
    fn try_from(r: DeviceRow) -> StoreResult<Self> {
        let key = format!("serial {:?}", r.serial);
        Ok(Device {
            first_seen: timestamp("devices", "first_seen", &key, r.first_seen)?,
            serial: r.serial,
            model: r.model,
            revision: r.revision,
            active_version: r.active_version,
            versions: r.versions,
            sessions: r.sessions,
        })
    }
}

#[derive(FromRow)]
pub(super) struct SessionRow {
    id: i64,
    serial: String,
    station: Option<String>,
    operator: Option<String>,
    uploaded_at: String,
    content_type: String,
    sha256: String,
    size_bytes: i64,
    row_count: i64,
    steps_json: String,
    settings_json: String,
    uploaded_by: Option<i64>,
}

impl TryFrom<SessionRow> for SessionMeta {
    type Error = StoreError;
    fn try_from(r: SessionRow) -> StoreResult<Self> {
        const TABLE: &str = "sessions";
        let key = format!("id {}", r.id);
        Ok(SessionMeta {
            uploaded_at: timestamp(TABLE, "uploaded_at", &key, r.uploaded_at)?,
            content_type: content_type(TABLE, &key, r.content_type)?,
            sha256: sha256(TABLE, "sha256", &key, r.sha256)?,
            steps_json: json_text(TABLE, "steps_json", &key, r.steps_json)?,
            settings_json: json_text(TABLE, "settings_json", &key, r.settings_json)?,
            id: r.id,
            serial: r.serial,
            station: r.station,
            operator: r.operator,
            size_bytes: r.size_bytes,
            row_count: r.row_count,
            uploaded_by: r.uploaded_by,
        })
    }
}

#[derive(FromRow)]
pub(super) struct RawRow {
    id: i64,
    serial: String,
    content_type: String,
    raw: Vec<u8>,
    client_gzip: bool,
    raw_codec: String,
}

impl TryFrom<RawRow> for RawSession {
    type Error = StoreError;
    fn try_from(r: RawRow) -> StoreResult<Self> {
        const TABLE: &str = "sessions";
        let key = format!("id {}", r.id);
        let stored = StoredRaw::from_columns(&r.raw_codec, r.client_gzip, r.raw)
            .map_err(|reason| corrupt(TABLE, "raw_codec", &key, reason))?;
        Ok(RawSession {
            content_type: content_type(TABLE, &key, r.content_type)?,
            id: r.id,
            serial: r.serial,
            stored,
        })
    }
}

/// The columns of a history row ([`HistoryDbRow`]): a version with its context, without its
/// coefficient-set JSON (kilobytes a row, which no history reader needs). `s` is the session.
pub(super) const HISTORY_COLUMNS: &str = "c.serial, c.version, c.session_id, c.created_at, \
    c.judged_model, c.station, s.operator, \
    c.rms_raw_x, c.rms_raw_y, c.rms_raw_z, c.rms_stage1_x, c.rms_stage1_y, c.rms_stage1_z, \
    c.rms_stage2_x, c.rms_stage2_y, c.rms_stage2_z, c.reduction_x, c.reduction_y, c.reduction_z, \
    (c.rejected_reasons IS NOT NULL) AS rejected, (a.version IS NOT NULL) AS active, \
    c.scale_factor_x, c.scale_factor_y, c.scale_factor_z, c.bias_x, c.bias_y, c.bias_z";

/// The tables a history row is read from ([`HISTORY_COLUMNS`]).
pub(super) const HISTORY_FROM: &str = "FROM coefficient_sets c \
    JOIN sessions s ON s.id = c.session_id \
    LEFT JOIN active_versions a ON a.serial = c.serial AND a.version = c.version";

/// The history's order, oldest first, and newest first.
pub(super) const HISTORY_ORDER: &str = "ORDER BY c.created_at, c.serial, c.version";
pub(super) const HISTORY_ORDER_NEWEST: &str =
    "ORDER BY c.created_at DESC, c.serial DESC, c.version DESC";

/// The conditions of a [`HistoryFilter`] on `coefficient_sets c`, built from constants with a
/// condition only for each filter set (so the database can answer from the index that fits),
/// and the values to bind to their placeholders (`$1`, `$2`, ...), in order.
pub(super) struct HistoryWhere {
    pub sql: String,
    pub values: Vec<String>,
}

pub(super) fn history_where(f: &HistoryFilter) -> HistoryWhere {
    let conditions: [(&str, &Option<String>); 5] = [
        ("c.serial = ", &f.serial),
        ("c.judged_model = ", &f.model),
        ("c.station = ", &f.station),
        ("c.created_at >= ", &f.from),
        ("c.created_at < ", &f.to),
    ];
    let mut sql = String::new();
    let mut values = Vec::new();
    for (condition, value) in conditions {
        if let Some(value) = value {
            values.push(value.clone());
            sql += if values.len() == 1 { "WHERE " } else { " AND " };
            sql += condition;
            sql += &placeholder(values.len());
        }
    }
    HistoryWhere { sql, values }
}

/// The `n`-th placeholder (1-based).
fn placeholder(n: usize) -> String {
    format!("${n}")
}

/// The next placeholder after a [`HistoryWhere`]'s values.
fn next_placeholder(w: &HistoryWhere) -> String {
    placeholder(w.values.len() + 1)
}

/// The least string greater than every string that starts with `prefix` (bytewise, as both
/// schemas order serials: UTF-8 bytes order as the code points do), if there is one: the
/// prefix with its last character that has a successor replaced by it.
pub(super) fn prefix_end(prefix: &str) -> Option<String> {
    let mut chars: Vec<char> = prefix.chars().collect();
    while let Some(last) = chars.pop() {
        let next = (last as u32 + 1..=char::MAX as u32).find_map(char::from_u32);
        if let Some(next) = next {
            chars.push(next);
            return Some(chars.into_iter().collect());
        }
    }
    None
}

/// `SELECT` of the devices whose serial starts with a prefix: binds the prefix, the end of its
/// range if `bounded` ([`prefix_end`]), and a limit.
pub(super) fn devices_by_prefix_sql(bounded: bool) -> String {
    let (upper, limit) = if bounded {
        (
            format!(" AND d.serial < {}", placeholder(2)),
            placeholder(3),
        )
    } else {
        (String::new(), placeholder(2))
    };
    format!(
        "{DEVICE_SELECT} WHERE d.serial >= {}{upper} ORDER BY d.serial LIMIT {limit}",
        placeholder(1)
    )
}

/// `SELECT` of a page of the history ([`history_where`]'s values, then limit and offset).
pub(super) fn history_page_sql(w: &HistoryWhere) -> String {
    let n = w.values.len();
    format!(
        "SELECT {HISTORY_COLUMNS} {HISTORY_FROM} {} {HISTORY_ORDER} LIMIT {} OFFSET {}",
        w.sql,
        placeholder(n + 1),
        placeholder(n + 2)
    )
}

/// `SELECT` of how many versions match (no join: every condition is on the version's row).
pub(super) fn history_count_sql(w: &HistoryWhere) -> String {
    format!("SELECT COUNT(*) FROM coefficient_sets c {}", w.sql)
}

/// `SELECT` of the newest versions, newest first (then a limit).
pub(super) fn history_latest_sql(w: &HistoryWhere) -> String {
    format!(
        "SELECT {HISTORY_COLUMNS} {HISTORY_FROM} {} {HISTORY_ORDER_NEWEST} LIMIT {}",
        w.sql,
        next_placeholder(w)
    )
}

/// The versions [`yield_counts_sql`] and [`worst_stage2_sql`] read: all that match (`limit` is
/// `i64::MAX`: no order needed), else the newest `limit` (a limit follows the values).
fn newest(w: &HistoryWhere, columns: &str, limit: i64) -> String {
    if limit == i64::MAX {
        format!("SELECT {columns} FROM coefficient_sets c {}", w.sql)
    } else {
        format!(
            "SELECT {columns} FROM coefficient_sets c {} {HISTORY_ORDER_NEWEST} LIMIT {}",
            w.sql,
            next_placeholder(w)
        )
    }
}

/// `SELECT` of the counts per judged model and station ([`YieldDbRow`]); binds a limit after
/// the values unless `limit` is `i64::MAX`.
pub(super) fn yield_counts_sql(w: &HistoryWhere, limit: i64) -> String {
    let versions = newest(
        w,
        "c.judged_model, c.station, c.serial, c.rejected_reasons",
        limit,
    );
    format!(
        "SELECT v.judged_model, v.station, COUNT(*) AS versions, \
         COUNT(DISTINCT v.serial) AS devices, \
         SUM(CASE WHEN v.rejected_reasons IS NULL THEN 1 ELSE 0 END) AS passed \
         FROM ({versions}) v GROUP BY v.judged_model, v.station"
    )
}

/// `SELECT` of each version's worst stage-2 RMS; `greatest` is the backend's function of the
/// largest argument (SQLite's `MAX`, PostgreSQL's `GREATEST`). Limit as [`yield_counts_sql`].
pub(super) fn worst_stage2_sql(w: &HistoryWhere, limit: i64, greatest: &str) -> String {
    let column = format!("{greatest}(c.rms_stage2_x, c.rms_stage2_y, c.rms_stage2_z) AS worst");
    newest(w, &column, limit)
}

/// Sorts counts by model and station, no model or station first (as the services' maps order
/// `Option`s), whatever order the backend returned them in.
pub(super) fn sorted_counts(rows: Vec<YieldDbRow>) -> Vec<YieldCount> {
    let mut counts: Vec<YieldCount> = rows.into_iter().map(YieldCount::from).collect();
    counts.sort_by(|a, b| (&a.model, &a.station).cmp(&(&b.model, &b.station)));
    counts
}

#[derive(FromRow)]
pub(super) struct HistoryDbRow {
    serial: String,
    version: i64,
    session_id: i64,
    created_at: String,
    judged_model: Option<String>,
    station: Option<String>,
    operator: Option<String>,
    #[sqlx(flatten)]
    rms: RmsColumns,
    rejected: bool,
    active: bool,
    scale_factor_x: Option<f64>,
    scale_factor_y: Option<f64>,
    scale_factor_z: Option<f64>,
    bias_x: Option<f64>,
    bias_y: Option<f64>,
    bias_z: Option<f64>,
}

impl TryFrom<HistoryDbRow> for HistoryRow {
    type Error = StoreError;
    fn try_from(r: HistoryDbRow) -> StoreResult<Self> {
        let key = format!("serial {:?} version {}", r.serial, r.version);
        Ok(HistoryRow {
            created_at: timestamp("coefficient_sets", "created_at", &key, r.created_at)?,
            serial: r.serial,
            model: r.judged_model,
            station: r.station,
            operator: r.operator,
            version: r.version,
            session_id: r.session_id,
            active: r.active,
            rejected: r.rejected,
            rms: r.rms.axes(),
            scale_factor: [r.scale_factor_x, r.scale_factor_y, r.scale_factor_z],
            bias_dps: [r.bias_x, r.bias_y, r.bias_z],
        })
    }
}

/// One model and station of [`super::Repository::yield_counts`].
#[derive(FromRow)]
pub(super) struct YieldDbRow {
    judged_model: Option<String>,
    station: Option<String>,
    versions: i64,
    devices: i64,
    passed: i64,
}

impl From<YieldDbRow> for YieldCount {
    fn from(r: YieldDbRow) -> Self {
        // Versions not rejected passed their model's limits, but those of no model were not
        // judged at all ([`super::Verdict`]): never counted as passed.
        let not_rejected = r.passed;
        let (passed, not_judged) = match super::Verdict::of(r.judged_model.as_deref(), false) {
            super::Verdict::NotJudged => (0, not_rejected),
            _ => (not_rejected, 0),
        };
        YieldCount {
            model: r.judged_model,
            station: r.station,
            versions: r.versions,
            devices: r.devices,
            passed,
            failed: r.versions - not_rejected,
            not_judged,
        }
    }
}

#[derive(FromRow)]
pub(super) struct TokenRow {
    id: i64,
    name: String,
    role: String,
    serial_prefix: Option<String>,
    created_at: String,
    revoked_at: Option<String>,
}

impl TryFrom<TokenRow> for TokenRecord {
    type Error = StoreError;
    fn try_from(r: TokenRow) -> StoreResult<Self> {
        const TABLE: &str = "api_tokens";
        let key = format!("id {}", r.id);
        Ok(TokenRecord {
            role: r
                .role
                .parse()
                .map_err(|reason: String| corrupt(TABLE, "role", &key, reason))?,
            created_at: timestamp(TABLE, "created_at", &key, r.created_at)?,
            revoked_at: optional_timestamp(TABLE, "revoked_at", &key, r.revoked_at)?,
            id: r.id,
            name: r.name,
            serial_prefix: r.serial_prefix,
        })
    }
}

/// The columns of a dashboard session with its token ([`UiSessionRow`]; `s` the session, `t`
/// the token).
pub(super) const UI_SESSION_COLUMNS: &str =
    "s.csrf, t.id, t.name, t.role, t.serial_prefix, t.created_at, t.revoked_at";

#[derive(FromRow)]
pub(super) struct UiSessionRow {
    csrf: String,
    #[sqlx(flatten)]
    token: TokenRow,
}

impl TryFrom<UiSessionRow> for super::UiSession {
    type Error = StoreError;
    fn try_from(r: UiSessionRow) -> StoreResult<Self> {
        Ok(super::UiSession {
            csrf: r.csrf,
            token: r.token.try_into()?,
        })
    }
}

#[derive(FromRow)]
pub(super) struct AuditRow {
    id: i64,
    at: String,
    actor: String,
    action: String,
    serial: String,
    session_id: Option<i64>,
    version: Option<i64>,
    detail: Option<String>,
}

impl TryFrom<AuditRow> for AuditEvent {
    type Error = StoreError;
    fn try_from(r: AuditRow) -> StoreResult<Self> {
        let key = format!("id {}", r.id);
        Ok(AuditEvent {
            at: timestamp("audit_events", "at", &key, r.at)?,
            id: r.id,
            actor: r.actor,
            action: r.action,
            serial: r.serial,
            session_id: r.session_id,
            version: r.version,
            detail: r.detail,
        })
    }
}

#[derive(FromRow)]
pub(super) struct LimitsRow {
    model: String,
    limits_json: String,
    updated_at: String,
    updated_by: String,
}

impl TryFrom<LimitsRow> for ModelLimits {
    type Error = StoreError;
    fn try_from(r: LimitsRow) -> StoreResult<Self> {
        const TABLE: &str = "model_limits";
        let key = format!("model {:?}", r.model);
        Ok(ModelLimits {
            limits_json: json_text(TABLE, "limits_json", &key, r.limits_json)?,
            updated_at: timestamp(TABLE, "updated_at", &key, r.updated_at)?,
            model: r.model,
            updated_by: r.updated_by,
        })
    }
}

#[derive(sqlx::FromRow)]
pub(super) struct ModelRow {
    name: String,
    registered_at: String,
    registered_by: String,
    has_limits: bool,
}

impl TryFrom<ModelRow> for ModelRecord {
    type Error = StoreError;
    fn try_from(r: ModelRow) -> StoreResult<Self> {
        let key = format!("name {:?}", r.name);
        Ok(ModelRecord {
            registered_at: timestamp("models", "registered_at", &key, r.registered_at)?,
            name: r.name,
            registered_by: r.registered_by,
            has_limits: r.has_limits,
        })
    }
}

/// Converts every row, stopping at the first corrupt one.
pub(super) fn all<R, T>(rows: Vec<R>) -> StoreResult<Vec<T>>
where
    T: TryFrom<R, Error = StoreError>,
{
    rows.into_iter().map(T::try_from).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn token(role: &str, created_at: &str) -> TokenRow {
        TokenRow {
            id: 7,
            name: "t".into(),
            role: role.into(),
            serial_prefix: None,
            created_at: created_at.into(),
            revoked_at: None,
        }
    }

    #[test]
    fn a_good_row_converts() {
        let t = TokenRecord::try_from(token("qa", "2026-12-12T15:17:16.123Z")).unwrap();
        assert_eq!(t.role, crate::auth::Role::Qa);
    }

    #[test]
    fn corrupt_values_name_table_column_and_key() {
        let e = TokenRecord::try_from(token("superuser", "2026-12-12T15:17:16.123Z")).unwrap_err();
        assert!(
            matches!(&e, StoreError::Corrupt { table: "api_tokens", column: "role", key, .. } if key == "id 7"),
            "{e}"
        );
        // The example of a timestamp that a hand-written check let through.
        let e = TokenRecord::try_from(token("qa", "2026-99-99T::Z")).unwrap_err();
        assert!(
            matches!(
                &e,
                StoreError::Corrupt {
                    column: "created_at",
                    ..
                }
            ),
            "{e}"
        );
        let short = sha256("sessions", "sha256", &"id 1", "abc".into()).unwrap_err();
        assert!(short.to_string().contains("3 characters"), "{short}");
        let upper = "A".repeat(64);
        assert!(sha256("sessions", "sha256", &"id 1", upper).is_err());
        assert!(json_text("sessions", "steps_json", &"id 1", "[1, 2".into()).is_err());
        assert!(json_text("sessions", "steps_json", &"id 1", "[1, 2] x".into()).is_err());
        assert!(content_type("sessions", &"id 1", "text/plain".into()).is_err());
    }

    #[test]
    fn a_prefix_range_ends_at_the_successor_of_its_last_character() {
        assert_eq!(prefix_end("SN0099").as_deref(), Some("SN009:"));
        assert_eq!(prefix_end("a\u{10FFFF}").as_deref(), Some("b"));
        assert_eq!(prefix_end("\u{D7FF}").as_deref(), Some("\u{E000}"));
        assert_eq!(prefix_end("\u{10FFFF}"), None);
        assert_eq!(prefix_end(""), None);
    }

    #[test]
    fn history_conditions_are_only_the_filters_set() {
        let f = HistoryFilter {
            model: Some("M".into()),
            to: Some("T".into()),
            ..HistoryFilter::default()
        };
        let w = history_where(&f);
        assert_eq!(w.sql, "WHERE c.judged_model = $1 AND c.created_at < $2");
        assert_eq!(w.values, ["M", "T"]);
        assert_eq!(history_where(&HistoryFilter::default()).sql, "");
    }

    #[test]
    fn reasons_round_trip_through_their_json() {
        let reasons = vec!["x: \"quoted\"".to_string(), "ünïcode".to_string()];
        let json = reasons_json(&reasons);
        assert_eq!(serde_json::from_str::<Vec<String>>(&json).unwrap(), reasons);
    }
}
