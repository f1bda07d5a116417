use super::CliError;
use crate::server::{ServerConfig, serve};
use clap::Args;
use std::net::SocketAddr;

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "GYROCAL_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Database URL: `sqlite://file.db` (created and migrated if missing) or
    /// `postgres://user@host:port/database` (migrated).
    #[arg(long, env = "GYROCAL_DATABASE", default_value = "sqlite://gyrocal.db")]
    pub database: String,
    /// Largest request body, bytes.
    #[arg(long, env = "GYROCAL_BODY_LIMIT", default_value_t = crate::http::DEFAULT_BODY_LIMIT)]
    pub body_limit: usize,
    /// Fits running at once (default: the number of cores).
    #[arg(long, env = "GYROCAL_FIT_WORKERS")]
    pub fit_workers: Option<usize>,
    /// Threads serving HTTP, each with its own runtime and listening socket (default: the
    /// number of cores).
    #[arg(long, env = "GYROCAL_HTTP_THREADS")]
    pub http_threads: Option<usize>,
    /// Ed25519 signing key file, created (mode 0600) if missing [default: gyrocal-signing.key
    /// next to the database].
    #[arg(long, env = "GYROCAL_SIGNING_KEY")]
    pub signing_key: Option<std::path::PathBuf>,
    /// Log format: human-readable text or one JSON object per line.
    #[arg(long, env = "GYROCAL_LOG_FORMAT", value_enum, default_value_t = crate::http::observability::LogFormat::Text)]
    pub log_format: crate::http::observability::LogFormat,
}

pub fn run(args: &ServeArgs) -> Result<(), CliError> {
    crate::http::observability::init_logging(args.log_format);
    let mut config = ServerConfig::new(args.listen, args.database.clone());
    config.body_limit = args.body_limit;
    config.signing_key = args.signing_key.clone();
    if let Some(n) = args.fit_workers {
        config.fit_workers = n.max(1);
    }
    if let Some(n) = args.http_threads {
        config.http_threads = n.max(1);
    }
    // This thread serves the first listener; `Server::run` starts one thread for each other.
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(CliError::Output)?;
    runtime
        .block_on(serve(config))
        .map_err(|e| CliError::Usage(e.to_string()))
}
