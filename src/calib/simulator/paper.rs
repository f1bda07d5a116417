//! The paper's published numbers, kept here once so that tests anywhere in gyrocal compare
//! against the same values.
//!
//! Table 1 gives the stage-1 coefficients (bias and the 3x3 matrix of Eq. (8), in gyrocal's
//! row-major convention). Table 2 gives the stage-2 error lines `e = k*x + b`, one per rate
//! range, for the error left after stage 1.
//!
//! From Table 2 the simulator builds one continuous error curve, [`table2_curve`]: knots at the
//! range endpoints −300, −240, −210, −130, −50, 60, 100, 150, 210, 300; each knot's value is the
//! Table 2 line of the range ending there, or the mean of the two lines where two ranges meet
//! (they disagree by at most ~0.007 deg/s there, the paper's fits being independent); linear
//! between knots, which also bridges the range [−50, 60] the paper leaves uncovered; and the
//! outer segments extended past ±300. The paper fits the error against the stage-1 output,
//! the curve is indexed by the true rate: the two differ by the error itself (< 0.7 deg/s), which
//! moves the curve by less than 0.7 * 0.0035 ≈ 0.0025 deg/s at the steepest slope.

use super::nonlinearity::{PiecewiseLinear, RangeLine};

/// Table 1 zero biases `[ω_x0, ω_y0, ω_z0]`, deg/s. Eq. (8) prints `ω_xg + 0.072113333`,
/// that is `raw - bias` with the bias negative.
pub const TABLE1_BIAS_DPS: [f64; 3] = [-0.072_113_333, -0.006_933_333, 0.063_420_999];

/// Table 1 scale and misalignment matrix, row-major as printed in Eq. (8): `M[i][j]` is output
/// axis `i`'s response to a true rate on axis `j`.
pub const TABLE1_M: [[f64; 3]; 3] = [
    [1.020_263_089, 0.000_260_592, 0.000_230_804],
    [-9.697_347_220e-05, 1.020_340_178, -0.000_214_016],
    [-0.000_230_130, 0.000_355_058, 1.020_015_376],
];

/// One row of Table 2: over `[lo_dps, hi_dps]` the stage-1 error is `k * x + b`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Table2Segment {
    pub lo_dps: f64,
    pub hi_dps: f64,
    pub k: f64,
    pub b: f64,
}

impl Table2Segment {
    pub fn error(&self, x: f64) -> f64 {
        self.k * x + self.b
    }

    pub fn midpoint(&self) -> f64 {
        0.5 * (self.lo_dps + self.hi_dps)
    }
}

const fn row(lo_dps: f64, hi_dps: f64, k: f64, b: f64) -> Table2Segment {
    Table2Segment {
        lo_dps,
        hi_dps,
        k,
        b,
    }
}

/// Table 2 in the paper's order (numbered 1 to 8).
pub const TABLE2: [Table2Segment; 8] = [
    row(210.0, 300.0, 0.00116, 0.18033),
    row(150.0, 210.0, 0.00315, -0.23781),
    row(100.0, 150.0, 0.00210, -0.07780),
    row(60.0, 100.0, 0.00138, -0.00570),
    row(-130.0, -50.0, 0.00139, -0.01476),
    row(-210.0, -130.0, 0.00287, 0.17081),
    row(-240.0, -210.0, 0.00110, -0.20120),
    row(-300.0, -240.0, 0.00347, 0.36245),
];

/// The range Table 2 leaves without a line; [`table2_curve`] bridges it linearly.
pub const TABLE2_UNCOVERED_DPS: [f64; 2] = [-50.0, 60.0];

/// The continuous error curve built from Table 2, as described in the module documentation.
pub fn table2_curve() -> PiecewiseLinear {
    let mut rates: Vec<f64> = TABLE2.iter().flat_map(|s| [s.lo_dps, s.hi_dps]).collect();
    rates.sort_by(f64::total_cmp);
    rates.dedup();
    let knots = rates
        .into_iter()
        .map(|x| {
            let lines: Vec<f64> = TABLE2
                .iter()
                .filter(|s| s.lo_dps == x || s.hi_dps == x)
                .map(|s| s.error(x))
                .collect();
            [x, lines.iter().sum::<f64>() / lines.len() as f64]
        })
        .collect();
    PiecewiseLinear::new(knots).expect("Table 2 endpoints are finite and distinct")
}

/// Table 2 read literally: each row's line on its closed range, in the paper's order (so at a
/// shared end the row listed first holds), and no error over the uncovered [-50, 60]. The error
/// then jumps by about 0.08 deg/s at -50 and at 60, and by up to 0.007 where rows meet.
pub fn table2_lines() -> Vec<RangeLine> {
    TABLE2
        .iter()
        .map(|s| RangeLine {
            lo_dps: s.lo_dps,
            hi_dps: s.hi_dps,
            k: s.k,
            b: s.b,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The largest disagreement between two Table 2 lines at an endpoint they share.
    fn max_knot_mismatch() -> f64 {
        let mut worst: f64 = 0.0;
        for a in &TABLE2 {
            for b in &TABLE2 {
                if a.hi_dps == b.lo_dps {
                    worst = worst.max((a.error(a.hi_dps) - b.error(a.hi_dps)).abs());
                }
            }
        }
        worst
    }

    #[test]
    fn table2_lines_nearly_meet_where_their_ranges_do() {
        // Measured: 0.00683 deg/s at −130 (the others 0.0001 to 0.0052). Above 0.001 so
        // the means at the knots genuinely move the lines; well under the 0.1 deg/s noise.
        let worst = max_knot_mismatch();
        assert!(worst > 0.006 && worst < 0.007, "{worst}");
    }

    #[test]
    fn curve_has_the_ten_range_endpoints_as_knots() {
        let knots: Vec<f64> = table2_curve().knots().iter().map(|k| k[0]).collect();
        assert_eq!(
            knots,
            [
                -300.0, -240.0, -210.0, -130.0, -50.0, 60.0, 100.0, 150.0, 210.0, 300.0
            ]
        );
    }

    #[test]
    fn curve_follows_each_table2_line_at_the_middle_of_its_range() {
        // On a range the curve is the segment's line plus a linear correction that is, at each
        // end, half the mismatch with the neighbouring line (0 at an unshared end). At the middle
        // the correction is the mean of the two, so it cannot exceed half the worst mismatch.
        let tolerance = 0.5 * max_knot_mismatch() + 1e-12;
        let curve = table2_curve();
        for segment in &TABLE2 {
            let x = segment.midpoint();
            let deviation = (curve.value(x) - segment.error(x)).abs();
            assert!(deviation <= tolerance, "{segment:?}: {deviation}");
        }
    }

    #[test]
    fn curve_matches_the_lines_exactly_at_unshared_range_ends() {
        let curve = table2_curve();
        let unshared = [
            (-300.0, &TABLE2[7]),
            (-50.0, &TABLE2[4]),
            (60.0, &TABLE2[3]),
            (300.0, &TABLE2[0]),
        ];
        for (x, segment) in unshared {
            assert!((curve.value(x) - segment.error(x)).abs() < 1e-15);
        }
    }

    #[test]
    fn curve_is_continuous() {
        // A jump would show as a difference across a knot that does not shrink with the gap;
        // a continuous piecewise-linear curve's difference is bounded by slope * gap.
        let curve = table2_curve();
        let max_slope = 0.005;
        for knot in curve.knots() {
            for gap in [1e-3, 1e-6, 1e-9] {
                let jump = (curve.value(knot[0] + gap) - curve.value(knot[0] - gap)).abs();
                assert!(
                    jump <= 2.0 * gap * max_slope + 1e-15,
                    "at {}: {jump}",
                    knot[0]
                );
            }
            // At the knot itself, up to the rounding of one interpolation.
            assert!((curve.value(knot[0]) - knot[1]).abs() < 1e-15);
        }
    }

    #[test]
    fn curve_bridges_the_uncovered_range_linearly() {
        let curve = table2_curve();
        let [lo, hi] = TABLE2_UNCOVERED_DPS;
        let (y_lo, y_hi) = (TABLE2[4].error(lo), TABLE2[3].error(hi));
        for i in 0..=11 {
            let x = lo + (hi - lo) * i as f64 / 11.0;
            let bridge = y_lo + (y_hi - y_lo) * (x - lo) / (hi - lo);
            assert!((curve.value(x) - bridge).abs() < 1e-15, "at {x}");
        }
        // The bridge crosses zero near the middle, as an error curve after a bias fit should.
        assert!(curve.value(lo) < 0.0 && curve.value(hi) > 0.0);
    }

    #[test]
    fn curve_extends_its_outer_segments_beyond_300() {
        let curve = table2_curve();
        for end in [-1.0, 1.0] {
            let (a, b) = (250.0 * end, 300.0 * end);
            let slope = (curve.value(b) - curve.value(a)) / (b - a);
            let beyond = 360.0 * end;
            let expected = curve.value(b) + slope * (beyond - b);
            assert!((curve.value(beyond) - expected).abs() < 1e-12);
        }
    }
}
