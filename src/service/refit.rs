//! Refit: fit a stored session again with other options, judged by the device's model now; a
//! new version, published if it passed.

use super::error::{ServiceError, ServiceResult};
use super::fit::{JobBounds, ingest_and_fit};
use super::inflight::Reservation;
use super::sessions::no_session;
use super::upload::stored_format;
use super::values::FitParams;
use super::{Caller, Service};
use crate::store::{StoreError, UploadOutcome};

impl Service {
    pub async fn refit(
        &self,
        caller: &Caller,
        session_id: i64,
        params: FitParams,
    ) -> ServiceResult<UploadOutcome> {
        let raw = self
            .repo
            .raw_session(session_id)
            .await?
            .ok_or_else(|| no_session(session_id))?;
        let format = stored_format(&raw.content_type);
        let judged_model = self.repo.device(&raw.serial).await?.and_then(|d| d.model);
        let limits = self.limits_of(judged_model.as_deref()).await?;
        // Stored bytes are gzip; the readers decompress gzip themselves. The stored session
        // was readable when it was uploaded: if it is not now, the options (a larger
        // `min_samples`) or a lower inflated-size limit are why, and the session cannot be
        // fitted with them.
        let mut reservation = Reservation::default();
        self.inflight
            .reserve(&mut reservation, raw.stored.bytes().len() as u64)
            .await?;
        let inflated_limit = self.inflated_limit;
        let fitted = self
            .fit_pool
            .run(move |budget| {
                let _reservation = reservation;
                let bounds = JobBounds {
                    budget,
                    inflated_limit,
                };
                let readable = raw.readable(inflated_limit).map_err(|e| match e {
                    e @ StoreError::RawTooLarge { .. } => ServiceError::Unfittable(e.to_string()),
                    e => e.into(),
                })?;
                ingest_and_fit(&readable, format, &params, limits.as_ref(), bounds).map_err(|e| {
                    match e {
                        ServiceError::InvalidSession(message)
                        | ServiceError::SessionTooLarge(message) => {
                            ServiceError::Unfittable(message)
                        }
                        other => other,
                    }
                })
            })
            .await?;
        let ticket = self.cache.ticket();
        let outcome = self
            .repo
            .insert_refit(
                session_id,
                &caller.name,
                judged_model.as_deref(),
                fitted.fit,
            )
            .await?
            .ok_or_else(|| no_session(session_id))?;
        self.published(&outcome, ticket);
        Ok(outcome)
    }
}
