//! The steps of a write transaction that are the same on both backends. The caller holds what its backend needs held first: SQLite's
//! write lock (`BEGIN IMMEDIATE`), PostgreSQL's lock of the device's row.

use super::rows::{self, VersionRow};
use super::sql::{self, Backend, NewVersionRow};
use super::{
    ActiveVersion, Clash, NewFit, StoreError, StoreResult, UploadOutcome, Version, now_rfc3339,
};
use sqlx::{Executor, Transaction};

/// Columns a backend derives in the version's insert (see [`sql::insert_version`]).
pub(super) struct Derived<'a> {
    pub columns: &'a str,
    pub values: &'a str,
}

impl Derived<'_> {
    /// None: a trigger fills them.
    pub const NONE: Derived<'static> = Derived {
        columns: "",
        values: "",
    };
}

/// Inserts the next version of `serial` for `session_id`, judged by `judged_model`, makes it
/// active unless it was rejected, and audits both. The caller has checked that the device's
/// model is `judged_model`, under its lock.
pub(super) async fn insert_version_in<DB>(
    tx: &mut Transaction<'_, DB>,
    serial: &str,
    session_id: i64,
    actor: &str,
    judged_model: Option<&str>,
    fit: NewFit,
    derived: Derived<'_>,
) -> StoreResult<UploadOutcome>
where
    DB: Backend,
    for<'c> &'c mut DB::Connection: Executor<'c, Database = DB>,
    (i64,): for<'r> sqlx::FromRow<'r, DB::Row>,
{
    let now = now_rfc3339();
    let (next,) = sql::next_version(serial)
        .query_as()
        .fetch_one(&mut **tx)
        .await?;
    let row = NewVersionRow {
        serial,
        version: next,
        session_id,
        created_at: &now,
        created_by: actor,
        judged_model,
        fit: &fit,
    };
    sql::insert_version(&row, derived.columns, derived.values)
        .execute(&mut **tx)
        .await?;
    audit_in(tx, &now, actor, "fit", serial, Some(session_id), Some(next)).await?;
    // A rejected version is stored but the device keeps what it had.
    let generation = if fit.rejected_reasons.is_none() {
        set_active_in(tx, serial, next, actor, &now).await?
    } else {
        0
    };
    // The version as just written: nothing to read back.
    let version = rows::written_version(serial, next, session_id, now, actor, judged_model, fit);
    Ok(UploadOutcome {
        session_id,
        version,
        generation,
    })
}

/// Audits `action` and returns the event's id.
pub(super) async fn audit_in<DB>(
    tx: &mut Transaction<'_, DB>,
    at: &str,
    actor: &str,
    action: &str,
    serial: &str,
    session_id: Option<i64>,
    version: Option<i64>,
) -> StoreResult<i64>
where
    DB: Backend,
    for<'c> &'c mut DB::Connection: Executor<'c, Database = DB>,
    (i64,): for<'r> sqlx::FromRow<'r, DB::Row>,
{
    let (id,) = sql::insert_audit(at, actor, action, serial, session_id, version, None)
        .query_as()
        .fetch_one(&mut **tx)
        .await?;
    Ok(id)
}

/// Makes `version` active and returns the new generation (the id of its audit event).
async fn set_active_in<DB>(
    tx: &mut Transaction<'_, DB>,
    serial: &str,
    version: i64,
    actor: &str,
    now: &str,
) -> StoreResult<i64>
where
    DB: Backend,
    for<'c> &'c mut DB::Connection: Executor<'c, Database = DB>,
    (i64,): for<'r> sqlx::FromRow<'r, DB::Row>,
{
    let generation = audit_in(tx, now, actor, "activate", serial, None, Some(version)).await?;
    sql::upsert_active(serial, version, now, actor, generation)
        .execute(&mut **tx)
        .await?;
    Ok(generation)
}

/// Makes `version` of `serial` the active one; `None` when it does not exist, a conflict when
/// it was rejected (and nothing written either way).
pub(super) async fn activate_in<DB>(
    tx: &mut Transaction<'_, DB>,
    serial: &str,
    version: i64,
    actor: &str,
) -> StoreResult<Option<ActiveVersion>>
where
    DB: Backend,
    for<'c> &'c mut DB::Connection: Executor<'c, Database = DB>,
    (i64,): for<'r> sqlx::FromRow<'r, DB::Row>,
    VersionRow: for<'r> sqlx::FromRow<'r, DB::Row>,
{
    let Some(mut existing): Option<Version> =
        sql::version(serial, version).optional(&mut **tx).await?
    else {
        return Ok(None);
    };
    if let Some(reasons) = &existing.rejected_reasons {
        return Err(rows::rejected_conflict(serial, version, reasons));
    }
    let now = now_rfc3339();
    let generation = set_active_in(tx, serial, version, actor, &now).await?;
    // The row just read, now the active one: nothing else about it changed.
    existing.active = true;
    Ok(Some(ActiveVersion {
        version: existing,
        generation,
    }))
}

/// Refuses `name` (a new `what`) if `clash` holds for one of the `existing` names.
fn refuse_look_alike(
    what: &'static str,
    name: &str,
    existing: &[(String,)],
    clash: Clash<'_>,
) -> StoreResult<()> {
    match existing.iter().find(|(e,)| e != name && clash(e)) {
        Some((e,)) => Err(StoreError::LookAlike {
            what,
            name: name.to_string(),
            existing: e.clone(),
        }),
        None => Ok(()),
    }
}

/// Registers the model `name` unless it is registered, refusing a look-alike of a registered
/// one; `true`: registered now. The caller holds what keeps registrations one at a time
/// (SQLite's write lock, PostgreSQL's lock of the `models` table), so that two look-alikes
/// cannot both pass the check.
pub(super) async fn register_model_in<DB>(
    tx: &mut Transaction<'_, DB>,
    name: &str,
    actor: &str,
    now: &str,
    clash: Clash<'_>,
) -> StoreResult<bool>
where
    DB: Backend,
    for<'c> &'c mut DB::Connection: Executor<'c, Database = DB>,
    (String,): for<'r> sqlx::FromRow<'r, DB::Row>,
{
    let names: Vec<(String,)> = sql::model_names().query_as().fetch_all(&mut **tx).await?;
    if names.iter().any(|(n,)| n == name) {
        return Ok(false);
    }
    refuse_look_alike("model", name, &names, clash)?;
    sql::insert_model(name, now, actor)
        .execute(&mut **tx)
        .await?;
    Ok(true)
}

/// Refuses a new token named `name` that looks like an existing token's name; the caller holds
/// the lock that keeps token inserts one at a time.
pub(super) async fn check_token_name_in<DB>(
    tx: &mut Transaction<'_, DB>,
    name: &str,
    clash: Clash<'_>,
) -> StoreResult<()>
where
    DB: Backend,
    for<'c> &'c mut DB::Connection: Executor<'c, Database = DB>,
    (String,): for<'r> sqlx::FromRow<'r, DB::Row>,
{
    let names: Vec<(String,)> = sql::token_names().query_as().fetch_all(&mut **tx).await?;
    refuse_look_alike("token", name, &names, clash)
}
