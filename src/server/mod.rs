//! The calibration service: configuration, startup (database, migrations), serving, graceful
//! shutdown.

mod listeners;

use crate::http::{AppState, Application, DEFAULT_BODY_LIMIT, app};
use crate::store::{Repository, StoreError};
use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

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
}

impl Server {
    pub async fn bind(config: &ServerConfig) -> Result<Self, ServerError> {
        let signing_key = Arc::new(crate::signing::Keypair::load_or_create(
            &config.signing_key_path(),
        )?);
        let repo = crate::store::connect(&config.database)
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
        let state = AppState::new(
            repo.clone(),
            config.body_limit,
            config.fit_workers,
            signing_key,
        );
        Ok(Server {
            listeners,
            repo,
            state,
        })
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
        let app = app(self.state);
        let (stop, stopped) = tokio::sync::watch::channel(false);
        let mut threads = Vec::new();
        for (n, socket) in self.listeners.others.into_iter().enumerate() {
            let app = app.clone();
            let mut stopped = stopped.clone();
            let thread = std::thread::Builder::new()
                .name(format!("gyrocal-http-{}", n + 1))
                .spawn(move || {
                    listeners::thread_runtime()?.block_on(async move {
                        let stop = async move {
                            let _ = stopped.wait_for(|stop| *stop).await;
                        };
                        serve_on(socket, app, stop).await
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
        let result = serve_on(self.listeners.first, app, stop_all).await;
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
        self.repo.close().await;
        result.and(others.map(drop)).map_err(ServerError::Serve)
    }
}

/// Serves `app` on one listening socket, on the current runtime, until `stop` completes.
async fn serve_on(
    socket: std::net::TcpListener,
    app: Application,
    stop: impl Future<Output = ()> + Send + 'static,
) -> io::Result<()> {
    let listener = tokio::net::TcpListener::from_std(socket)?;
    let app = axum::ServiceExt::<axum::extract::Request>::into_make_service(app);
    axum::serve(listener, app)
        .with_graceful_shutdown(stop)
        .await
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
