//! The documents of coefficient-set versions, with their OpenAPI schemas: what the HTTP layer
//! sends and what the signed-body cache holds rendered. The coefficient set itself is the
//! engine's JSON as stored, written out unchanged ([`RawValue`]); [`CoefficientSetDoc`]
//! documents its shape.

use crate::store::{AxisRms, StoreError, Version};
use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;
use utoipa::ToSchema;

/// The status of a coefficient-set version. At most one version of a device is `active`: the
/// one the device gets. A `rejected` version failed its model's acceptance limits; it is kept
/// for QA and can never become active.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum VersionStatus {
    Active,
    Inactive,
    Rejected,
}

impl VersionStatus {
    pub fn of(active: bool, rejected: bool) -> Self {
        match (active, rejected) {
            (_, true) => Self::Rejected,
            (true, false) => Self::Active,
            (false, false) => Self::Inactive,
        }
    }
}

/// What the acceptance limits made of a version ([`crate::store::Verdict`]): `passed`,
/// `rejected`, or `not_judged` (its device had no model, so no limits judged it: "no model: not
/// judged", never a pass).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum VerdictDoc {
    Passed,
    Rejected,
    NotJudged,
}

impl From<crate::store::Verdict> for VerdictDoc {
    fn from(v: crate::store::Verdict) -> Self {
        match v {
            crate::store::Verdict::Passed => VerdictDoc::Passed,
            crate::store::Verdict::Rejected => VerdictDoc::Rejected,
            crate::store::Verdict::NotJudged => VerdictDoc::NotJudged,
        }
    }
}

/// RMS errors of one axis over the session's step means, deg/s, and the stage-2 reduction.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"rms_raw_dps": 2.91, "rms_stage1_dps": 0.21, "rms_stage2_dps": 0.1, "reduction_pct": 52.4}))]
pub struct AxisRmsDoc {
    pub rms_raw_dps: f64,
    pub rms_stage1_dps: f64,
    pub rms_stage2_dps: f64,
    /// `100 * (1 - rms_stage2 / rms_stage1)`.
    pub reduction_pct: f64,
}

impl From<AxisRms> for AxisRmsDoc {
    fn from(r: AxisRms) -> Self {
        AxisRmsDoc {
            rms_raw_dps: r.rms_raw_dps,
            rms_stage1_dps: r.rms_stage1_dps,
            rms_stage2_dps: r.rms_stage2_dps,
            reduction_pct: r.reduction_pct,
        }
    }
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, ToSchema)]
pub struct AxesRms {
    pub x: AxisRmsDoc,
    pub y: AxisRmsDoc,
    pub z: AxisRmsDoc,
}

impl From<[AxisRms; 3]> for AxesRms {
    fn from([x, y, z]: [AxisRms; 3]) -> Self {
        AxesRms {
            x: x.into(),
            y: y.into(),
            z: z.into(),
        }
    }
}

/// A coefficient-set version without the coefficients.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({
    "serial": "GYRO-0001", "version": 2, "session_id": 7, "created_at": "2026-12-12T15:17:16.123Z",
    "created_by": "alice", "status": "active", "algorithm_version": "gyrocal-2stage/4",
    "rms": {
        "x": {"rms_raw_dps": 2.91, "rms_stage1_dps": 0.21, "rms_stage2_dps": 0.1, "reduction_pct": 52.4},
        "y": {"rms_raw_dps": 2.5, "rms_stage1_dps": 0.2, "rms_stage2_dps": 0.1, "reduction_pct": 50.0},
        "z": {"rms_raw_dps": 2.7, "rms_stage1_dps": 0.22, "rms_stage2_dps": 0.11, "reduction_pct": 50.0}
    }
}))]
pub struct VersionSummary {
    pub serial: String,
    /// 1, 2, 3, ... per device, without gaps.
    pub version: i64,
    /// The session the version was fitted from.
    pub session_id: i64,
    pub created_at: String,
    pub created_by: String,
    pub status: VersionStatus,
    pub algorithm_version: String,
    pub rms: AxesRms,
    /// Why the acceptance limits rejected it (only on `rejected` versions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rejected_reasons: Option<Vec<String>>,
}

impl From<&Version> for VersionSummary {
    fn from(v: &Version) -> Self {
        VersionSummary {
            serial: v.serial.clone(),
            version: v.version,
            session_id: v.session_id,
            created_at: v.created_at.clone(),
            created_by: v.created_by.clone(),
            status: VersionStatus::of(v.active, v.rejected_reasons.is_some()),
            algorithm_version: v.algorithm_version.clone(),
            rms: v.rms.into(),
            rejected_reasons: v.rejected_reasons.clone(),
        }
    }
}

/// A version with its coefficient set: what a device fetches.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct VersionDoc {
    #[serde(flatten)]
    pub summary: VersionSummary,
    pub coefficients: CoefficientSetDoc,
}

/// The device fetch: a version with its coefficient set and the signature of its canonical bytes.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct SignedVersionDoc {
    #[serde(flatten)]
    pub version: VersionDoc,
    pub signature: SignatureDoc,
}

/// An Ed25519 signature over the canonical bytes of the set (docs/firmware-format.md: the binary
/// form without its trailing signature, rebuilt from `serial`, `version` and the coefficients).
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"algorithm": "ed25519", "canonical_form": "gyrocal-binary/1", "value": "9f3c...(128 hex digits)"}))]
pub struct SignatureDoc {
    /// `ed25519`.
    pub algorithm: String,
    /// The layout the canonical bytes follow: `gyrocal-binary/1`.
    pub canonical_form: String,
    /// The 64-byte signature, lowercase hex.
    pub value: String,
}

/// A version with its stored coefficient set, written out as stored ([`RawValue`]).
#[derive(Serialize)]
pub struct VersionBody<'a> {
    #[serde(flatten)]
    pub summary: VersionSummary,
    pub coefficients: &'a RawValue,
}

/// [`VersionBody`] with the signature of the set: the device fetch.
#[derive(Serialize)]
pub struct SignedVersionBody<'a> {
    #[serde(flatten)]
    pub version: VersionBody<'a>,
    pub signature: SignatureDoc,
}

/// The stored JSON text `json` of `what`, checked to be JSON; a stored record that is not is
/// [`StoreError::Corrupt`], never a silent default.
pub fn stored_json<'a>(
    table: &'static str,
    column: &'static str,
    key: impl FnOnce() -> String,
    json: &'a str,
) -> Result<&'a RawValue, StoreError> {
    serde_json::from_str(json).map_err(|e| StoreError::Corrupt {
        table,
        column,
        key: key(),
        reason: format!("not JSON: {e}"),
    })
}

impl<'a> VersionBody<'a> {
    pub fn of(v: &'a Version) -> Result<Self, StoreError> {
        Ok(VersionBody {
            summary: VersionSummary::from(v),
            coefficients: stored_json(
                "coefficient_sets",
                "coefficients_json",
                || format!("serial {:?} version {}", v.serial, v.version),
                &v.coefficients_json,
            )?,
        })
    }
}

/// One stage-2 segment: `out = v - (k*v + b)` for `lo <= v < hi`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct SegmentDoc {
    /// `null` for the first segment (open below).
    pub lo: Option<f64>,
    /// `null` for the last segment (open above).
    pub hi: Option<f64>,
    pub k: f64,
    pub b: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct SegmentsDoc {
    pub x: Vec<SegmentDoc>,
    pub y: Vec<SegmentDoc>,
    pub z: Vec<SegmentDoc>,
}

#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct RangeDoc {
    pub lo: f64,
    pub hi: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct RangesDoc {
    pub x: RangeDoc,
    pub y: RangeDoc,
    pub z: RangeDoc,
}

/// The engine's coefficient set (the one interchange format). `raw = bias + matrix * true`;
/// stage 1 is `v = inverse_matrix * (raw - bias)`; stage 2 subtracts the segment line of each
/// axis. `settings` are the fit options used; `metrics` the fit's figures per axis.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({
    "algorithm_version": "gyrocal-2stage/4",
    "bias": [0.5, -0.3, 0.2],
    "matrix": [[1.01, 0.002, -0.001], [0.001, 0.99, 0.003], [0.0, 0.002, 1.005]],
    "inverse_matrix": [[0.99, -0.002, 0.001], [-0.001, 1.01, -0.003], [0.0, -0.002, 0.995]],
    "segments": {"x": [{"lo": null, "hi": null, "k": 0.0, "b": 0.0}],
                 "y": [{"lo": null, "hi": null, "k": 0.0, "b": 0.0}],
                 "z": [{"lo": null, "hi": null, "k": 0.0, "b": 0.0}]},
    "calibrated_range": {"x": {"lo": -300.0, "hi": 300.0}, "y": {"lo": -300.0, "hi": 300.0}, "z": {"lo": -300.0, "hi": 300.0}},
    "settings": {"linear_range_dps": null, "segmentation": "auto", "joins": "continuous", "min_steps_per_segment": 3, "max_segments": null},
    "metrics": {}
}))]
pub struct CoefficientSetDoc {
    pub algorithm_version: String,
    /// deg/s.
    pub bias: Vec<f64>,
    /// Row-major 3x3.
    pub matrix: Vec<Vec<f64>>,
    pub inverse_matrix: Vec<Vec<f64>>,
    pub segments: SegmentsDoc,
    pub calibrated_range: RangesDoc,
    #[schema(value_type = Object)]
    pub settings: serde_json::Value,
    #[schema(value_type = Object)]
    pub metrics: serde_json::Value,
}
