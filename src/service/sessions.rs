//! Sessions: a device's sessions, one session's metadata and step table, its raw bytes.

use super::Service;
use super::error::{ServiceError, ServiceResult};
use super::values::Serial;
use crate::store::SessionMeta;
use crate::store::codec::ClientCoding;
use bytes::Bytes;

pub fn no_session(id: i64) -> ServiceError {
    ServiceError::NotFound(format!("no session with id {id}"))
}

/// A session's bytes as uploaded.
pub struct RawBytes {
    /// `text/csv` or `application/json`.
    pub content_type: String,
    pub bytes: Bytes,
    /// The coding of the bytes when they are the client's own gzip or zstd of the session as
    /// sent; `None`: they are the session itself.
    pub coding: Option<ClientCoding>,
}

impl Service {
    pub async fn sessions(&self, serial: &Serial) -> ServiceResult<Vec<SessionMeta>> {
        self.device(serial).await?;
        Ok(self.repo.list_sessions(serial.as_str()).await?)
    }

    pub async fn session(&self, id: i64) -> ServiceResult<SessionMeta> {
        self.repo.session(id).await?.ok_or_else(|| no_session(id))
    }

    /// The session's bytes as uploaded: a client's gzip or zstd as it was sent when `accepted`
    /// takes its coding, else the exact bytes, decompressed from their stored form on the fit
    /// pool.
    pub async fn raw_session(
        &self,
        id: i64,
        accepted: impl Fn(ClientCoding) -> bool,
    ) -> ServiceResult<RawBytes> {
        let raw = self
            .repo
            .raw_session(id)
            .await?
            .ok_or_else(|| no_session(id))?;
        if let Some((coding, sent)) = raw.stored.client_encoded()
            && accepted(coding)
        {
            return Ok(RawBytes {
                content_type: raw.content_type.clone(),
                bytes: Bytes::copy_from_slice(sent),
                coding: Some(coding),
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
            coding: None,
        })
    }
}
