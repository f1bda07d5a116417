//! Devices: listing, one device, its audit trail, and its model (an admin's decision).

use super::error::{ServiceError, ServiceResult};
use super::values::{Label, Serial};
use super::{Caller, Service};
use crate::store::{AuditEvent, Device};

pub fn unknown(serial: &Serial) -> ServiceError {
    ServiceError::NotFound(format!(
        "no device with serial number {:?}",
        serial.as_str()
    ))
}

impl Service {
    pub async fn devices(&self) -> ServiceResult<Vec<Device>> {
        Ok(self.repo.list_devices().await?)
    }

    pub async fn device(&self, serial: &Serial) -> ServiceResult<Device> {
        self.repo
            .device(serial.as_str())
            .await?
            .ok_or_else(|| unknown(serial))
    }

    /// The device's audit trail, oldest first.
    pub async fn audit(&self, serial: &Serial) -> ServiceResult<Vec<AuditEvent>> {
        self.device(serial).await?;
        Ok(self.repo.audit(serial.as_str()).await?)
    }

    /// Sets (or changes) the device's model, creating the device if it is new; audited.
    pub async fn set_model(
        &self,
        caller: &Caller,
        serial: &Serial,
        model: &Label,
    ) -> ServiceResult<Device> {
        self.require_registered(caller, model.as_str(), super::models::Naming::ModelChange)
            .await?;
        Ok(self
            .repo
            .set_model(serial.as_str(), model.as_str(), &caller.name)
            .await?)
    }
}
