//! Dashboard sign-in sessions, kept in the database so that every replica knows every
//! signed-in browser: opening one for a caller, finding the caller behind a session id, ending
//! one. The session id (random, 256 bits) lives only in the browser's cookie; the database holds
//! its SHA-256, the token by id (never the token), the CSRF token and the expiry.
//!
//! A session lasts [`SESSION_TTL`]; at most [`MAX_SESSIONS`] are kept (at each sign-in the
//! expired ones go, then those closest to expiry). The token behind a session is read with it on
//! every page, so revoking the token ends the session at once, on every replica.

use super::Service;
use super::error::{ServiceError, ServiceResult};
use super::tokens::Caller;
use crate::auth::{Role, token_hash};
use crate::store::NewUiSession;
use std::sync::Arc;
use std::time::Duration;

/// How long a dashboard session lasts after sign-in.
pub const SESSION_TTL: Duration = Duration::from_secs(8 * 3600);
/// Sessions kept at once.
pub const MAX_SESSIONS: i64 = 10_000;

/// A signed-in session: the caller (a `qa` or `admin` token, not revoked) and its CSRF token.
pub struct SignedIn {
    pub caller: Arc<Caller>,
    pub csrf: String,
}

fn random_hex() -> ServiceResult<String> {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes).map_err(|e| ServiceError::internal("the OS random source", e))?;
    Ok(crate::hex::encode(&bytes))
}

impl Service {
    /// Opens a session for `caller`: its id (for the cookie) and its CSRF token.
    pub async fn open_dashboard_session(&self, caller: &Caller) -> ServiceResult<(String, String)> {
        let id = random_hex()?;
        let csrf = random_hex()?;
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
                    token_id: caller.token_id,
                    csrf: csrf.clone(),
                    expires_at: crate::store::rfc3339(expires),
                },
                &crate::store::rfc3339(now),
                MAX_SESSIONS,
            )
            .await?;
        Ok((id, csrf))
    }

    /// The signed-in caller of session `id`; `None` when there is no such session, it expired,
    /// or its token is revoked or may not sign in.
    pub async fn dashboard_session(&self, id: &str) -> ServiceResult<Option<SignedIn>> {
        let now = crate::store::rfc3339(jiff::Timestamp::now());
        let Some(session) = self.repo.ui_session(&token_hash(id), &now).await? else {
            return Ok(None);
        };
        let t = session.token;
        if t.revoked_at.is_some() || !matches!(t.role, Role::Qa | Role::Admin) {
            return Ok(None);
        }
        Ok(Some(SignedIn {
            caller: Arc::new(Caller {
                token_id: t.id,
                name: t.name,
                role: t.role,
                serial_prefix: t.serial_prefix,
            }),
            csrf: session.csrf,
        }))
    }

    /// Ends session `id` (sign-out).
    pub async fn close_dashboard_session(&self, id: &str) -> ServiceResult<()> {
        Ok(self.repo.delete_ui_session(&token_hash(id)).await?)
    }
}
