//! The service layer's one error type: what a use case can fail with, in domain terms. The HTTP
//! layer maps it to problem+json in one place (`impl From<ServiceError> for ApiError`); the CLI
//! prints it.

use crate::store::StoreError;

/// Any error of a lower layer kept as it is, for the log (never shown to a client).
pub type BoxError = Box<dyn std::error::Error + Send + Sync>;

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// A request value breaks a domain rule (a serial number, a label, a fit option, a time).
    #[error("{0}")]
    Invalid(String),
    /// The body is not a readable session.
    #[error("{0}")]
    InvalidSession(String),
    /// A gzip session that inflates past the server's inflated-size limit.
    #[error("{0}")]
    SessionTooLarge(String),
    /// The session reads but cannot be fitted (or not within the fit deadline).
    #[error("{0}")]
    Unfittable(String),
    #[error("{0}")]
    NotFound(String),
    /// A model name that no admin registered (an upload's, a device's model change): nothing
    /// written. The message names the closest registered models.
    #[error("{0}")]
    UnregisteredModel(String),
    /// An idempotency key this caller used before for other bytes; nothing was written.
    #[error("{0}")]
    IdempotencyKeyReused(String),
    /// A bound on work in flight is reached (fit workers, the body budget): retry later.
    #[error("{detail}")]
    Busy { detail: String, retry_after_s: u64 },
    /// The request that asked for the work is gone (its job was cancelled).
    #[error("{0}")]
    Cancelled(String),
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Something that should not happen: logged with its source, shown as a generic message.
    #[error("{context}: {source}")]
    Internal {
        context: &'static str,
        #[source]
        source: BoxError,
    },
}

impl ServiceError {
    pub fn internal(context: &'static str, source: impl Into<BoxError>) -> Self {
        ServiceError::Internal {
            context,
            source: source.into(),
        }
    }
}

pub type ServiceResult<T> = Result<T, ServiceError>;
