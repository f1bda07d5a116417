//! `gyrocal migrate-db`: copies a site's SQLite database into an empty PostgreSQL database,
//! every row of every table, keeping ids, with PostgreSQL's identity sequences advanced past
//! the copied ids.
//!
//! The source is read in one read transaction (a consistent snapshot, even beside a running
//! server); the target is written in one transaction that first locks every table, so a failure
//! anywhere leaves the target as it was and no server can write to it meanwhile. Rows go
//! through in batches by rowid, so memory stays bounded whatever the database's size. The
//! column lists below are checked against both schemas before anything is copied: a column
//! added by a later migration and not copied here stops the transfer instead of being lost. A
//! column SQLite keeps only because it cannot drop it (`retired`) must be NULL in every row.

use super::postgres::PostgresRepository;
use super::{Backend, StoreError, StoreResult};
use sqlx::sqlite::{SqliteConnectOptions, SqliteRow};
use sqlx::{AssertSqlSafe, ConnectOptions, Connection, Postgres, Row};
use std::collections::BTreeSet;
use std::str::FromStr;
use std::time::Duration;

/// How a column's values are read from SQLite and bound for PostgreSQL.
#[derive(Clone, Copy)]
enum Kind {
    Text,
    Int,
    Real,
    Bool,
    Bytes,
}

struct Table {
    name: &'static str,
    columns: &'static [(&'static str, Kind)],
    /// The identity column whose sequence is advanced past the copied ids.
    identity: Option<&'static str>,
    /// Columns only the SQLite schema still has, emptied by the migration that replaced them
    /// (PostgreSQL dropped or renamed them): not copied, and a row with a value in one stops
    /// the transfer.
    retired: &'static [&'static str],
    /// Rows per batch: the sessions carry their raw uploads (up to the body limit each, stored
    /// compressed), the other rows are small.
    batch: i64,
}

use Kind::{Bool, Bytes, Int, Real, Text};

/// Every table of the schema, parents before children (the foreign keys hold at every insert),
/// but `ui_sessions`: dashboard sign-ins are not moved (users sign in again).
const TABLES: &[Table] = &[
    Table {
        name: "devices",
        columns: &[
            ("serial", Text),
            ("model", Text),
            ("revision", Text),
            ("first_seen", Text),
        ],
        identity: None,
        retired: &[],
        batch: 1000,
    },
    Table {
        name: "api_tokens",
        columns: &[
            ("id", Int),
            ("name", Text),
            ("role", Text),
            ("serial_prefix", Text),
            ("token_sha256", Text),
            ("created_at", Text),
            ("revoked_at", Text),
        ],
        identity: Some("id"),
        retired: &[],
        batch: 1000,
    },
    Table {
        name: "models",
        columns: &[
            ("name", Text),
            ("registered_at", Text),
            ("registered_by", Text),
        ],
        identity: None,
        retired: &[],
        batch: 1000,
    },
    Table {
        name: "model_limits",
        columns: &[
            ("model", Text),
            ("limits_json", Text),
            ("updated_at", Text),
            ("updated_by", Text),
        ],
        identity: None,
        retired: &[],
        batch: 1000,
    },
    Table {
        name: "model_limits_changes",
        columns: &[
            ("id", Int),
            ("model", Text),
            ("limits_json", Text),
            ("updated_at", Text),
            ("updated_by", Text),
        ],
        identity: Some("id"),
        retired: &[],
        batch: 1000,
    },
    Table {
        name: "sessions",
        columns: &[
            ("id", Int),
            ("serial", Text),
            ("station", Text),
            ("operator", Text),
            ("uploaded_at", Text),
            ("content_type", Text),
            ("raw", Bytes),
            ("client_gzip", Bool),
            ("raw_codec", Text),
            ("sha256", Text),
            ("size_bytes", Int),
            ("row_count", Int),
            ("steps_json", Text),
            ("settings_json", Text),
            ("uploaded_by", Int),
            ("scoped_idempotency_key", Text),
        ],
        identity: Some("id"),
        // migrations/sqlite/20261213000002_idempotency_scope.sql moved the keys out of it.
        retired: &["idempotency_key"],
        batch: 16,
    },
    Table {
        name: "coefficient_sets",
        columns: &[
            ("serial", Text),
            ("version", Int),
            ("session_id", Int),
            ("created_at", Text),
            ("created_by", Text),
            ("coefficients_json", Text),
            ("algorithm_version", Text),
            ("rms_raw_x", Real),
            ("rms_raw_y", Real),
            ("rms_raw_z", Real),
            ("rms_stage1_x", Real),
            ("rms_stage1_y", Real),
            ("rms_stage1_z", Real),
            ("rms_stage2_x", Real),
            ("rms_stage2_y", Real),
            ("rms_stage2_z", Real),
            ("reduction_x", Real),
            ("reduction_y", Real),
            ("reduction_z", Real),
            ("rejected_reasons", Text),
            ("judged_model", Text),
            ("station", Text),
            ("scale_factor_x", Real),
            ("scale_factor_y", Real),
            ("scale_factor_z", Real),
            ("bias_x", Real),
            ("bias_y", Real),
            ("bias_z", Real),
        ],
        identity: None,
        retired: &[],
        batch: 1000,
    },
    Table {
        name: "active_versions",
        columns: &[
            ("serial", Text),
            ("version", Int),
            ("activated_at", Text),
            ("activated_by", Text),
            ("generation", Int),
        ],
        identity: None,
        retired: &[],
        batch: 1000,
    },
    Table {
        name: "audit_events",
        columns: &[
            ("id", Int),
            ("at", Text),
            ("actor", Text),
            ("action", Text),
            ("serial", Text),
            ("session_id", Int),
            ("version", Int),
            ("detail", Text),
        ],
        identity: Some("id"),
        retired: &[],
        batch: 1000,
    },
];

/// What a transfer copied: rows per table, in copy order.
#[derive(Clone, Debug, PartialEq)]
pub struct TransferReport {
    pub tables: Vec<(&'static str, u64)>,
}

/// Copies the SQLite database at `from` into the PostgreSQL database at `to`, which is created
/// by its migrations if it has no schema yet and must have no rows.
pub async fn sqlite_to_postgres(from: &str, to: &str) -> StoreResult<TransferReport> {
    if Backend::of(from)? != Backend::Sqlite {
        return Err(StoreError::Url(
            "--from must be a sqlite: URL (the site's embedded database)".into(),
        ));
    }
    if Backend::of(to)? != Backend::Postgres {
        return Err(StoreError::Url(
            "--to must be a postgres: or postgresql: URL".into(),
        ));
    }
    let mut source = SqliteConnectOptions::from_str(from)?
        .create_if_missing(false)
        .read_only(true)
        .busy_timeout(Duration::from_secs(30))
        .connect()
        .await?;
    check_source_migrations(&mut source).await?;
    let target = PostgresRepository::connect(to).await?;
    let result = copy_all(&mut source, &target).await;
    target.close().await;
    source.close().await?;
    result
}

/// The source must be at exactly the schema this binary knows: older, and columns would be
/// missing; newer, and some would not be copied.
async fn check_source_migrations(source: &mut sqlx::SqliteConnection) -> StoreResult<()> {
    let applied: Vec<(i64, Vec<u8>)> = sqlx::query_as(
        "SELECT version, checksum FROM _sqlx_migrations WHERE success ORDER BY version",
    )
    .fetch_all(&mut *source)
    .await
    .map_err(|e| {
        StoreError::Conflict(format!(
            "the source has no gyrocal schema (no _sqlx_migrations table: {e})"
        ))
    })?;
    let known: Vec<(i64, Vec<u8>)> = sqlx::migrate!("./migrations/sqlite")
        .iter()
        .map(|m| (m.version, m.checksum.to_vec()))
        .collect();
    if applied != known {
        let versions =
            |v: &[(i64, Vec<u8>)]| v.iter().map(|(n, _)| n.to_string()).collect::<Vec<_>>();
        return Err(StoreError::Conflict(format!(
            "the source's migrations ({:?}) are not this gyrocal's ({:?}): run this version's \
             `gyrocal serve` (or `gyrocal token list`) on it once to migrate it, or use the \
             gyrocal that wrote it",
            versions(&applied),
            versions(&known)
        )));
    }
    Ok(())
}

async fn copy_all(
    source: &mut sqlx::SqliteConnection,
    target: &PostgresRepository,
) -> StoreResult<TransferReport> {
    // One read transaction: every table from the same snapshot.
    let mut snapshot = source.begin().await?;
    let mut tx = target.pool().begin().await?;
    let names: Vec<&str> = TABLES.iter().map(|t| t.name).collect();
    // No server may write while the copy runs; the lock waits at most `lock_timeout`.
    sqlx::query(AssertSqlSafe(format!(
        "LOCK TABLE {} IN ACCESS EXCLUSIVE MODE",
        names.join(", ")
    )))
    .execute(&mut *tx)
    .await?;
    for table in TABLES {
        check_columns(&mut snapshot, &mut tx, table).await?;
        let (rows,): (i64,) = sqlx::query_as(AssertSqlSafe(format!(
            "SELECT COUNT(*) FROM {}",
            table.name
        )))
        .fetch_one(&mut *tx)
        .await?;
        if rows > 0 {
            return Err(StoreError::Conflict(format!(
                "the target is not empty: table {} has {rows} rows; migrate-db writes only into \
                 an empty database",
                table.name
            )));
        }
    }
    let mut report = TransferReport { tables: Vec::new() };
    for table in TABLES {
        let copied = copy_table(&mut snapshot, &mut tx, table).await?;
        let (source_rows,): (i64,) = sqlx::query_as(AssertSqlSafe(format!(
            "SELECT COUNT(*) FROM {}",
            table.name
        )))
        .fetch_one(&mut *snapshot)
        .await?;
        let (target_rows,): (i64,) = sqlx::query_as(AssertSqlSafe(format!(
            "SELECT COUNT(*) FROM {}",
            table.name
        )))
        .fetch_one(&mut *tx)
        .await?;
        if copied != source_rows as u64 || target_rows != source_rows {
            return Err(StoreError::Inconsistent(format!(
                "table {}: {source_rows} rows in the source, {copied} copied, {target_rows} in \
                 the target",
                table.name
            )));
        }
        if let Some(column) = table.identity {
            // The next generated id is past every copied one (1 on an empty table).
            sqlx::query(AssertSqlSafe(format!(
                "SELECT setval(pg_get_serial_sequence('{t}', '{column}'), \
                 COALESCE(MAX({column}), 0) + 1, false) FROM {t}",
                t = table.name
            )))
            .execute(&mut *tx)
            .await?;
        }
        report.tables.push((table.name, copied));
    }
    tx.commit().await?;
    snapshot.rollback().await?;
    Ok(report)
}

/// Both schemas have exactly the columns copied for `table` (the source also its retired ones,
/// empty in every row).
async fn check_columns(
    source: &mut sqlx::SqliteConnection,
    target: &mut sqlx::PgConnection,
    table: &Table,
) -> StoreResult<()> {
    let expected: BTreeSet<String> = table.columns.iter().map(|(c, _)| c.to_string()).collect();
    let in_source: BTreeSet<String> = sqlx::query_scalar("SELECT name FROM pragma_table_info(?)")
        .bind(table.name)
        .fetch_all(&mut *source)
        .await?
        .into_iter()
        .collect();
    let in_target: BTreeSet<String> = sqlx::query_scalar(
        "SELECT column_name::text FROM information_schema.columns \
         WHERE table_schema = current_schema() AND table_name = $1",
    )
    .bind(table.name)
    .fetch_all(&mut *target)
    .await?
    .into_iter()
    .collect();
    let mut expected_in_source = expected.clone();
    expected_in_source.extend(table.retired.iter().map(|c| c.to_string()));
    for (side, found, wanted) in [
        ("source", &in_source, &expected_in_source),
        ("target", &in_target, &expected),
    ] {
        if found != wanted {
            return Err(StoreError::Conflict(format!(
                "table {} in the {side} has the columns {found:?}, migrate-db expects {wanted:?}",
                table.name
            )));
        }
    }
    for column in table.retired {
        let (filled,): (i64,) = sqlx::query_as(AssertSqlSafe(format!(
            "SELECT COUNT(*) FROM {} WHERE {column} IS NOT NULL",
            table.name
        )))
        .fetch_one(&mut *source)
        .await?;
        if filled > 0 {
            return Err(StoreError::Inconsistent(format!(
                "table {}: {filled} rows have a value in the retired column {column}, which no \
                 migration of this gyrocal leaves filled; nothing was copied",
                table.name
            )));
        }
    }
    Ok(())
}

/// Copies `table` in batches ordered by rowid; returns the rows copied.
async fn copy_table(
    source: &mut sqlx::SqliteConnection,
    target: &mut sqlx::PgConnection,
    table: &Table,
) -> StoreResult<u64> {
    let columns: Vec<&str> = table.columns.iter().map(|(c, _)| *c).collect();
    let select = format!(
        "SELECT rowid, {} FROM {} WHERE rowid > ? ORDER BY rowid LIMIT ?",
        columns.join(", "),
        table.name
    );
    let placeholders: Vec<String> = (1..=columns.len()).map(|n| format!("${n}")).collect();
    let insert = format!(
        "INSERT INTO {} ({}) VALUES ({})",
        table.name,
        columns.join(", "),
        placeholders.join(", ")
    );
    let mut after = i64::MIN;
    let mut copied = 0u64;
    loop {
        let rows: Vec<SqliteRow> = sqlx::query(AssertSqlSafe(select.clone()))
            .bind(after)
            .bind(table.batch)
            .fetch_all(&mut *source)
            .await?;
        let Some(last) = rows.last() else {
            return Ok(copied);
        };
        after = last.try_get(0)?;
        for row in &rows {
            let rowid: i64 = row.try_get(0)?;
            let mut query = sqlx::query::<Postgres>(AssertSqlSafe(insert.clone()));
            for (i, (column, kind)) in table.columns.iter().enumerate() {
                query = bind_column(query, row, i + 1, kind).map_err(|e| StoreError::Corrupt {
                    table: table.name,
                    column,
                    key: format!("rowid {rowid}"),
                    reason: e.to_string(),
                })?;
            }
            query.execute(&mut *target).await?;
            copied += 1;
        }
    }
}

type PgQuery<'q> = sqlx::query::Query<'q, Postgres, sqlx::postgres::PgArguments>;

/// Binds column `index` of the SQLite `row` as `kind` (NULL stays NULL).
fn bind_column<'q>(
    query: PgQuery<'q>,
    row: &SqliteRow,
    index: usize,
    kind: &Kind,
) -> Result<PgQuery<'q>, sqlx::Error> {
    Ok(match kind {
        Text => query.bind(row.try_get::<Option<String>, _>(index)?),
        Int => query.bind(row.try_get::<Option<i64>, _>(index)?),
        Real => query.bind(row.try_get::<Option<f64>, _>(index)?),
        Bool => query.bind(row.try_get::<Option<bool>, _>(index)?),
        Bytes => query.bind(row.try_get::<Option<Vec<u8>>, _>(index)?),
    })
}
