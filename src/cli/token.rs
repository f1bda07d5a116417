//! `gyrocal token create|list|revoke`: API tokens in the service's database.
//!
//! `create` prints the token once, alone on the last line of stdout; only its SHA-256 is
//! stored. A running server notices a revoke within its token cache time (2 s).
//!
//! A device token says which serial numbers it may read: `--serial-prefix P` (P a valid start
//! of a serial number, never empty) or, explicitly, `--any-serial`.

use super::CliError;
use crate::auth::Role;
use crate::service::ServiceError;
use crate::service::tokens::{TokenRequest, Tokens};
use clap::{Args, Subcommand};
use std::io::Write;

#[derive(Debug, Args)]
pub struct TokenArgs {
    /// Database URL (as for `serve`): `sqlite://file.db`, created and migrated if missing, or
    /// `postgres://...`, migrated.
    #[arg(
        long,
        env = "GYROCAL_DATABASE",
        default_value = "sqlite://gyrocal.db",
        global = true
    )]
    pub database: String,
    #[command(subcommand)]
    pub command: TokenCommand,
}

#[derive(Debug, Subcommand)]
pub enum TokenCommand {
    /// Create a token and print it (once, on the last line).
    Create {
        /// station, device, qa or admin.
        #[arg(long)]
        role: Role,
        /// A unique name; the audit trail names the token by it.
        #[arg(long)]
        name: String,
        /// Device tokens: serial numbers this token may read start with this (1 to 64 of
        /// A-Z a-z 0-9 - _ ., not starting with '.').
        #[arg(long, conflicts_with = "any_serial")]
        serial_prefix: Option<String>,
        /// Device tokens: may read every serial number (instead of --serial-prefix).
        #[arg(long)]
        any_serial: bool,
    },
    /// List the tokens (never the tokens themselves).
    List,
    /// Revoke the token with this name.
    Revoke {
        /// The token's name.
        name: String,
    },
}

impl clap::ValueEnum for Role {
    fn value_variants<'a>() -> &'a [Self] {
        &Role::ALL
    }
    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.as_str()))
    }
}

fn service_error(e: ServiceError) -> CliError {
    CliError::Usage(e.to_string())
}

pub fn run(args: &TokenArgs, mut out: impl Write) -> Result<(), CliError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(CliError::Output)?;
    runtime.block_on(async {
        let repo = crate::store::connect(&args.database).await.map_err(|e| {
            CliError::Usage(format!(
                "database {}: {e}",
                crate::store::redacted_url(&args.database)
            ))
        })?;
        let result = command(&Tokens::new(repo.as_ref()), &args.command, &mut out).await;
        repo.close().await;
        result
    })
}

async fn command(
    tokens: &Tokens<'_>,
    command: &TokenCommand,
    out: &mut impl Write,
) -> Result<(), CliError> {
    match command {
        TokenCommand::Create {
            role,
            name,
            serial_prefix,
            any_serial,
        } => {
            if *role == Role::Device && serial_prefix.is_none() && !any_serial {
                return Err(CliError::Usage(
                    "a device token needs --serial-prefix PREFIX (the serial numbers it may \
                     read start with it) or, to read every device, --any-serial"
                        .into(),
                ));
            }
            if *role != Role::Device && *any_serial {
                return Err(CliError::Usage(
                    "--any-serial applies to device tokens only".into(),
                ));
            }
            let (token, record) = tokens
                .create(TokenRequest {
                    role: *role,
                    name: name.clone(),
                    serial_prefix: serial_prefix.clone(),
                })
                .await
                .map_err(service_error)?;
            writeln!(
                out,
                "created token {} (id {}, role {}{}); it is shown only now:",
                record.name,
                record.id,
                record.role,
                record
                    .serial_prefix
                    .as_deref()
                    .map(|p| format!(", serial prefix {p:?}"))
                    .unwrap_or_default()
            )
            .and_then(|()| writeln!(out, "{token}"))
            .map_err(CliError::Output)
        }
        TokenCommand::List => {
            let tokens = tokens.list().await.map_err(service_error)?;
            writeln!(out, "id\tname\trole\tserial_prefix\tcreated_at\trevoked_at")
                .map_err(CliError::Output)?;
            for t in tokens {
                writeln!(
                    out,
                    "{}\t{}\t{}\t{}\t{}\t{}",
                    t.id,
                    t.name,
                    t.role,
                    t.serial_prefix.as_deref().unwrap_or("-"),
                    t.created_at,
                    t.revoked_at.as_deref().unwrap_or("-")
                )
                .map_err(CliError::Output)?;
            }
            Ok(())
        }
        TokenCommand::Revoke { name } => {
            let t = tokens.revoke(name).await.map_err(service_error)?;
            writeln!(
                out,
                "revoked token {} at {}; a running server stops accepting it within {} s",
                t.name,
                t.revoked_at.as_deref().unwrap_or("?"),
                crate::service::tokens::TOKEN_CACHE_TTL.as_secs()
            )
            .map_err(CliError::Output)
        }
    }
}
