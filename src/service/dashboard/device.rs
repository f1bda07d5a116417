//! The device page: its versions, sessions and audit trail.

use super::no_device;
use crate::service::Service;
use crate::service::error::ServiceError;
use crate::store::{AuditEvent, Device, SessionMeta, Version};

pub struct DeviceView {
    pub device: Device,
    /// Oldest first.
    pub versions: Vec<Version>,
    pub sessions: Vec<SessionMeta>,
    pub audit: Vec<AuditEvent>,
}

pub async fn device(service: &Service, serial: &str) -> Result<DeviceView, ServiceError> {
    let repo = service.repository().as_ref();
    let device = repo
        .device(serial)
        .await?
        .ok_or_else(|| no_device(serial))?;
    Ok(DeviceView {
        versions: repo.versions(serial).await?,
        sessions: repo.list_sessions(serial).await?,
        audit: repo.audit(serial).await?,
        device,
    })
}
