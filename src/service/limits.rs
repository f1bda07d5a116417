//! Acceptance limits per device model: set by admins, read by QA, and applied to every upload
//! and refit of a device of that model.

use super::Service;
use super::error::{ServiceError, ServiceResult};
use super::values::Label;
use crate::calib::acceptance::Limits;
use crate::store::{ModelLimits, StoreError, now_rfc3339};

/// The most changes of a model's limits one request returns (newest first).
pub const LIMITS_CHANGES_SHOWN: i64 = 1000;

/// A model's limits with who set them when.
pub struct StoredLimits {
    pub record: ModelLimits,
    pub limits: Limits,
}

fn parse(stored: &ModelLimits) -> ServiceResult<Limits> {
    serde_json::from_str(&stored.limits_json).map_err(|e| {
        StoreError::Corrupt {
            table: "model_limits",
            column: "limits_json",
            key: format!("model {:?}", stored.model),
            reason: format!("not a set of limits: {e}"),
        }
        .into()
    })
}

impl Service {
    /// The limits of a model, if any are set (what judges an upload or refit).
    pub(crate) async fn limits_of(&self, model: Option<&str>) -> ServiceResult<Option<Limits>> {
        let Some(model) = model else { return Ok(None) };
        match self.repo.limits(model).await? {
            Some(stored) => Ok(Some(parse(&stored)?)),
            None => Ok(None),
        }
    }

    pub async fn limits(&self, model: &Label) -> ServiceResult<StoredLimits> {
        let record = self.repo.limits(model.as_str()).await?.ok_or_else(|| {
            ServiceError::NotFound(format!(
                "no limits are set for model {:?}; every successful fit passes",
                model.as_str()
            ))
        })?;
        let limits = parse(&record)?;
        Ok(StoredLimits { record, limits })
    }

    /// The changes of a model's limits, newest first (the first is the one in force), at most
    /// [`LIMITS_CHANGES_SHOWN`]; empty if none were ever set.
    pub async fn limits_history(&self, model: &Label) -> ServiceResult<Vec<StoredLimits>> {
        let changes = self
            .repo
            .limits_changes(model.as_str(), LIMITS_CHANGES_SHOWN)
            .await?;
        changes
            .into_iter()
            .map(|record| {
                let limits = parse(&record)?;
                Ok(StoredLimits { record, limits })
            })
            .collect()
    }

    /// Sets (replaces) a model's limits; later uploads and refits are judged by them. A model
    /// not registered yet is registered with them, unless it looks like a registered one.
    pub async fn set_limits(
        &self,
        model: Label,
        limits: Limits,
        actor: &str,
    ) -> ServiceResult<StoredLimits> {
        limits.validate().map_err(ServiceError::Invalid)?;
        let record = ModelLimits {
            model: model.into_string(),
            limits_json: serde_json::to_string(&limits)
                .map_err(|e| ServiceError::internal("the limits", e))?,
            updated_at: now_rfc3339(),
            updated_by: actor.to_string(),
        };
        let name = record.model.clone();
        let clash = super::values::clash_with(&name);
        if self.repo.set_limits(record.clone(), &clash).await? {
            tracing::info!(actor, model = %record.model, "model registered with its limits");
        }
        Ok(StoredLimits { record, limits })
    }
}
