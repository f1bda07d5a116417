//! The calibration service: configuration, startup (database, migrations), serving, graceful
//! shutdown.

use crate::http::{AppState, DEFAULT_BODY_LIMIT, app};
use crate::store::{SqliteRepository, StoreError};
use std::future::Future;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Clone, Debug)]
pub struct ServerConfig {
    pub listen: SocketAddr,
    /// `sqlite://path/to/file.db`.
    pub database: String,
    pub body_limit: usize,
    /// Ingest + fit jobs at once; default: the number of cores.
    pub fit_workers: usize,
    /// The Ed25519 signing key file; default: `gyrocal-signing.key` next to the database.
    pub signing_key: Option<PathBuf>,
}

impl ServerConfig {
    pub fn new(listen: SocketAddr, database: impl Into<String>) -> Self {
        ServerConfig {
            listen,
            database: database.into(),
            body_limit: DEFAULT_BODY_LIMIT,
            fit_workers: std::thread::available_parallelism().map_or(2, |n| n.get()),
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

/// `gyrocal-signing.key` beside the file of a `sqlite:` URL.
pub fn default_signing_key_path(database: &str) -> PathBuf {
    let path = database
        .strip_prefix("sqlite://")
        .or_else(|| database.strip_prefix("sqlite:"))
        .unwrap_or(database);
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
    listener: tokio::net::TcpListener,
    repo: Arc<SqliteRepository>,
    state: AppState,
}

impl Server {
    pub async fn bind(config: &ServerConfig) -> Result<Self, ServerError> {
        let signing_key = Arc::new(crate::signing::Keypair::load_or_create(
            &config.signing_key_path(),
        )?);
        let repo = Arc::new(SqliteRepository::connect(&config.database).await.map_err(
            |source| ServerError::Store {
                url: config.database.clone(),
                source,
            },
        )?);
        let listener = tokio::net::TcpListener::bind(config.listen)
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
            listener,
            repo,
            state,
        })
    }

    pub fn local_addr(&self) -> Result<SocketAddr, ServerError> {
        self.listener.local_addr().map_err(ServerError::Serve)
    }

    /// Serves until `shutdown` completes, then finishes in-flight requests and closes the
    /// database.
    pub async fn run(
        self,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<(), ServerError> {
        crate::http::observability::spawn_metrics_upkeep();
        let app = axum::ServiceExt::<axum::extract::Request>::into_make_service(app(self.state));
        let result = axum::serve(self.listener, app)
            .with_graceful_shutdown(shutdown)
            .await
            .map_err(ServerError::Serve);
        self.repo.close().await;
        result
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
    tracing::info!(addr = %server.local_addr()?, database = %config.database, "gyrocal serving");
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
    }
}
