//! Dashboard sign-in sessions, kept in the database so that every replica on it knows them.
//!
//! Signing in takes a `qa` or `admin` token once; the browser then holds a random 256-bit id in
//! a cookie (`crate::ui::session`) and the database its SHA-256, the session's CSRF token, the
//! token's SHA-256 and the expiry. Every page looks the token up again by its hash (through the
//! token cache), so a revoked token ends its sessions within the cache's lifetime. At most
//! [`MAX_SESSIONS`] are stored: a new one pushes out those nearest to expiry.

use super::error::{ServiceError, ServiceResult};
use super::{Caller, Service};
use crate::auth::{Role, token_hash};
use crate::store::{NewUiSession, rfc3339};
use std::sync::Arc;
use std::time::Duration;

/// How long a dashboard session lasts after sign-in.
pub const SESSION_TTL: Duration = Duration::from_secs(8 * 3600);
/// Sessions stored at once.
pub const MAX_SESSIONS: i64 = 10_000;

/// A new session: the id for the cookie (shown to this browser only) and its CSRF token.
pub struct SignedIn {
    pub id: String,
    pub csrf: String,
    pub caller: Arc<Caller>,
}

/// Why a token could not sign in.
pub enum Refused {
    /// Unknown or revoked.
    Unknown,
    /// A `station` or `device` token.
    Role(Role),
}

/// A signed-in page's caller and the session's CSRF token.
pub struct SessionViewer {
    pub caller: Arc<Caller>,
    pub csrf: String,
}

fn random_hex() -> ServiceResult<String> {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes)
        .map_err(|e| ServiceError::internal("no random numbers from the OS", e))?;
    Ok(crate::hex::encode(&bytes))
}

impl Service {
    /// Signs `token` in to the dashboard: only `qa` and `admin` tokens may.
    pub async fn sign_in(&self, token: &str) -> ServiceResult<Result<SignedIn, Refused>> {
        let Some(caller) = self.authenticate(token).await? else {
            return Ok(Err(Refused::Unknown));
        };
        if !matches!(caller.role, Role::Qa | Role::Admin) {
            return Ok(Err(Refused::Role(caller.role)));
        }
        let (id, csrf) = (random_hex()?, random_hex()?);
        let now = jiff::Timestamp::now();
        let ttl = jiff::SignedDuration::try_from(SESSION_TTL)
            .map_err(|e| ServiceError::internal("the session lifetime", e))?;
        let expires = now
            .checked_add(ttl)
            .map_err(|e| ServiceError::internal("the session's expiry", e))?;
        self.repo
            .insert_ui_session(
                NewUiSession {
                    id_sha256: token_hash(&id),
                    token_sha256: token_hash(token),
                    csrf: csrf.clone(),
                    created_at: rfc3339(now),
                    expires_at: rfc3339(expires),
                },
                MAX_SESSIONS,
            )
            .await?;
        tracing::info!(actor = %caller.name, "dashboard sign-in");
        Ok(Ok(SignedIn { id, csrf, caller }))
    }

    /// The viewer of the session whose cookie holds `id`: `None` when the session is unknown,
    /// expired or signed out, or its token is revoked or may no longer sign in (then the
    /// session is ended too).
    pub async fn signed_in(&self, id: &str) -> ServiceResult<Option<SessionViewer>> {
        let id_sha256 = token_hash(id);
        let Some(session) = self.repo.ui_session(&id_sha256).await? else {
            return Ok(None);
        };
        let caller = self
            .authenticate_hash(&session.token_sha256)
            .await?
            .filter(|c| matches!(c.role, Role::Qa | Role::Admin));
        match caller {
            Some(caller) => Ok(Some(SessionViewer {
                caller,
                csrf: session.csrf,
            })),
            None => {
                self.repo.delete_ui_session(&id_sha256).await?;
                Ok(None)
            }
        }
    }

    /// Ends the session whose cookie holds `id`, on every replica.
    pub async fn sign_out(&self, id: &str) -> ServiceResult<()> {
        Ok(self.repo.delete_ui_session(&token_hash(id)).await?)
    }
}
