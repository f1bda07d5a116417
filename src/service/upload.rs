//! Upload: hash the bytes, answer a repeat with the first result, judge by the device's model,
//! read and fit on the fit pool, keep the raw bytes, store session and version in one
//! transaction, settle a race with a concurrent twin, and publish the new active set.

use super::error::{ServiceError, ServiceResult};
use super::fit::{JobBounds, ingest_and_fit, keep_raw};
use super::inflight::Reservation;
use super::models::Naming;
use super::values::{FitParams, IdempotencyKey, Label, Serial};
use super::{Caller, Service};
use crate::ingest::SessionFormat;
use crate::store::{CallerKey, NewUpload, PriorUpload, StoreError, UploadOutcome};
use bytes::Bytes;
use sha2::{Digest, Sha256};
use std::sync::Arc;

/// The labels of an upload (session metadata and the device's model and revision).
#[derive(Clone, Debug, Default)]
pub struct UploadLabels {
    pub station: Option<Label>,
    pub operator: Option<Label>,
    /// The model of a device that has none yet; a device with a model is judged by its own.
    pub model: Option<Label>,
    pub revision: Option<Label>,
}

/// One upload, parsed.
pub struct Upload {
    pub serial: Serial,
    pub labels: UploadLabels,
    pub params: FitParams,
    pub format: SessionFormat,
    /// The body exactly as sent (a client's gzip included).
    pub body: Bytes,
    /// The body's bytes in the budget of bodies in flight: held until the job has ended.
    pub reservation: Arc<Reservation>,
    pub idempotency_key: Option<IdempotencyKey>,
}

/// What an upload did.
pub enum Uploaded {
    /// A new session and version.
    Created(UploadOutcome),
    /// These bytes, or this caller's key with these bytes, were seen before: the first result.
    Repeated(UploadOutcome),
}

/// The media type a session of `format` is stored and served with.
pub fn media_type(format: SessionFormat) -> &'static str {
    match format {
        SessionFormat::Csv => "text/csv",
        SessionFormat::Json => "application/json",
    }
}

/// The format of a session stored with `media_type`.
pub fn stored_format(media_type: &str) -> SessionFormat {
    if media_type == "application/json" {
        SessionFormat::Json
    } else {
        SessionFormat::Csv
    }
}

impl Service {
    pub async fn upload(&self, caller: &Caller, upload: Upload) -> ServiceResult<Uploaded> {
        let Upload {
            serial,
            labels,
            params,
            format,
            body,
            reservation,
            idempotency_key: key,
        } = upload;
        if body.is_empty() {
            return Err(ServiceError::InvalidSession(
                "the body is empty: send the session's CSV or JSON".into(),
            ));
        }
        // Hashing a body of up to the size limit takes milliseconds: not on a runtime worker.
        let hashed = body.clone();
        let sha256 =
            tokio::task::spawn_blocking(move || crate::hex::encode(&Sha256::digest(&hashed)))
                .await
                .map_err(|e| ServiceError::internal("the hashing task", e))?;
        let caller_key = key.as_ref().map(|key| CallerKey {
            token_id: caller.token_id,
            key: key.as_str(),
        });
        if let Some(prior) = self
            .repo
            .find_upload(serial.as_str(), &sha256, caller_key)
            .await?
        {
            let answer = repeated(prior, &sha256, key.as_ref())?;
            self.announce_active(serial.as_str()).await?;
            return Ok(answer);
        }
        let size_bytes = body.len() as i64;
        // The device's own model judges it; the upload's `model` only names the model of a
        // device that has none yet.
        let device_model = self
            .repo
            .device(serial.as_str())
            .await?
            .and_then(|d| d.model);
        let request_model = labels.model.map(Label::into_string);
        let judged_model = match (device_model, request_model) {
            (Some(device), Some(request)) if device != request => {
                return Err(StoreError::ModelConflict {
                    serial: serial.as_str().to_string(),
                    device: Some(device),
                    request: Some(request),
                }
                .into());
            }
            (Some(device), _) => Some(device),
            (None, Some(request)) => {
                // The model a new device gets, and that judges it: a registered one only.
                self.require_registered(caller, &request, Naming::Upload)
                    .await?;
                Some(request)
            }
            (None, None) => None,
        };
        let limits = self.limits_of(judged_model.as_deref()).await?;
        // The body moves into the job, the one holder left once hashed: `keep_raw` can then
        // take a client's gzip as it is, without a copy, and a plain body is freed before the
        // insert.
        let inflated_limit = self.inflated_limit;
        let (fitted, raw) = self
            .fit_pool
            .run(move |budget| {
                let _held = reservation;
                let bounds = JobBounds {
                    budget,
                    inflated_limit,
                };
                let fitted = ingest_and_fit(&body, format, &params, limits.as_ref(), bounds)?;
                let raw = keep_raw(body, budget)?;
                Ok((fitted, raw))
            })
            .await?;
        let upload = NewUpload {
            serial: serial.as_str().to_string(),
            model: judged_model,
            revision: labels.revision.map(Label::into_string),
            station: labels.station.map(Label::into_string),
            operator: labels.operator.map(Label::into_string),
            actor: caller.name.clone(),
            content_type: media_type(format).to_string(),
            raw,
            sha256: sha256.clone(),
            size_bytes,
            row_count: fitted.rows as i64,
            steps_json: fitted.steps_json,
            settings_json: fitted.settings_json,
            idempotency_key: key.as_ref().map(|k| k.as_str().to_string()),
            uploaded_by: Some(caller.token_id),
            fit: fitted.fit,
        };
        let ticket = self.cache.ticket();
        match self.repo.insert_upload(upload).await {
            Ok(outcome) => {
                self.published(&outcome, ticket);
                Ok(Uploaded::Created(outcome))
            }
            Err(StoreError::Conflict(message)) => {
                // A concurrent upload of the same bytes or key won the race: answer as if it
                // had come first.
                match self
                    .repo
                    .find_upload(serial.as_str(), &sha256, caller_key)
                    .await?
                {
                    Some(prior) => {
                        let answer = repeated(prior, &sha256, key.as_ref())?;
                        self.announce_active(serial.as_str()).await?;
                        Ok(answer)
                    }
                    None => Err(StoreError::Conflict(message).into()),
                }
            }
            Err(e) => Err(e.into()),
        }
    }

    /// Before a repeated upload is answered with the earlier one's result (which may have been
    /// written through another replica whose change this one has not heard yet): the device's
    /// active generation now is announced, so no fetch here is answered an older set after the
    /// answer, as after the first upload's 201.
    async fn announce_active(&self, serial: &str) -> ServiceResult<()> {
        if let Some(active) = self.repo.active_version(serial).await? {
            self.cache.announce(serial, active.generation);
        }
        Ok(())
    }

    /// Publishes the version a write made active. A rejected version was not made active: the
    /// device keeps what it had, and so does the cache.
    pub(super) fn published(&self, outcome: &UploadOutcome, ticket: super::cache::Ticket) {
        if outcome.version.active {
            self.publish(
                &crate::store::ActiveVersion {
                    version: outcome.version.clone(),
                    generation: outcome.generation,
                },
                ticket,
            );
        }
    }
}

/// The answer to an upload that repeats an earlier one: its result, unless the caller's
/// idempotency key came with other bytes than the first time (nothing written).
fn repeated(
    prior: PriorUpload,
    sha256: &str,
    key: Option<&IdempotencyKey>,
) -> ServiceResult<Uploaded> {
    if prior.by_key && prior.sha256 != sha256 {
        return Err(ServiceError::IdempotencyKeyReused(format!(
            "Idempotency-Key {:?} was used by this token for session {} of this device with \
             another body (SHA-256 {}; this body's is {sha256}); nothing was stored. Use a new \
             key for a new session",
            key.map(IdempotencyKey::as_str).unwrap_or_default(),
            prior.outcome.session_id,
            prior.sha256
        )));
    }
    Ok(Uploaded::Repeated(prior.outcome))
}
