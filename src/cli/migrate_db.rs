//! `gyrocal migrate-db --from sqlite://a.db --to postgres://...`: moves a site from the
//! embedded SQLite database to PostgreSQL (see [`crate::store::transfer`]).

use super::CliError;
use crate::store::redacted_url;
use clap::Args;
use std::io::Write;

#[derive(Debug, Args)]
pub struct MigrateDbArgs {
    /// The site's SQLite database (`sqlite://path`), read in one consistent snapshot. Stop the
    /// server first: what it writes after the snapshot is not copied.
    #[arg(long)]
    pub from: String,
    /// An empty PostgreSQL database (`postgres://user@host:port/database`); its schema is
    /// created by the migrations if missing. A database with any row is refused.
    #[arg(long)]
    pub to: String,
}

pub fn run(args: &MigrateDbArgs, mut out: impl Write) -> Result<(), CliError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(CliError::Output)?;
    let report = runtime
        .block_on(crate::store::transfer::sqlite_to_postgres(
            &args.from, &args.to,
        ))
        .map_err(|e| {
            CliError::Usage(format!(
                "migrate-db from {} to {}: {e}; the target is unchanged",
                redacted_url(&args.from),
                redacted_url(&args.to)
            ))
        })?;
    for (table, rows) in &report.tables {
        writeln!(out, "{table}\t{rows}").map_err(CliError::Output)?;
    }
    writeln!(
        out,
        "copied {} to {} in one transaction; start the servers with --database {} and the \
         same signing key file",
        redacted_url(&args.from),
        redacted_url(&args.to),
        redacted_url(&args.to)
    )
    .map_err(CliError::Output)
}
