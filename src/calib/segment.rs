use serde::{Deserialize, Serialize};

/// One piece of a stage-2 correction: on `lo <= v <= hi` the error is modelled as `k*v + b`,
/// and the corrected output is `v - (k*v + b)` (the paper's Equations (6) and (7)).
///
/// `lo: None` / `hi: None` mean unbounded. The segments of an axis are sorted, each one's `hi`
/// equal to the next one's `lo`, the first unbounded below and the last unbounded above: they cover
/// the calibrated range with no gap, and beyond it the outermost segment holds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub lo: Option<f64>,
    pub hi: Option<f64>,
    pub k: f64,
    pub b: f64,
}

impl Segment {
    pub fn contains(&self, v: f64) -> bool {
        self.lo.is_none_or(|lo| lo <= v) && self.hi.is_none_or(|hi| v <= hi)
    }

    /// The modelled error at `v`, deg/s.
    pub fn error_at(&self, v: f64) -> f64 {
        self.k * v + self.b
    }
}

/// Builds the segments of a piecewise-linear curve through `(knots[j], values[j])`, the outer
/// pieces extended without bound.
pub fn segments_through(knots: &[f64], values: &[f64]) -> Vec<Segment> {
    debug_assert_eq!(knots.len(), values.len());
    let last = knots.len().saturating_sub(2);
    (0..knots.len().saturating_sub(1))
        .map(|j| {
            let k = (values[j + 1] - values[j]) / (knots[j + 1] - knots[j]);
            Segment {
                lo: (j > 0).then_some(knots[j]),
                hi: (j < last).then_some(knots[j + 1]),
                k,
                b: values[j] - k * knots[j],
            }
        })
        .collect()
}

/// The segment that holds `v`: the first whose range contains it. Only a NaN finds none.
pub fn find(segments: &[Segment], v: f64) -> Option<&Segment> {
    segments.iter().find(|s| s.contains(v))
}
