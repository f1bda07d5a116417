//! The calibration service: configuration, startup (database, migrations), serving, graceful
//! shutdown.

mod accept;
mod cache_sync;
mod connection;
pub mod fd_limit;
mod head_errors;
mod listeners;

use crate::http::{AppState, DEFAULT_BODY_LIMIT, app};
use crate::service::Service;
use crate::service::inflight::UploadLimits;
use crate::store::{Repository, StoreError};
use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// Timeouts and limits of every connection (docs/operations.md, "Connections and timeouts").
/// The defaults are what a reverse proxy in front of an API would set.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConnectionLimits {
    /// A request head must be complete this long after its first byte.
    pub header_timeout: Duration,
    /// A connection with no request begun, new or kept alive, is closed after this long.
    pub idle_timeout: Duration,
    /// Open connections across all serving threads; lowered at start-up to stay under the
    /// open-file limit ([`fd_limit`]).
    pub max_connections: usize,
    /// Header fields in a request head.
    pub max_headers: usize,
    /// Bytes of a request head: request line and header fields.
    pub max_header_bytes: usize,
}

impl ConnectionLimits {
    pub const DEFAULT_HEADER_TIMEOUT: Duration = Duration::from_secs(10);
    /// Longer than the 60 s after which nginx's upstream keep-alive and the common load
    /// balancers drop an idle connection: the proxy closes first, and never sends a request on a
    /// connection the server is closing.
    pub const DEFAULT_IDLE_TIMEOUT: Duration = Duration::from_secs(75);
    pub const DEFAULT_MAX_CONNECTIONS: usize = 10_000;
    pub const DEFAULT_MAX_HEADERS: usize = 100;
    pub const DEFAULT_MAX_HEADER_BYTES: usize = 32 * 1024;
}

impl Default for ConnectionLimits {
    fn default() -> Self {
        ConnectionLimits {
            header_timeout: Self::DEFAULT_HEADER_TIMEOUT,
            idle_timeout: Self::DEFAULT_IDLE_TIMEOUT,
            max_connections: Self::DEFAULT_MAX_CONNECTIONS,
            max_headers: Self::DEFAULT_MAX_HEADERS,
            max_header_bytes: Self::DEFAULT_MAX_HEADER_BYTES,
        }
    }
}

#[derive(Clone, Debug)]
pub struct ServerConfig {
    pub listen: SocketAddr,
    /// `sqlite://path/to/file.db` or `postgres://user@host:port/database`.
    pub database: String,
    pub body_limit: usize,
    /// Ingest + fit jobs at once; default: the number of cores.
    pub fit_workers: usize,
    /// Threads serving HTTP, each with its own runtime and socket ([`listeners`]); default: the
    /// number of cores.
    pub http_threads: usize,
    /// The Ed25519 signing key file; default: `gyrocal-signing.key` next to the database.
    pub signing_key: Option<PathBuf>,
    /// How long start-up waits for a database server that refuses connections or is starting
    /// (PostgreSQL); default [`crate::store::postgres::DEFAULT_STARTUP_WAIT`].
    pub database_wait: std::time::Duration,
    pub connections: ConnectionLimits,
    /// Bounds on uploads in flight and the fit deadline.
    pub uploads: UploadLimits,
    /// Dashboard sign-in attempts per client address and per token.
    pub signin: crate::service::signin::SignInRates,
    /// An upload naming an unregistered model registers it (`--auto-register-models`); off by
    /// default, when such an upload is refused (422). Look-alikes are refused either way.
    pub auto_register_models: bool,
}

impl ServerConfig {
    pub fn new(listen: SocketAddr, database: impl Into<String>) -> Self {
        ServerConfig {
            listen,
            database: database.into(),
            body_limit: DEFAULT_BODY_LIMIT,
            fit_workers: cores(),
            http_threads: cores(),
            signing_key: None,
            database_wait: crate::store::postgres::DEFAULT_STARTUP_WAIT,
            connections: ConnectionLimits::default(),
            uploads: UploadLimits::default(),
            signin: crate::service::signin::SignInRates::default(),
            auto_register_models: false,
        }
    }

    /// The signing key path: the configured one, else `gyrocal-signing.key` in the database's
    /// directory (the current directory for an in-memory database).
    pub fn signing_key_path(&self) -> PathBuf {
        self.signing_key
            .clone()
            .unwrap_or_else(|| default_signing_key_path(&self.database))
    }
}

fn cores() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get())
}

/// `gyrocal-signing.key` beside the file of a `sqlite:` URL; in the current directory for
/// another database (PostgreSQL), whose replicas must all be given the same key.
pub fn default_signing_key_path(database: &str) -> PathBuf {
    let Some(path) = database
        .strip_prefix("sqlite://")
        .or_else(|| database.strip_prefix("sqlite:"))
    else {
        return PathBuf::from("gyrocal-signing.key");
    };
    let path = path.split('?').next().unwrap_or("");
    let dir = match path {
        "" | ":memory:" => None,
        p => Path::new(p).parent(),
    };
    dir.unwrap_or(Path::new("")).join("gyrocal-signing.key")
}

#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error("database {url}: {source}")]
    Store { url: String, source: StoreError },
    #[error("listening on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error(transparent)]
    SigningKey(#[from] crate::signing::KeyError),
    #[error("serving: {0}")]
    Serve(std::io::Error),
}

/// A server bound to its address, with its database open and migrated.
pub struct Server {
    listeners: listeners::ListenerGroup,
    repo: Arc<dyn Repository>,
    state: AppState,
    /// With `max_connections` as in force (under the open-file limit).
    connections: ConnectionLimits,
}

impl Server {
    pub async fn bind(config: &ServerConfig) -> Result<Self, ServerError> {
        let signing_key = Arc::new(crate::signing::Keypair::load_or_create(
            &config.signing_key_path(),
        )?);
        let repo = crate::store::connect_waiting(&config.database, config.database_wait)
            .await
            .map_err(|source| ServerError::Store {
                url: crate::store::redacted_url(&config.database),
                source,
            })?;
        let listeners = listeners::ListenerGroup::bind(config.listen, config.http_threads)
            .await
            .map_err(|source| ServerError::Bind {
                addr: config.listen,
                source,
            })?;
        let service = Arc::new(
            Service::new(
                repo.clone(),
                signing_key,
                config.fit_workers,
                &config.uploads,
                config.body_limit,
            )
            .with_signin_rates(&config.signin)
            .with_auto_register_models(config.auto_register_models),
        );
        match service.stored_names_breaking_the_rule().await {
            Ok(names) => {
                for (what, name, why) in names {
                    tracing::warn!(what, name = %name, reason = %why,
                        "a name stored before the label rule breaks it: it keeps working, but \
                         cannot be typed anew (docs/operations.md, \"Labels\")");
                }
            }
            Err(e) => tracing::warn!(error = %e, "checking stored names against the label rule"),
        }
        let state = AppState::new(service, config.body_limit, config.uploads.clone());
        let mut connections = config.connections.clone();
        connections.max_connections =
            fd_limit::connection_limit(connections.max_connections, fd_limit::raise_nofile());
        if connections.max_connections < config.connections.max_connections {
            tracing::warn!(
                configured = config.connections.max_connections,
                in_force = connections.max_connections,
                "the connection limit is lowered to stay under the open-file limit \
                 (RLIMIT_NOFILE) with room for the database; raise `ulimit -n` \
                 (LimitNOFILE= in a systemd unit) for more"
            );
        }
        Ok(Server {
            listeners,
            repo,
            state,
            connections,
        })
    }

    /// The use cases this server serves: what other front ends in the same process (tests, a
    /// dashboard) call to share its cache and fit pool.
    pub fn service(&self) -> Arc<Service> {
        self.state.service.clone()
    }

    /// The connection limits in force.
    pub fn connection_limits(&self) -> &ConnectionLimits {
        &self.connections
    }

    pub fn local_addr(&self) -> Result<SocketAddr, ServerError> {
        Ok(self.listeners.addr)
    }

    /// Serves until `shutdown` completes, then finishes in-flight requests on every serving
    /// thread and closes the database. The first listener is served on the caller's runtime,
    /// each other one on a thread of its own.
    pub async fn run(
        self,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<(), ServerError> {
        crate::http::observability::spawn_metrics_upkeep();
        let service = self.state.service.clone();
        let fit_pool = service.fit_pool();
        // Other replicas' writes, applied to this one's caches (PostgreSQL only). The cache
        // follows the feed before anything is served: it answers nothing until the feed listens.
        let sync = self.repo.changes().map(|changes| {
            service.cache().follow_feed();
            AbortOnDrop(tokio::spawn(cache_sync::run(changes, service.clone())))
        });
        let app = app(self.state);
        let limits = self.connections;
        let open = accept::Connections::new(limits.max_connections);
        let (stop, stopped) = tokio::sync::watch::channel(false);
        let mut threads = Vec::new();
        for (n, socket) in self.listeners.others.into_iter().enumerate() {
            let app = app.clone();
            let limits = limits.clone();
            let open = open.clone();
            let mut stopped = stopped.clone();
            let thread = std::thread::Builder::new()
                .name(format!("gyrocal-http-{}", n + 1))
                .spawn(move || {
                    listeners::thread_runtime()?.block_on(async move {
                        let stop = async move {
                            let _ = stopped.wait_for(|stop| *stop).await;
                        };
                        accept::serve_on(socket, app, limits, open, stop).await
                    })
                });
            match thread {
                Ok(thread) => threads.push(thread),
                Err(e) => {
                    let _ = stop.send(true);
                    return Err(ServerError::Serve(e));
                }
            }
        }
        let stop_all = async move {
            shutdown.await;
            let _ = stop.send(true);
        };
        let result = accept::serve_on(self.listeners.first, app, limits, open, stop_all).await;
        // Joining blocks: off the runtime, which the other threads' requests may still need.
        let others = tokio::task::spawn_blocking(move || {
            threads
                .into_iter()
                .map(|t| {
                    t.join()
                        .unwrap_or_else(|_| Err(io::Error::other("an HTTP thread panicked")))
                })
                .collect::<Result<Vec<()>, io::Error>>()
        })
        .await
        .unwrap_or_else(|e| Err(io::Error::other(e)));
        // Jobs of requests that are gone (cancelled, stopping) or of the last answered ones:
        // waited for up to the fit deadline, after which their threads end with the process.
        let deadline = fit_pool.deadline();
        if !fit_pool.drain(deadline).await {
            tracing::warn!(
                deadline_ms = deadline.as_millis() as u64,
                "fits still running at the fit deadline; exiting without them"
            );
        }
        drop(sync);
        self.repo.close().await;
        result.and(others.map(drop)).map_err(ServerError::Serve)
    }
}

/// A task that ends with its owner.
struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// Completes on ctrl-c or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = terminate => {},
    }
    tracing::info!("shutting down");
}

/// Access control is on by default: without a token, say how to get the first one.
async fn warn_without_tokens(repo: &dyn crate::store::Repository) {
    if let Ok(tokens) = repo.list_tokens().await
        && tokens.iter().all(|t| t.revoked_at.is_some())
    {
        tracing::warn!(
            "no API tokens exist: protected endpoints answer 401 until one is created with \
             `gyrocal token create --role admin --name NAME --database URL` \
             (docs/operations.md, \"First admin token\")"
        );
    }
}

/// Runs the service until ctrl-c or SIGTERM.
pub async fn serve(config: ServerConfig) -> Result<(), ServerError> {
    let server = Server::bind(&config).await?;
    warn_without_tokens(server.repo.as_ref()).await;
    tracing::info!(addr = %server.local_addr()?, database = %crate::store::redacted_url(&config.database), "gyrocal serving");
    server.run(shutdown_signal()).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_signing_key_defaults_to_the_database_directory() {
        assert_eq!(
            default_signing_key_path("sqlite:///var/lib/gyrocal/gyrocal.db?mode=rwc"),
            Path::new("/var/lib/gyrocal/gyrocal-signing.key")
        );
        assert_eq!(
            default_signing_key_path("sqlite://gyrocal.db"),
            Path::new("gyrocal-signing.key")
        );
        assert_eq!(
            default_signing_key_path("sqlite::memory:"),
            Path::new("gyrocal-signing.key")
        );
        assert_eq!(
            default_signing_key_path("postgres://gyrocal@db.example/gyrocal"),
            Path::new("gyrocal-signing.key")
        );
    }
}
