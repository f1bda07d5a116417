//! `gyrocal token create|list|revoke`: API tokens in the service's database.
//!
//! `create` prints the token once, alone on the last line of stdout; only its SHA-256 is
//! stored. A running server notices a revoke within its token cache time (2 s).
//!
//! A device token says which serial numbers it may read: `--serial-prefix P` (P a valid start
//! of a serial number, never empty) or, explicitly, `--any-serial`.

use super::CliError;
use crate::auth::{Role, SerialScope, check_name, generate_token, token_hash};
use crate::store::{NewToken, Repository, StoreError, TokenRecord};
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

/// Creates a token in `repo` and returns its text (the CLI and the tests use this).
/// `serial_prefix`: `Some` for a device token restricted to it (checked, never empty); `None`
/// for no restriction (the CLI asks for `--any-serial` to say so).
pub async fn create_token(
    repo: &dyn Repository,
    role: Role,
    name: &str,
    serial_prefix: Option<&str>,
) -> Result<(String, TokenRecord), CliError> {
    check_name(name).map_err(CliError::Usage)?;
    if serial_prefix.is_some() && role != Role::Device {
        return Err(CliError::Usage(
            "--serial-prefix applies to device tokens only".into(),
        ));
    }
    let scope = match serial_prefix {
        Some(prefix) => SerialScope::prefix(prefix).map_err(CliError::Usage)?,
        None => SerialScope::Any,
    };
    let token = generate_token()
        .map_err(|e| CliError::Usage(format!("no random numbers from the OS: {e}")))?;
    let record = repo
        .insert_token(NewToken {
            name: name.to_string(),
            role,
            serial_prefix: scope.stored().map(str::to_string),
            token_sha256: token_hash(&token),
        })
        .await
        .map_err(store_error)?;
    Ok((token, record))
}

fn store_error(e: StoreError) -> CliError {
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
        let result = command(repo.as_ref(), &args.command, &mut out).await;
        repo.close().await;
        result
    })
}

async fn command(
    repo: &dyn Repository,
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
            let (token, record) = create_token(repo, *role, name, serial_prefix.as_deref()).await?;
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
            let tokens = repo.list_tokens().await.map_err(store_error)?;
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
            match repo.revoke_token(name).await.map_err(store_error)? {
                Some(t) => writeln!(
                    out,
                    "revoked token {} at {}; a running server stops accepting it within 2 s",
                    t.name,
                    t.revoked_at.as_deref().unwrap_or("?")
                )
                .map_err(CliError::Output),
                None => Err(CliError::Usage(format!("no token named {name:?}"))),
            }
        }
    }
}
