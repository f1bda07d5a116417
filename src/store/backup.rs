//! Online backup of the SQLite database: `VACUUM INTO` a new file, a consistent snapshot taken
//! in one read transaction while the server keeps writing (WAL mode lets both run).

use super::{Backend, StoreError, StoreResult};
use sqlx::sqlite::SqliteConnectOptions;
use sqlx::{ConnectOptions, Connection};
use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

/// What to use instead of `gyrocal backup` on PostgreSQL (docs/operations.md, "PostgreSQL").
pub const POSTGRES_BACKUP: &str = "gyrocal backup copies a SQLite database (VACUUM INTO); for \
    PostgreSQL use its own tools: `pg_dump --format=custom --file gyrocal.dump URL` (a \
    consistent online snapshot), restored with `pg_restore --dbname URL gyrocal.dump` into an \
    empty database";

/// What a backup wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct BackupReport {
    pub bytes: u64,
    pub coefficient_sets: i64,
}

/// Copies the database at `url` into the new file `out` (which must not exist) and checks the
/// copy (`PRAGMA integrity_check`). The file is created mode 0600 before SQLite fills it (it
/// holds everything the database does); if the copy fails it is removed.
pub async fn backup(url: &str, out: &Path) -> StoreResult<BackupReport> {
    if Backend::of(url)? == Backend::Postgres {
        return Err(StoreError::Unsupported(POSTGRES_BACKUP.into()));
    }
    let target = out
        .to_str()
        .ok_or_else(|| StoreError::Conflict(format!("{} is not UTF-8", out.display())))?;
    create_private(out)?;
    let copied = copy_into(url, out, target).await;
    if copied.is_err() {
        let _ = std::fs::remove_file(out);
    }
    copied
}

/// Creates `out` empty, mode 0600; an existing file is a conflict. `VACUUM INTO` accepts an
/// empty file as its target.
fn create_private(out: &Path) -> StoreResult<()> {
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    match options.open(out) {
        Ok(_) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            Err(StoreError::Conflict(format!(
                "{} exists; a backup is written to a new file",
                out.display()
            )))
        }
        Err(e) => Err(StoreError::Conflict(format!("{}: {e}", out.display()))),
    }
}

async fn copy_into(url: &str, out: &Path, target: &str) -> StoreResult<BackupReport> {
    let mut source = SqliteConnectOptions::from_str(url)?
        .create_if_missing(false)
        .busy_timeout(Duration::from_secs(30))
        .connect()
        .await?;
    sqlx::query("VACUUM INTO ?")
        .bind(target)
        .execute(&mut source)
        .await?;
    source.close().await?;
    let mut copy = SqliteConnectOptions::new()
        .filename(out)
        .read_only(true)
        .connect()
        .await?;
    let check: String = sqlx::query_scalar("PRAGMA integrity_check")
        .fetch_one(&mut copy)
        .await?;
    if check != "ok" {
        return Err(StoreError::Inconsistent(format!(
            "the backup fails its integrity check: {check}"
        )));
    }
    let coefficient_sets: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM coefficient_sets")
        .fetch_one(&mut copy)
        .await?;
    copy.close().await?;
    let bytes = std::fs::metadata(out).map(|m| m.len()).unwrap_or(0);
    Ok(BackupReport {
        bytes,
        coefficient_sets,
    })
}
