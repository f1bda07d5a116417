//! The coefficient set: the one interchange format between the CLI, the server and devices.

use super::axis::Axis;
use super::axis_map::AxisMap;
use super::correction::Correction;
use super::error::CoefficientError;
use super::metrics::FitMetrics;
use super::segment::Segment;
use super::settings::FitSettings;
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

/// Version of the fitting algorithm; changes whenever a fit of the same data could change.
/// `/4`: stage 2 weights steps by moderated variances (`calib::moderated`), not each step's own.
pub const ALGORITHM_VERSION: &str = "gyrocal-2stage/4";

/// The stage-1 output range, deg/s, that the steps of one axis covered.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Range {
    pub lo: f64,
    pub hi: f64,
}

/// A complete two-stage calibration of one device.
///
/// `raw = bias + matrix * true` (deg/s, `matrix` row-major); stage 1 is
/// `v = inverse_matrix * (raw - bias)`; stage 2 on each axis is `out = v - (k*v + b)` with the
/// segment of that axis that holds `v`. [`CoefficientSet::apply`] is the only implementation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CoefficientSet {
    pub algorithm_version: String,
    pub bias: [f64; 3],
    pub matrix: [[f64; 3]; 3],
    pub inverse_matrix: [[f64; 3]; 3],
    pub segments: AxisMap<Vec<Segment>>,
    pub calibrated_range: AxisMap<Range>,
    pub settings: FitSettings,
    pub metrics: FitMetrics,
}

impl CoefficientSet {
    pub fn correction(&self) -> Correction<'_> {
        Correction {
            bias: &self.bias,
            inverse_matrix: &self.inverse_matrix,
            segments: &self.segments,
        }
    }

    /// Corrects one raw sample `[gx, gy, gz]` (deg/s) with both stages.
    pub fn apply(&self, raw: [f64; 3]) -> [f64; 3] {
        self.correction().apply(raw)
    }

    /// Checks a set that came from outside (a file, a request) before it is used.
    pub fn validate(&self) -> Result<(), CoefficientError> {
        let bad = |field: String, message: &str| {
            Err(CoefficientError {
                field,
                message: message.to_string(),
            })
        };
        if let Some(i) = self.bias.iter().position(|b| !b.is_finite()) {
            return bad(format!("bias[{i}]"), "not a finite number");
        }
        for (name, m) in [
            ("matrix", &self.matrix),
            ("inverse_matrix", &self.inverse_matrix),
        ] {
            for (i, row) in m.iter().enumerate() {
                if let Some(j) = row.iter().position(|v| !v.is_finite()) {
                    return bad(format!("{name}[{i}][{j}]"), "not a finite number");
                }
            }
        }
        let product = Matrix3::from_fn(|i, j| self.matrix[i][j])
            * Matrix3::from_fn(|i, j| self.inverse_matrix[i][j]);
        if (product - Matrix3::identity()).abs().max() > 1e-9 {
            return bad(
                "inverse_matrix".into(),
                "is not the inverse of matrix (matrix * inverse_matrix differs from I by more than 1e-9)",
            );
        }
        for (axis, segments) in self.segments.iter() {
            validate_segments(axis, segments)?;
        }
        Ok(())
    }

    /// Checks that the set reads back from its JSON as exactly itself, naming the first field
    /// that does not. JSON has no NaN or infinity (serde_json writes them as `null`), so a set
    /// holding one would be written, stored and signed, and then refused by every reader: a
    /// device's fetch would answer 500 until the next upload. Every fit ends with this check;
    /// a serialisation and a parse of ~10 KB.
    pub fn check_round_trip(&self) -> Result<(), CoefficientError> {
        let unrepresentable = |field: String, message: String| CoefficientError { field, message };
        let json =
            serde_json::to_vec(self).map_err(|e| unrepresentable(String::new(), e.to_string()))?;
        let mut deserializer = serde_json::Deserializer::from_slice(&json);
        let back: CoefficientSet =
            serde_path_to_error::deserialize(&mut deserializer).map_err(|e| {
                // The path ends at the axis for a figure of the flattened `AxisErrors`.
                let message = if e.inner().is_data() {
                    "holds a value that is not a finite number (JSON writes a NaN or an \
                     infinity as null, where a number is expected)"
                        .to_string()
                } else {
                    e.inner().to_string()
                };
                unrepresentable(e.path().to_string(), message)
            })?;
        if back != *self {
            // Only a NaN or an infinity where `null` is also allowed reads back as something
            // else: the float formatting round-trips every finite value exactly.
            return Err(unrepresentable(
                "(a field that may be null)".into(),
                "a value that is not a finite number".into(),
            ));
        }
        Ok(())
    }
}

fn validate_segments(axis: Axis, segments: &[Segment]) -> Result<(), CoefficientError> {
    let bad = |j: usize, message: &str| {
        Err(CoefficientError {
            field: format!("segments.{axis}[{j}]"),
            message: message.to_string(),
        })
    };
    if segments.is_empty() {
        return Err(CoefficientError {
            field: format!("segments.{axis}"),
            message: "needs at least one segment".into(),
        });
    }
    let last = segments.len() - 1;
    for (j, s) in segments.iter().enumerate() {
        if !s.k.is_finite() || !s.b.is_finite() {
            return bad(j, "k and b must be finite numbers");
        }
        if s.lo.is_some_and(|v| !v.is_finite()) || s.hi.is_some_and(|v| !v.is_finite()) {
            return bad(j, "lo and hi must be finite numbers or null");
        }
        if (j == 0) != s.lo.is_none() {
            return bad(j, "only the first segment has lo = null");
        }
        if (j == last) != s.hi.is_none() {
            return bad(j, "only the last segment has hi = null");
        }
        if let (Some(lo), Some(hi)) = (s.lo, s.hi)
            && lo >= hi
        {
            return bad(j, "lo must be below hi");
        }
        if j < last && s.hi != segments[j + 1].lo {
            return bad(
                j,
                "hi must equal the next segment's lo (segments cover the range with no gap)",
            );
        }
    }
    Ok(())
}
