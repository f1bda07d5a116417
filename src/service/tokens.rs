//! API tokens: creating, listing and revoking them (the CLI and the tests), and looking up the
//! caller behind a bearer token (every protected request), cached for [`TOKEN_CACHE_TTL`]: a
//! token revoked by another process (the CLI) stops working within that time, and on PostgreSQL
//! as soon as the change feed tells ([`crate::store::changes`]). While the database cannot be
//! reached, a lookup made earlier stands (nothing can be revoked without the database).

use super::Service;
use super::error::{ServiceError, ServiceResult};
use crate::auth::{Role, SerialScope, check_name, generate_token, token_digest, token_hash};
use crate::store::{NewToken, Repository, StoreError, TokenRecord};
use std::collections::HashMap;
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

/// How long a token lookup is trusted (and so the longest a revoked token keeps working).
pub const TOKEN_CACHE_TTL: Duration = Duration::from_secs(2);

/// Cached lookups beyond this many are dropped all at once (bounds memory under a flood of
/// made-up tokens).
const TOKEN_CACHE_MAX: usize = 10_000;

/// Who is calling: the token's id, name (the audit actor), role and serial prefix.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Caller {
    pub token_id: i64,
    pub name: String,
    pub role: Role,
    pub serial_prefix: Option<String>,
}

/// When a token was looked up, and who holds it (`None`: no such token, or revoked).
type Lookup = (Instant, Option<Arc<Caller>>);

/// Token digest -> the last lookup.
pub struct TokenCache {
    ttl: Duration,
    map: RwLock<HashMap<[u8; 32], Lookup>>,
}

impl TokenCache {
    pub fn new(ttl: Duration) -> Self {
        TokenCache {
            ttl,
            map: RwLock::default(),
        }
    }

    /// Forgets every lookup: a token was revoked or changed, by any process
    /// ([`crate::store::changes`]).
    pub fn clear(&self) {
        if let Ok(mut map) = self.map.write() {
            map.clear();
        }
    }

    /// The caller holding `token`, from the cache or the repository.
    async fn lookup(
        &self,
        repo: &dyn Repository,
        token: &str,
    ) -> ServiceResult<Option<Arc<Caller>>> {
        let digest = token_digest(token);
        let cached = self
            .map
            .read()
            .ok()
            .and_then(|map| map.get(&digest).cloned());
        if let Some((at, caller)) = &cached
            && at.elapsed() < self.ttl
        {
            return Ok(caller.clone());
        }
        let record = match repo.token_by_hash(&crate::hex::encode(&digest)).await {
            Ok(record) => record,
            // The database away: no token can be revoked meanwhile either, so the last answer
            // stands for another lifetime (the next lookups do not wait for the database
            // again), and devices go on fetching cached sets through an outage.
            Err(StoreError::Unreachable(_) | StoreError::Busy(_)) if cached.is_some() => {
                let caller = cached.and_then(|(_, caller)| caller);
                if let Ok(mut map) = self.map.write() {
                    map.insert(digest, (Instant::now(), caller.clone()));
                }
                return Ok(caller);
            }
            Err(e) => return Err(e.into()),
        };
        let caller = record.filter(|t| t.revoked_at.is_none()).map(|t| {
            Arc::new(Caller {
                token_id: t.id,
                name: t.name,
                role: t.role,
                serial_prefix: t.serial_prefix,
            })
        });
        if let Ok(mut map) = self.map.write() {
            if map.len() >= TOKEN_CACHE_MAX {
                map.clear();
            }
            map.insert(digest, (Instant::now(), caller.clone()));
        }
        Ok(caller)
    }
}

impl Service {
    /// The caller holding the bearer token `token` (`None`: unknown or revoked).
    pub async fn authenticate(&self, token: &str) -> ServiceResult<Option<Arc<Caller>>> {
        self.tokens.lookup(self.repo.as_ref(), token).await
    }

    /// Creates a token for an admin (the API's `POST /tokens`); the text is shown only now.
    pub async fn create_token(
        &self,
        caller: &Caller,
        request: TokenRequest,
    ) -> ServiceResult<(String, TokenRecord)> {
        let created = self.tokens().create(request).await?;
        tracing::info!(actor = %caller.name, token = %created.1.name, role = %created.1.role,
            "token created");
        Ok(created)
    }

    pub async fn list_tokens(&self) -> ServiceResult<Vec<TokenRecord>> {
        self.tokens().list().await
    }

    /// Revokes the token named `name` for an admin. This process stops accepting it at once
    /// (its lookups are forgotten); other replicas within [`TOKEN_CACHE_TTL`], or at once
    /// through the change feed on PostgreSQL.
    ///
    /// An admin cannot revoke the token it is using: a slip that would lock the last admin out
    /// (the CLI, run where the database is, still can).
    pub async fn revoke_token(&self, caller: &Caller, name: &str) -> ServiceResult<TokenRecord> {
        if caller.name == name {
            return Err(ServiceError::Store(StoreError::Conflict(format!(
                "{name:?} is the token this request is signed with; revoke it with another \
                 admin token, or with `gyrocal token revoke`"
            ))));
        }
        let record = self.tokens().revoke(name).await?;
        self.tokens.clear();
        tracing::info!(actor = %caller.name, token = %record.name, "token revoked");
        Ok(record)
    }
}

/// A token to create: its role, its name (the audit actor) and, for a device token, the serial
/// numbers it may read.
#[derive(Clone, Debug)]
pub struct TokenRequest {
    pub role: Role,
    pub name: String,
    /// `Some`: a device token restricted to this prefix (checked, never empty); `None`: no
    /// restriction.
    pub serial_prefix: Option<String>,
}

impl TokenRequest {
    pub fn new(role: Role, name: &str, serial_prefix: Option<&str>) -> Self {
        TokenRequest {
            role,
            name: name.to_string(),
            serial_prefix: serial_prefix.map(str::to_string),
        }
    }
}

/// Token administration (the CLI's `gyrocal token`, the API's `/tokens` through [`Service`],
/// the tests), over any repository.
pub struct Tokens<'r> {
    repo: &'r dyn Repository,
}

impl<'r> Tokens<'r> {
    pub fn new(repo: &'r dyn Repository) -> Self {
        Tokens { repo }
    }

    /// Creates a token and returns its text (shown once; only its SHA-256 is stored).
    pub async fn create(&self, request: TokenRequest) -> ServiceResult<(String, TokenRecord)> {
        let TokenRequest {
            role,
            name,
            serial_prefix,
        } = request;
        let name = check_name(&name).map_err(ServiceError::Invalid)?;
        if serial_prefix.is_some() && role != Role::Device {
            return Err(ServiceError::Invalid(
                "a serial prefix (--serial-prefix, serial_prefix) applies to device tokens only"
                    .into(),
            ));
        }
        let scope = match serial_prefix.as_deref() {
            Some(prefix) => SerialScope::prefix(prefix).map_err(ServiceError::Invalid)?,
            None => SerialScope::Any,
        };
        let token = generate_token()
            .map_err(|e| ServiceError::internal("no random numbers from the OS", e))?;
        let clash = super::values::clash_with(&name);
        let record = self
            .repo
            .insert_token(
                NewToken {
                    name: name.clone(),
                    role,
                    serial_prefix: scope.stored().map(str::to_string),
                    token_sha256: token_hash(&token),
                },
                &clash,
            )
            .await?;
        Ok((token, record))
    }

    /// [`Tokens::create`] of a role, a name and an optional serial prefix.
    pub async fn create_for(
        &self,
        role: Role,
        name: &str,
        serial_prefix: Option<&str>,
    ) -> ServiceResult<(String, TokenRecord)> {
        self.create(TokenRequest::new(role, name, serial_prefix))
            .await
    }

    pub async fn list(&self) -> ServiceResult<Vec<TokenRecord>> {
        Ok(self.repo.list_tokens().await?)
    }

    /// Revokes the token named `name` (a running server stops accepting it within
    /// [`TOKEN_CACHE_TTL`]); `NotFound` when there is none. The name as given first, then its
    /// NFC form: a token named before names were normalised keeps the name it was stored with.
    pub async fn revoke(&self, name: &str) -> ServiceResult<TokenRecord> {
        if let Some(record) = self.repo.revoke_token(name).await? {
            return Ok(record);
        }
        let normalised = check_name(name).ok().filter(|n| n != name);
        match normalised {
            Some(n) => self.repo.revoke_token(&n).await?,
            None => None,
        }
        .ok_or_else(|| ServiceError::NotFound(format!("no token named {name:?}")))
    }
}
