use super::CliError;
use crate::http::inflight::UploadLimits;
use crate::server::{ServerConfig, serve};
use clap::Args;
use std::net::SocketAddr;
use std::time::Duration;

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "GYROCAL_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// SQLite database URL; the file is created and migrated if missing.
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
    /// Longest time an upload's or refit's ingest and fit may run (e.g. `30s`, `500ms`); past
    /// it the request gets 422. Also the longest wait for a free fit worker (then 503).
    #[arg(long, env = "GYROCAL_FIT_DEADLINE", default_value = "30s", value_parser = humantime::parse_duration)]
    pub fit_deadline: Duration,
    /// Largest inflated size of a gzip session, bytes (413 past it) [default: 2 x the body
    /// limit].
    #[arg(long, env = "GYROCAL_INFLATED_LIMIT")]
    pub inflated_limit: Option<u64>,
    /// Budget of request-body bytes being received or fitted at once, bytes.
    #[arg(long, env = "GYROCAL_INFLIGHT_BYTES", default_value_t = crate::http::inflight::DEFAULT_INFLIGHT_BYTES)]
    pub inflight_bytes: u64,
    /// How long an upload waits for room in that budget before a 503 with Retry-After.
    #[arg(long, env = "GYROCAL_INFLIGHT_WAIT", default_value = "10s", value_parser = humantime::parse_duration)]
    pub inflight_wait: Duration,
    /// Longest pause between two pieces of a request body (then 408).
    #[arg(long, env = "GYROCAL_BODY_IDLE_TIMEOUT", default_value = "30s", value_parser = humantime::parse_duration)]
    pub body_idle_timeout: Duration,
    /// Slowest average body rate, bytes/s, once the grace period has passed (then 408); 0: none.
    #[arg(long, env = "GYROCAL_BODY_MIN_RATE", default_value_t = crate::http::inflight::DEFAULT_BODY_MIN_RATE)]
    pub body_min_rate: u64,
    /// Time a body has before the minimum rate applies.
    #[arg(long, env = "GYROCAL_BODY_RATE_GRACE", default_value = "10s", value_parser = humantime::parse_duration)]
    pub body_rate_grace: Duration,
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
    config.uploads = UploadLimits {
        inflated_limit: args.inflated_limit,
        inflight_bytes: args.inflight_bytes,
        inflight_wait: args.inflight_wait,
        body_idle_timeout: args.body_idle_timeout,
        body_min_rate: args.body_min_rate,
        body_rate_grace: args.body_rate_grace,
        fit_deadline: args.fit_deadline,
    };
    // This thread serves the first listener; `Server::run` starts one thread for each other.
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(CliError::Output)?;
    runtime
        .block_on(serve(config))
        .map_err(|e| CliError::Usage(e.to_string()))
}
