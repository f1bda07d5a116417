use super::CliError;
use crate::server::{ConnectionLimits, ServerConfig, serve};
use crate::service::inflight::UploadLimits;
use crate::service::rate_limit::RateLimit;
use crate::service::signin::{SIGNIN_PER_ADDRESS, SIGNIN_PER_TOKEN, SignInRates};
use clap::Args;
use std::net::SocketAddr;
use std::time::Duration;

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "GYROCAL_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Database URL: `sqlite://file.db` (created and migrated if missing) or
    /// `postgres://user@host:port/database` (migrated).
    #[arg(long, env = "GYROCAL_DATABASE", default_value = "sqlite://gyrocal.db")]
    pub database: String,
    /// How long start-up waits for a PostgreSQL server that refuses connections or is still
    /// starting (e.g. `30s`, `0s`: not at all); a wrong password, database or host fails at once.
    #[arg(long, env = "GYROCAL_DATABASE_WAIT", default_value = "30s", value_parser = humantime::parse_duration)]
    pub database_wait: Duration,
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
    // Connections (docs/operations.md, "Connections and timeouts").
    /// Seconds a request head may take to arrive, from its first byte.
    #[arg(long, env = "GYROCAL_HEADER_TIMEOUT", value_name = "SECONDS", default_value = "10", value_parser = seconds)]
    pub header_timeout: Duration,
    /// Seconds a connection may wait for a request, new or kept alive.
    #[arg(long, env = "GYROCAL_IDLE_TIMEOUT", value_name = "SECONDS", default_value = "75", value_parser = seconds)]
    pub idle_timeout: Duration,
    /// Open connections at most, across the serving threads (lowered to stay under the
    /// open-file limit); past it a new connection takes the place of the longest idle one, or is
    /// closed at once if none is idle.
    #[arg(long, env = "GYROCAL_MAX_CONNECTIONS", default_value = "10000", value_parser = positive)]
    pub max_connections: usize,
    /// Header fields in a request head at most (more: 431).
    #[arg(long, env = "GYROCAL_MAX_HEADERS", default_value = "100", value_parser = positive)]
    pub max_headers: usize,
    /// Bytes of a request head (request line and header fields) at most (more: 431).
    #[arg(long, env = "GYROCAL_MAX_HEADER_BYTES", default_value = "32768", value_parser = positive)]
    pub max_header_bytes: usize,
    /// Longest time an upload's or refit's ingest and fit may run (e.g. `30s`, `500ms`); past
    /// it the request gets 422. Also the longest wait for a free fit worker (then 503).
    #[arg(long, env = "GYROCAL_FIT_DEADLINE", default_value = "30s", value_parser = humantime::parse_duration)]
    pub fit_deadline: Duration,
    /// Largest inflated size of a gzip or zstd session, bytes (413 past it) [default: 2 x the
    /// body limit].
    #[arg(long, env = "GYROCAL_INFLATED_LIMIT")]
    pub inflated_limit: Option<u64>,
    /// Budget of request-body bytes being received or fitted at once, bytes.
    #[arg(long, env = "GYROCAL_INFLIGHT_BYTES", default_value_t = crate::service::inflight::DEFAULT_INFLIGHT_BYTES)]
    pub inflight_bytes: u64,
    /// How long an upload waits for room in that budget before a 503 with Retry-After.
    #[arg(long, env = "GYROCAL_INFLIGHT_WAIT", default_value = "10s", value_parser = humantime::parse_duration)]
    pub inflight_wait: Duration,
    /// Longest pause between two pieces of a request body (then 408).
    #[arg(long, env = "GYROCAL_BODY_IDLE_TIMEOUT", default_value = "30s", value_parser = humantime::parse_duration)]
    pub body_idle_timeout: Duration,
    /// Slowest average body rate, bytes/s, once the grace period has passed (then 408); 0: none.
    #[arg(long, env = "GYROCAL_BODY_MIN_RATE", default_value_t = crate::service::inflight::DEFAULT_BODY_MIN_RATE)]
    pub body_min_rate: u64,
    /// Time a body has before the minimum rate applies.
    #[arg(long, env = "GYROCAL_BODY_RATE_GRACE", default_value = "10s", value_parser = humantime::parse_duration)]
    pub body_rate_grace: Duration,
    /// Dashboard sign-in attempts from one client address (an IPv6 /64) allowed at once.
    #[arg(long, env = "GYROCAL_SIGNIN_ADDRESS_BURST", default_value_t = crate::service::signin::SIGNIN_PER_ADDRESS.burst, value_parser = positive_u32)]
    pub signin_address_burst: u32,
    /// Then one more attempt from the address per this many seconds.
    #[arg(long, env = "GYROCAL_SIGNIN_ADDRESS_INTERVAL", value_name = "SECONDS", default_value = "2", value_parser = seconds)]
    pub signin_address_interval: Duration,
    /// Dashboard sign-ins with one token allowed at once.
    #[arg(long, env = "GYROCAL_SIGNIN_TOKEN_BURST", default_value_t = crate::service::signin::SIGNIN_PER_TOKEN.burst, value_parser = positive_u32)]
    pub signin_token_burst: u32,
    /// Then one more sign-in with the token per this many seconds.
    #[arg(long, env = "GYROCAL_SIGNIN_TOKEN_INTERVAL", value_name = "SECONDS", default_value = "6", value_parser = seconds)]
    pub signin_token_interval: Duration,
    /// Let an upload naming a model that no admin registered register it, instead of refusing
    /// it with 422 (docs/operations.md, "Models"). A name that looks like a registered model's
    /// (the same confusable skeleton, or the same when lower-cased) is refused all the same.
    #[arg(long, env = "GYROCAL_AUTO_REGISTER_MODELS")]
    pub auto_register_models: bool,
    /// Log format: human-readable text or one JSON object per line.
    #[arg(long, env = "GYROCAL_LOG_FORMAT", value_enum, default_value_t = crate::http::observability::LogFormat::Text)]
    pub log_format: crate::http::observability::LogFormat,
}

impl ServeArgs {
    pub fn connection_limits(&self) -> ConnectionLimits {
        ConnectionLimits {
            header_timeout: self.header_timeout,
            idle_timeout: self.idle_timeout,
            max_connections: self.max_connections,
            max_headers: self.max_headers,
            max_header_bytes: self.max_header_bytes,
        }
    }
}

/// A positive number of seconds, fractions allowed (`0.5`).
fn seconds(s: &str) -> Result<Duration, String> {
    let secs: f64 = s
        .parse()
        .map_err(|_| format!("{s:?} is not a number of seconds"))?;
    match Duration::try_from_secs_f64(secs) {
        Ok(d) if !d.is_zero() => Ok(d),
        _ => Err(format!("{s:?}: the number of seconds must be above 0")),
    }
}

fn positive_u32(s: &str) -> Result<u32, String> {
    match s.parse::<u32>() {
        Ok(n) if n > 0 => Ok(n),
        _ => Err(format!(
            "{s:?} is not a whole number from 1 to {}",
            u32::MAX
        )),
    }
}

fn positive(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n > 0 => Ok(n),
        _ => Err(format!("{s:?} is not a whole number above 0")),
    }
}

pub fn run(args: &ServeArgs) -> Result<(), CliError> {
    // Held to the end of `run`: the log queue is flushed when it drops.
    let _log_writer = crate::http::observability::init_logging(args.log_format);
    let mut config = ServerConfig::new(args.listen, args.database.clone());
    config.body_limit = args.body_limit;
    config.signing_key = args.signing_key.clone();
    config.database_wait = args.database_wait;
    if let Some(n) = args.fit_workers {
        config.fit_workers = n.max(1);
    }
    if let Some(n) = args.http_threads {
        config.http_threads = n.max(1);
    }
    config.connections = args.connection_limits();
    config.signin = SignInRates {
        per_address: RateLimit {
            burst: args.signin_address_burst,
            interval: args.signin_address_interval,
            ..SIGNIN_PER_ADDRESS
        },
        per_token: RateLimit {
            burst: args.signin_token_burst,
            interval: args.signin_token_interval,
            ..SIGNIN_PER_TOKEN
        },
    };
    config.auto_register_models = args.auto_register_models;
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        serve: ServeArgs,
    }

    #[test]
    fn the_serve_flags_default_to_the_documented_limits() {
        let cli = Cli::try_parse_from(["gyrocal"]).unwrap();
        assert_eq!(cli.serve.connection_limits(), ConnectionLimits::default());
        assert_eq!(
            cli.serve.database_wait,
            crate::store::postgres::DEFAULT_STARTUP_WAIT
        );
        let s = &cli.serve;
        assert_eq!(
            (s.signin_address_burst, s.signin_address_interval),
            (SIGNIN_PER_ADDRESS.burst, SIGNIN_PER_ADDRESS.interval)
        );
        assert_eq!(
            (s.signin_token_burst, s.signin_token_interval),
            (SIGNIN_PER_TOKEN.burst, SIGNIN_PER_TOKEN.interval)
        );
    }

    #[test]
    fn timeouts_take_fractions_of_a_second_and_refuse_zero() {
        assert_eq!(seconds("0.5"), Ok(Duration::from_millis(500)));
        assert!(seconds("0").is_err());
        assert!(seconds("-1").is_err());
        assert!(seconds("ten").is_err());
        assert!(positive("0").is_err());
    }
}
