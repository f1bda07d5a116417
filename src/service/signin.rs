//! Dashboard sign-in sessions, kept in the database so that every replica knows every
//! signed-in browser: opening one for a caller, finding the caller behind a session id, ending
//! one. The session id (random, 256 bits) lives only in the browser's cookie; the database holds
//! its SHA-256, the token by id (never the token), the CSRF token and the expiry.
//!
//! A session lasts [`SESSION_TTL`]. At most [`MAX_SESSIONS_PER_TOKEN`] are kept per token: a
//! sign-in evicts its own token's session closest to expiry, never another token's, so that one
//! token cannot sign another out. At most [`MAX_SESSIONS`] are kept in all: past it a sign-in is
//! refused (503), not made room for. Sign-in attempts are rate-limited per client address
//! ([`SIGNIN_PER_ADDRESS`], every attempt, a wrong token too) and per token
//! ([`SIGNIN_PER_TOKEN`]), in bounded memory on each replica ([`super::rate_limit`]); a refused
//! one is 429 with `Retry-After`. The token behind a session is read with it on every page, so
//! revoking the token ends the session at once, on every replica.

use super::Service;
use super::error::{ServiceError, ServiceResult};
use super::rate_limit::{Limiter, RateLimit};
use super::tokens::Caller;
use crate::auth::{Role, token_hash};
use crate::store::NewUiSession;
use std::net::IpAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How long a dashboard session lasts after sign-in.
pub const SESSION_TTL: Duration = Duration::from_secs(8 * 3600);
/// Sessions kept at once, in all.
pub const MAX_SESSIONS: i64 = 10_000;
/// Sessions kept at once per token (a person's browsers and devices).
pub const MAX_SESSIONS_PER_TOKEN: i64 = 16;
/// Sign-in attempts per client address (an IPv4 address, or an IPv6 /64): 30 at once, then one
/// every 2 s; 10,000 addresses tracked. Behind a reverse proxy every client has the proxy's
/// address, so the proxy should limit per client itself (docs/operations.md).
pub const SIGNIN_PER_ADDRESS: RateLimit = RateLimit {
    burst: 30,
    interval: Duration::from_secs(2),
    max_keys: 10_000,
};
/// Sign-ins per token: 10 at once, then one every 6 s; 10,000 tokens tracked.
pub const SIGNIN_PER_TOKEN: RateLimit = RateLimit {
    burst: 10,
    interval: Duration::from_secs(6),
    max_keys: 10_000,
};
/// `Retry-After` of a sign-in refused because [`MAX_SESSIONS`] are kept.
pub const FULL_RETRY_AFTER_S: u64 = 60;

/// The sign-in rate limits of a server (`gyrocal serve --signin-*`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SignInRates {
    pub per_address: RateLimit,
    pub per_token: RateLimit,
}

impl Default for SignInRates {
    fn default() -> Self {
        SignInRates {
            per_address: SIGNIN_PER_ADDRESS,
            per_token: SIGNIN_PER_TOKEN,
        }
    }
}

/// The sign-in limiters of one server.
pub struct SignInLimits {
    per_address: Limiter<IpAddr>,
    per_token: Limiter<i64>,
}

impl SignInLimits {
    pub fn new(rates: &SignInRates) -> Self {
        SignInLimits {
            per_address: Limiter::new(rates.per_address),
            per_token: Limiter::new(rates.per_token),
        }
    }
}

impl Default for SignInLimits {
    fn default() -> Self {
        Self::new(&SignInRates::default())
    }
}

/// The key of a client address: an IPv6 client is counted by its /64, which one host can hop
/// around in.
fn address_key(addr: IpAddr) -> IpAddr {
    match addr {
        IpAddr::V4(_) => addr,
        IpAddr::V6(v6) => match v6.to_ipv4_mapped() {
            Some(v4) => IpAddr::V4(v4),
            None => {
                let mut segments = v6.segments();
                segments[4..].fill(0);
                IpAddr::V6(segments.into())
            }
        },
    }
}

/// What a sign-in attempt came to.
pub enum SignInOutcome {
    /// A session: its id (for the cookie) and the caller.
    Opened { id: String, caller: Arc<Caller> },
    /// No such token, or revoked.
    UnknownToken,
    /// A token whose role may not sign in.
    RoleRefused(Role),
    /// Too many attempts from this address, or with this token.
    Limited { per: LimitedBy, retry_after_s: u64 },
    /// [`MAX_SESSIONS`] are kept.
    Full,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LimitedBy {
    Address,
    Token,
}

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
    /// The service with these sign-in rate limits instead of the defaults.
    pub fn with_signin_rates(mut self, rates: &SignInRates) -> Self {
        self.signin_limits = SignInLimits::new(rates);
        self
    }

    /// A sign-in with `token` from `client` (the peer address; `None` when unknown, which is
    /// counted as one address): rate-limited, authenticated, a `qa` or `admin` token, then a
    /// session.
    pub async fn sign_in(
        &self,
        token: &str,
        client: Option<IpAddr>,
    ) -> ServiceResult<SignInOutcome> {
        let now = Instant::now();
        let address = address_key(client.unwrap_or(IpAddr::V4(std::net::Ipv4Addr::UNSPECIFIED)));
        if let Err(l) = self.signin_limits.per_address.check(&address, now) {
            return Ok(SignInOutcome::Limited {
                per: LimitedBy::Address,
                retry_after_s: l.retry_after_s(),
            });
        }
        let Some(caller) = self.authenticate(token).await? else {
            return Ok(SignInOutcome::UnknownToken);
        };
        if !matches!(caller.role, Role::Qa | Role::Admin) {
            return Ok(SignInOutcome::RoleRefused(caller.role));
        }
        if let Err(l) = self.signin_limits.per_token.check(&caller.token_id, now) {
            return Ok(SignInOutcome::Limited {
                per: LimitedBy::Token,
                retry_after_s: l.retry_after_s(),
            });
        }
        Ok(match self.open_dashboard_session(&caller).await? {
            Some((id, _csrf)) => SignInOutcome::Opened { id, caller },
            None => SignInOutcome::Full,
        })
    }

    /// Opens a session for `caller`: its id (for the cookie) and its CSRF token; `None` when
    /// [`MAX_SESSIONS`] are kept (nobody's session is evicted for it).
    pub async fn open_dashboard_session(
        &self,
        caller: &Caller,
    ) -> ServiceResult<Option<(String, String)>> {
        let id = random_hex()?;
        let csrf = random_hex()?;
        let now = jiff::Timestamp::now();
        let ttl = jiff::SignedDuration::try_from(SESSION_TTL)
            .map_err(|e| ServiceError::internal("the session lifetime", e))?;
        let expires = now
            .checked_add(ttl)
            .map_err(|e| ServiceError::internal("the session's expiry", e))?;
        let stored = self
            .repo
            .insert_ui_session(
                NewUiSession {
                    id_sha256: token_hash(&id),
                    token_id: caller.token_id,
                    csrf: csrf.clone(),
                    expires_at: crate::store::rfc3339(expires),
                },
                &crate::store::rfc3339(now),
                MAX_SESSIONS,
                MAX_SESSIONS_PER_TOKEN,
            )
            .await?;
        Ok(stored.then_some((id, csrf)))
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
