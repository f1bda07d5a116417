use super::axis::Axis;
use super::axis_map::AxisMap;
use super::segment::{self, Segment};

/// The two correction stages over borrowed coefficients: the one implementation of the
/// correction, shared by [`super::coefficients::CoefficientSet::apply`], the metrics and the fit.
#[derive(Clone, Copy, Debug)]
pub struct Correction<'a> {
    pub bias: &'a [f64; 3],
    pub inverse_matrix: &'a [[f64; 3]; 3],
    pub segments: &'a AxisMap<Vec<Segment>>,
}

impl Correction<'_> {
    /// Stage 1, `v = M^-1 (raw - bias)`.
    pub fn stage1(&self, raw: [f64; 3]) -> [f64; 3] {
        let d = [0, 1, 2].map(|j| raw[j] - self.bias[j]);
        self.inverse_matrix
            .map(|row| row[0] * d[0] + row[1] * d[1] + row[2] * d[2])
    }

    /// Stage 2 on one axis, `out = v - (k*v + b)`; NaN for a NaN input.
    pub fn stage2(&self, axis: Axis, v: f64) -> f64 {
        segment::find(&self.segments[axis], v).map_or(f64::NAN, |s| v - s.error_at(v))
    }

    /// Both stages.
    pub fn apply(&self, raw: [f64; 3]) -> [f64; 3] {
        let v = self.stage1(raw);
        Axis::ALL.map(|axis| self.stage2(axis, v[axis.index()]))
    }

    /// Variance of stage-1 output `axis` given the covariance of the raw output:
    /// row `axis` of `M^-1 C M^-T`.
    pub fn stage1_variance(&self, axis: Axis, covariance: &[[f64; 3]; 3]) -> f64 {
        let row = &self.inverse_matrix[axis.index()];
        (0..3)
            .flat_map(|j| (0..3).map(move |k| (j, k)))
            .map(|(j, k)| row[j] * covariance[j][k] * row[k])
            .sum()
    }
}
