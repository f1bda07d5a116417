//! The version, compare and certificate pages: a version's set judged on its own session (or on
//! another session of the device, the held-out figure), its limits and its verdict.

use super::{coefficient_set, no_device, no_version};
use crate::calib::acceptance::{self, Limits, Violation};
use crate::calib::axis::Axis;
use crate::calib::coefficients::CoefficientSet;
use crate::calib::metrics::{self, SessionMetrics};
use crate::calib::steps::Step;
use crate::service::Service;
use crate::service::error::ServiceError;
use crate::store::{Repository, SessionMeta, StoreError, Version};
use serde::Serialize;

/// One axis's error-against-rate curves: the steps exciting it, by rate.
#[derive(Clone, Debug, Default, Serialize)]
pub struct AxisCurves {
    pub rate_dps: Vec<f64>,
    pub raw_dps: Vec<f64>,
    pub stage1_dps: Vec<f64>,
    pub stage2_dps: Vec<f64>,
    /// Standard deviation of the step mean after stage 1: the noise band is `±noise_dps`.
    pub noise_dps: Vec<f64>,
    /// Stage-2 segment boundaries, deg/s of stage-1 output.
    pub boundaries_dps: Vec<f64>,
    /// Jumps of the corrected output at boundaries: where (deg/s) and how large (deg/s).
    pub jumps: Vec<(f64, f64)>,
}

/// A set judged on a session's steps.
pub struct Judged {
    pub session: SessionMeta,
    pub metrics: SessionMetrics,
    pub curves: [AxisCurves; 3],
}

pub struct VersionView {
    pub version: Version,
    /// The model whose limits judged it when it was fitted.
    pub model: Option<String>,
    pub set: CoefficientSet,
    pub limits: Option<Limits>,
    /// The limits it breaks now (empty: passes, or no limits).
    pub violations: Vec<Violation>,
    /// On its own session.
    pub own: Judged,
    /// Other sessions of the device (for the compare page's choice).
    pub other_sessions: Vec<SessionMeta>,
}

fn steps_of(session: &SessionMeta) -> Result<Vec<Step>, ServiceError> {
    serde_json::from_str(&session.steps_json).map_err(|e| {
        StoreError::Corrupt {
            table: "sessions",
            column: "steps_json",
            key: format!("id {}", session.id),
            reason: format!("not a step table: {e}"),
        }
        .into()
    })
}

/// The curves of `set` on `steps`, per axis, sorted by rate.
pub fn curves(set: &CoefficientSet, steps: &[Step], m: &SessionMetrics) -> [AxisCurves; 3] {
    let correction = set.correction();
    [Axis::X, Axis::Y, Axis::Z].map(|axis| {
        let mut rows: Vec<(f64, f64, f64, f64, f64)> = steps
            .iter()
            .zip(&m.steps)
            .filter(|(s, _)| s.axis == axis)
            .map(|(s, r)| {
                let noise = correction
                    .stage1_variance(axis, &s.mean_covariance())
                    .max(0.0)
                    .sqrt();
                (
                    r.rate_dps,
                    r.error_raw_dps,
                    r.error_stage1_dps,
                    r.error_stage2_dps,
                    noise,
                )
            })
            .collect();
        rows.sort_by(|a, b| a.0.total_cmp(&b.0));
        let fm = &set.metrics.axes[axis];
        AxisCurves {
            rate_dps: rows.iter().map(|r| r.0).collect(),
            raw_dps: rows.iter().map(|r| r.1).collect(),
            stage1_dps: rows.iter().map(|r| r.2).collect(),
            stage2_dps: rows.iter().map(|r| r.3).collect(),
            noise_dps: rows.iter().map(|r| r.4).collect(),
            boundaries_dps: set.segments[axis].iter().filter_map(|s| s.lo).collect(),
            jumps: fm.jumps.iter().map(|j| (j.at_dps, j.size_dps)).collect(),
        }
    })
}

async fn judged_on(
    repo: &dyn Repository,
    set: &CoefficientSet,
    serial: &str,
    session_id: i64,
) -> Result<Judged, ServiceError> {
    let session = repo
        .session(session_id)
        .await?
        .filter(|s| s.serial == serial)
        .ok_or_else(|| {
            ServiceError::NotFound(format!("device {serial:?} has no session {session_id}"))
        })?;
    let steps = steps_of(&session)?;
    let m = metrics::evaluate(&set.correction(), &steps);
    let curves = curves(set, &steps, &m);
    Ok(Judged {
        session,
        metrics: m,
        curves,
    })
}

pub async fn version(
    service: &Service,
    serial: &str,
    number: i64,
) -> Result<VersionView, ServiceError> {
    let repo = service.repository().as_ref();
    let device = repo
        .device(serial)
        .await?
        .ok_or_else(|| no_device(serial))?;
    let version = repo
        .version(serial, number)
        .await?
        .ok_or_else(|| no_version(serial, number))?;
    let set = coefficient_set(&version)?;
    // The model the version was judged by is in its history row.
    let model = repo
        .history_row(serial, number)
        .await?
        .and_then(|r| r.model)
        .or(device.model);
    let limits = service.limits_of(model.as_deref()).await?;
    let violations = limits
        .as_ref()
        .map(|l| acceptance::evaluate(&set, l))
        .unwrap_or_default();
    let own = judged_on(repo, &set, serial, version.session_id).await?;
    let other_sessions = repo
        .list_sessions(serial)
        .await?
        .into_iter()
        .filter(|s| s.id != version.session_id)
        .collect();
    Ok(VersionView {
        version,
        model,
        set,
        limits,
        violations,
        own,
        other_sessions,
    })
}

/// A version judged on another session of its device: the held-out figure (`gyrocal evaluate`).
pub struct CompareView {
    pub version: VersionView,
    pub held_out: Judged,
}

pub async fn compare(
    service: &Service,
    serial: &str,
    number: i64,
    session_id: i64,
) -> Result<CompareView, ServiceError> {
    let repo = service.repository().as_ref();
    let version = version(service, serial, number).await?;
    let held_out = judged_on(repo, &version.set, serial, session_id).await?;
    Ok(CompareView { version, held_out })
}
