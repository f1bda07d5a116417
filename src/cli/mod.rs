//! Command-line front end: argument definitions and the commands they run.

mod apply;
mod backup;
mod deferred;
mod error;
mod evaluate;
mod fit;
mod input;
mod migrate_db;
mod noise;
mod openapi;
mod probe;
mod report;
mod serve;
mod simulate;
pub mod token;

pub use deferred::Deferred;
pub use error::CliError;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "gyrocal",
    version,
    about = "Calibration of MEMS gyroscopes from rate-table sessions"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// Each subcommand's arguments are [`Deferred`]: clap defines only those of the one given.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Write a simulated rate-table session as CSV to stdout.
    Simulate(Deferred<simulate::SimulateArgs>),
    /// Fit the two-stage calibration to a session and print it.
    Fit(Deferred<fit::FitArgs>),
    /// Correct the samples of a session CSV with a coefficient set and write them as CSV.
    Apply(Deferred<apply::ApplyArgs>),
    /// Judge a coefficient set on another session (held-out evaluation).
    Evaluate(Deferred<evaluate::EvaluateArgs>),
    /// Allan deviation and noise figures (ARW, bias instability, RRW) of a static record.
    Noise(Deferred<noise::NoiseArgs>),
    /// Run the calibration service (HTTP API over a SQLite or PostgreSQL database).
    // Boxed: its many flags would make every command's value as large.
    Serve(Box<Deferred<serve::ServeArgs>>),
    /// Print the service's OpenAPI document.
    Openapi(Deferred<openapi::OpenapiArgs>),
    /// Copy the database consistently while the service runs (SQLite VACUUM INTO).
    Backup(Deferred<backup::BackupArgs>),
    /// Create, list and revoke API tokens.
    Token(Deferred<token::TokenArgs>),
    /// Copy a site's SQLite database into an empty PostgreSQL database, keeping every row.
    MigrateDb(Deferred<migrate_db::MigrateDbArgs>),
    /// Health check: GET /readyz on the address `serve` listens on; exit 0 if it answers 200.
    Probe(Deferred<probe::ProbeArgs>),
}

/// Runs one command, writing its output to stdout.
pub fn run(cli: Cli) -> Result<(), CliError> {
    // Locked per command, not for the whole run: `serve` logs to stdout from worker threads,
    // which would block forever behind a lock held by the main thread.
    let stdout = || std::io::stdout().lock();
    match cli.command {
        Command::Simulate(Deferred(args)) => simulate::run(&args, stdout()),
        Command::Fit(Deferred(args)) => fit::run(&args, stdout()),
        Command::Apply(Deferred(args)) => apply::run(&args, stdout()),
        Command::Evaluate(Deferred(args)) => evaluate::run(&args, stdout()),
        Command::Noise(Deferred(args)) => noise::run(&args, stdout()),
        Command::Serve(args) => serve::run(&args.0),
        Command::Openapi(Deferred(args)) => openapi::run(&args, stdout()),
        Command::Backup(Deferred(args)) => backup::run(&args, stdout()),
        Command::Token(Deferred(args)) => token::run(&args, stdout()),
        Command::MigrateDb(Deferred(args)) => migrate_db::run(&args, stdout()),
        Command::Probe(Deferred(args)) => probe::run(&args, stdout()),
    }
}
