//! Sessions: a device's sessions, one session's metadata and step table, its raw bytes.

use super::Service;
use super::error::{ServiceError, ServiceResult};
use super::values::Serial;
use crate::store::SessionMeta;
use bytes::Bytes;

pub fn no_session(id: i64) -> ServiceError {
    ServiceError::NotFound(format!("no session with id {id}"))
}

/// A session's bytes as uploaded.
pub struct RawBytes {
    /// `text/csv` or `application/json`.
    pub content_type: String,
    pub bytes: Bytes,
    /// The bytes are the client's own gzip of the session (else they are the session itself).
    pub gzip: bool,
}

impl Service {
    pub async fn sessions(&self, serial: &Serial) -> ServiceResult<Vec<SessionMeta>> {
        self.device(serial).await?;
        Ok(self.repo.list_sessions(serial.as_str()).await?)
    }

    pub async fn session(&self, id: i64) -> ServiceResult<SessionMeta> {
        self.repo.session(id).await?.ok_or_else(|| no_session(id))
    }

    /// The session's bytes as uploaded: a client's gzip as it was sent, else the exact bytes,
    /// decompressed from their stored form on the fit pool.
    pub async fn raw_session(&self, id: i64) -> ServiceResult<RawBytes> {
        let raw = self
            .repo
            .raw_session(id)
            .await?
            .ok_or_else(|| no_session(id))?;
        if let Some(gzip) = raw.stored.client_gzip() {
            return Ok(RawBytes {
                content_type: raw.content_type,
                bytes: Bytes::copy_from_slice(gzip),
                gzip: true,
            });
        }
        let limit = self.inflated_limit;
        let content_type = raw.content_type.clone();
        let bytes = self
            .fit_pool
            .run(move |_budget| Ok(raw.original(limit)?))
            .await?;
        Ok(RawBytes {
            content_type,
            bytes: Bytes::from(bytes),
            gzip: false,
        })
    }
}
