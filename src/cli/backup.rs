use super::CliError;
use clap::Args;
use std::io::Write;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct BackupArgs {
    /// The new database file to write (must not exist).
    pub out: PathBuf,
    /// SQLite database URL of the running (or stopped) service (for PostgreSQL, use pg_dump).
    #[arg(long, env = "GYROCAL_DATABASE", default_value = "sqlite://gyrocal.db")]
    pub database: String,
}

/// A consistent online copy of the database (`VACUUM INTO`), checked with
/// `PRAGMA integrity_check`. The signing key is a separate file: back it up too.
pub fn run(args: &BackupArgs, mut out: impl Write) -> Result<(), CliError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(CliError::Output)?;
    let report = runtime
        .block_on(crate::store::backup::backup(&args.database, &args.out))
        .map_err(|e| {
            CliError::Usage(format!(
                "backup of {}: {e}",
                crate::store::redacted_url(&args.database)
            ))
        })?;
    writeln!(
        out,
        "backed up {} to {}: {} bytes, {} coefficient sets, integrity ok",
        args.database,
        args.out.display(),
        report.bytes,
        report.coefficient_sets
    )
    .map_err(CliError::Output)
}
