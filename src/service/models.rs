//! The registry of device models: a device is judged by the acceptance limits of its model, so
//! a model name must mean a model an admin knows of. An upload or a device's model change may
//! name only a registered model: an unregistered one is refused, naming the closest registered
//! names (`MG300` finds `MG-300`), so that a typo or a look-alike cannot create a model without
//! limits and escape the limits of the real one. An admin registers a model with limits (the
//! limits' PUT) or without ([`Service::register_model`]); a site may let uploads register new
//! models ([`Service::with_auto_register_models`]), and even then a look-alike of a registered
//! model is refused.

use super::error::{ServiceError, ServiceResult};
use super::values::{Label, clash_with, closest, normalise_label, quoted_list};
use super::{Caller, Service};
use crate::store::ModelRecord;

/// What names a model for a device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Naming {
    /// An upload's `model`, for a device that has none.
    Upload,
    /// An admin's change of a device's model.
    ModelChange,
}

/// A model and whether the call registered it.
pub struct Registration {
    pub record: ModelRecord,
    /// Registered by this call (else it was registered before, and nothing changed).
    pub created: bool,
}

impl Service {
    /// Lets an upload naming an unregistered model register it (`serve
    /// --auto-register-models`); off by default. Look-alikes of registered models are refused
    /// all the same.
    pub fn with_auto_register_models(mut self, on: bool) -> Self {
        self.auto_register_models = on;
        self
    }

    /// Every registered model, by name, with whether it has limits.
    pub async fn models(&self) -> ServiceResult<Vec<ModelRecord>> {
        Ok(self.repo.models().await?)
    }

    /// Registers `model` for an admin, without limits (a model with limits is registered by
    /// setting them). Idempotent: a registered model is left as it is. A look-alike of a
    /// registered model is refused, naming it.
    pub async fn register_model(
        &self,
        caller: &Caller,
        model: &Label,
    ) -> ServiceResult<Registration> {
        let clash = clash_with(model.as_str());
        let (record, created) = self
            .repo
            .register_model(model.as_str(), &caller.name, &clash)
            .await?;
        if created {
            tracing::info!(actor = %caller.name, model = %record.name, "model registered");
        }
        Ok(Registration { record, created })
    }

    /// The registered models and token names, stored before the label rule, that it refuses:
    /// `(what, name, which rule)`. They keep working (reads never re-check stored rows), but
    /// cannot be typed anew; the server warns of each at start-up, for an operator to replace.
    /// Stations, operators and revisions, one per session, are not scanned.
    pub async fn stored_names_breaking_the_rule(
        &self,
    ) -> ServiceResult<Vec<(&'static str, String, String)>> {
        let models = self
            .repo
            .models()
            .await?
            .into_iter()
            .map(|m| ("model", m.name));
        let tokens = self
            .repo
            .list_tokens()
            .await?
            .into_iter()
            .map(|t| ("token", t.name));
        Ok(models
            .chain(tokens)
            .filter_map(|(what, name)| match normalise_label(what, &name) {
                Ok(normal) if normal == name => None,
                Ok(_) => Some((what, name, "not in Unicode NFC".to_string())),
                Err(why) => Some((what, name, why)),
            })
            .collect())
    }

    /// Checks that `model` is registered before a device is given it (an upload's model for a
    /// new device, an admin's model change). An unregistered model is refused naming the
    /// closest registered ones, unless `by` is an upload and this server registers models
    /// automatically (an admin registers a model explicitly).
    pub(crate) async fn require_registered(
        &self,
        caller: &Caller,
        model: &str,
        by: Naming,
    ) -> ServiceResult<()> {
        if self.repo.model(model).await?.is_some() {
            return Ok(());
        }
        if self.auto_register_models && by == Naming::Upload {
            let clash = clash_with(model);
            let (_, created) = self
                .repo
                .register_model(model, &caller.name, &clash)
                .await?;
            if created {
                tracing::info!(actor = %caller.name, model, "model registered by an upload \
                    (--auto-register-models)");
            }
            return Ok(());
        }
        let known = self.repo.models().await?;
        let near = closest(model, known.iter().map(|m| m.name.as_str()));
        Err(ServiceError::UnregisteredModel(format!(
            "model {model:?} is not registered; the closest registered models: {}. An admin \
             registers a model with PUT /api/v1/models/{{model}} (or with its limits, PUT \
             /api/v1/models/{{model}}/limits); GET /api/v1/models lists them",
            quoted_list(&near)
        )))
    }
}
