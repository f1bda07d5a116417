//! Per-axis nonlinearity: the rate error `n(w)` an axis adds to its own true rate `w`.

use super::error::{SimulatorError, check};
use serde::{Deserialize, Serialize};

/// One component of an axis's nonlinearity. All rates and errors in deg/s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum NonlinearTerm {
    /// A measured error curve, linear between knots and extended linearly past the end knots.
    Curve { knots: PiecewiseLinear },
    /// `n = c3 * w^3`: the usual odd-order scale-factor nonlinearity.
    Cubic { c3: f64 },
    /// Smooth output compression towards `±full_scale_dps`:
    /// `out = w / (1 + |w / fs|^p)^(1/p)` with `p = 2 / softness`, and `n = out - w`.
    ///
    /// `softness = 1` is the algebraic sigmoid `w / sqrt(1 + (w/fs)^2)`; smaller values sharpen
    /// the knee towards a hard clip at `fs` (the error stays tiny well inside the range), larger
    /// values start the compression earlier. Unlike `tanh`, this family lets a device be nearly
    /// linear up to a knee and still saturate, which is how MEMS front ends behave.
    Saturation { full_scale_dps: f64, softness: f64 },
    /// A different scale error on each side of zero: `n = positive * w` for `w > 0`,
    /// `n = negative * w` for `w < 0`.
    Asymmetry { positive: f64, negative: f64 },
    /// A small discontinuity at zero: `n = ±size_dps / 2` by the sign of `w`, `0` at `w = 0`.
    ZeroStep { size_dps: f64 },
    /// A dead zone: the output stays at the bias while `|w| <= threshold_dps` and follows the
    /// rate less the threshold beyond it, `out = sign(w) max(|w| - threshold, 0)`. Against the
    /// steps on either side, the zero-rate step's error jumps by the threshold.
    DeadZone { threshold_dps: f64 },
    /// `out = fs tanh(w / fs)`: the classic soft saturation, compressing from the first deg/s.
    Tanh { full_scale_dps: f64 },
    /// Straight error lines over closed rate ranges, read literally: `n = k w + b` on the first
    /// range (in the order given) that holds `w`, and `0` where no range does, so the error
    /// jumps at a range end that no neighbouring range shares. Rates beyond every range keep
    /// the line of the outermost range on that side (the paper's Table 2 stops at ±300).
    Lines { lines: Vec<RangeLine> },
}

/// One range of [`NonlinearTerm::Lines`]: on `lo_dps <= w <= hi_dps` the error is `k w + b`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RangeLine {
    pub lo_dps: f64,
    pub hi_dps: f64,
    pub k: f64,
    pub b: f64,
}

fn lines_error(lines: &[RangeLine], w: f64) -> f64 {
    let line = lines
        .iter()
        .find(|l| l.lo_dps <= w && w <= l.hi_dps)
        .or_else(|| {
            let lowest = lines.iter().min_by(|a, b| a.lo_dps.total_cmp(&b.lo_dps))?;
            let highest = lines.iter().max_by(|a, b| a.hi_dps.total_cmp(&b.hi_dps))?;
            if w < lowest.lo_dps {
                Some(lowest)
            } else if w > highest.hi_dps {
                Some(highest)
            } else {
                None
            }
        });
    line.map_or(0.0, |l| l.k * w + l.b)
}

impl NonlinearTerm {
    #[inline]
    pub fn error(&self, w: f64) -> f64 {
        match self {
            NonlinearTerm::Curve { knots } => knots.value(w),
            NonlinearTerm::Cubic { c3 } => c3 * w * w * w,
            NonlinearTerm::Saturation {
                full_scale_dps,
                softness,
            } => {
                let p = 2.0 / softness;
                let rp = (w / full_scale_dps).abs().powf(p);
                // out/w - 1 = (1 + r^p)^(-1/p) - 1, written with ln_1p/exp_m1 because r^p is
                // ~1e-6 over most of a calibration range and the direct form would cancel.
                w * (-rp.ln_1p() / p).exp_m1()
            }
            NonlinearTerm::Asymmetry { positive, negative } => {
                if w > 0.0 {
                    positive * w
                } else if w < 0.0 {
                    negative * w
                } else {
                    0.0
                }
            }
            NonlinearTerm::ZeroStep { size_dps } => {
                // Not f64::signum: it maps 0.0 to 1.0, and the step must be 0 at rest.
                if w > 0.0 {
                    0.5 * size_dps
                } else if w < 0.0 {
                    -0.5 * size_dps
                } else {
                    0.0
                }
            }
            NonlinearTerm::DeadZone { threshold_dps } => {
                if w.abs() <= *threshold_dps {
                    -w
                } else {
                    -threshold_dps * w.signum()
                }
            }
            NonlinearTerm::Tanh { full_scale_dps } => {
                full_scale_dps * (w / full_scale_dps).tanh() - w
            }
            NonlinearTerm::Lines { lines } => lines_error(lines, w),
        }
    }

    fn validate(&self, name: &str) -> Result<(), SimulatorError> {
        let finite = |v: f64| v.is_finite();
        let positive = |v: f64| v.is_finite() && v > 0.0;
        match self {
            // A curve is validated when it is built or deserialized.
            NonlinearTerm::Curve { .. } => Ok(()),
            NonlinearTerm::Cubic { c3 } => {
                check(|| format!("{name} cubic c3"), *c3, "finite", finite)
            }
            NonlinearTerm::Saturation {
                full_scale_dps,
                softness,
            } => {
                check(
                    || format!("{name} saturation full_scale_dps"),
                    *full_scale_dps,
                    "finite and > 0",
                    positive,
                )?;
                check(
                    || format!("{name} saturation softness"),
                    *softness,
                    "finite and > 0",
                    positive,
                )
            }
            NonlinearTerm::Asymmetry {
                positive: p,
                negative: n,
            } => {
                check(
                    || format!("{name} asymmetry positive"),
                    *p,
                    "finite",
                    finite,
                )?;
                check(
                    || format!("{name} asymmetry negative"),
                    *n,
                    "finite",
                    finite,
                )
            }
            NonlinearTerm::ZeroStep { size_dps } => check(
                || format!("{name} zero step size_dps"),
                *size_dps,
                "finite",
                finite,
            ),
            NonlinearTerm::DeadZone { threshold_dps } => check(
                || format!("{name} dead zone threshold_dps"),
                *threshold_dps,
                "finite and >= 0",
                |v| v.is_finite() && v >= 0.0,
            ),
            NonlinearTerm::Tanh { full_scale_dps } => check(
                || format!("{name} tanh full_scale_dps"),
                *full_scale_dps,
                "finite and > 0",
                positive,
            ),
            NonlinearTerm::Lines { lines } => lines.iter().enumerate().try_for_each(|(i, l)| {
                for (field, value) in [
                    ("lo_dps", l.lo_dps),
                    ("hi_dps", l.hi_dps),
                    ("k", l.k),
                    ("b", l.b),
                ] {
                    check(
                        || format!("{name} lines[{i}].{field}"),
                        value,
                        "finite",
                        finite,
                    )?;
                }
                check(
                    || format!("{name} lines[{i}].hi_dps"),
                    l.hi_dps,
                    "above lo_dps",
                    |hi| hi > l.lo_dps,
                )
            }),
        }
    }
}

/// The nonlinearity of one axis: the sum of its terms (none: a linear axis).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Nonlinearity {
    pub terms: Vec<NonlinearTerm>,
}

impl Nonlinearity {
    pub fn linear() -> Self {
        Self::default()
    }

    pub fn new(terms: Vec<NonlinearTerm>) -> Self {
        Self { terms }
    }

    #[inline]
    pub fn error(&self, w: f64) -> f64 {
        self.terms.iter().map(|term| term.error(w)).sum()
    }

    /// `name` says which axis, for the error message.
    pub fn validate(&self, name: &str) -> Result<(), SimulatorError> {
        self.terms.iter().try_for_each(|term| term.validate(name))
    }
}

/// A continuous piecewise-linear function through `(rate_dps, error_dps)` knots, with rates
/// strictly increasing; beyond the end knots the outer segments are extended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Vec<[f64; 2]>", into = "Vec<[f64; 2]>")]
pub struct PiecewiseLinear {
    knots: Vec<[f64; 2]>,
}

impl PiecewiseLinear {
    pub fn new(knots: Vec<[f64; 2]>) -> Result<Self, SimulatorError> {
        if knots.len() < 2 {
            return Err(SimulatorError::TooFewKnots(knots.len()));
        }
        for (index, knot) in knots.iter().enumerate() {
            let increasing = index == 0 || knot[0] > knots[index - 1][0];
            if !(knot[0].is_finite() && knot[1].is_finite() && increasing) {
                return Err(SimulatorError::BadKnot {
                    index,
                    rate_dps: knot[0],
                    error_dps: knot[1],
                });
            }
        }
        Ok(Self { knots })
    }

    pub fn knots(&self) -> &[[f64; 2]] {
        &self.knots
    }

    #[inline]
    pub fn value(&self, w: f64) -> f64 {
        let k = &self.knots;
        // The segment is chosen by the first knot above w, clamped so that rates outside the
        // knots use the outer segment's line; a rate on an interior knot starts a segment, and
        // so returns that knot's value exactly.
        let upper = k.partition_point(|knot| knot[0] <= w).clamp(1, k.len() - 1);
        let [x0, y0] = k[upper - 1];
        let [x1, y1] = k[upper];
        y0 + (y1 - y0) * (w - x0) / (x1 - x0)
    }
}

impl TryFrom<Vec<[f64; 2]>> for PiecewiseLinear {
    type Error = SimulatorError;

    fn try_from(knots: Vec<[f64; 2]>) -> Result<Self, Self::Error> {
        Self::new(knots)
    }
}

impl From<PiecewiseLinear> for Vec<[f64; 2]> {
    fn from(curve: PiecewiseLinear) -> Self {
        curve.knots
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RATES: [f64; 7] = [1.0, 10.0, 37.5, 100.0, 210.0, 300.0, 1000.0];

    #[test]
    fn cubic_is_odd_symmetric_and_scales_as_the_cube() {
        let term = NonlinearTerm::Cubic { c3: 2e-8 };
        for w in RATES {
            assert_eq!(term.error(-w), -term.error(w));
            assert!((term.error(w) - 2e-8 * w * w * w).abs() <= 1e-15 * w.powi(3));
        }
        assert_eq!(term.error(0.0), 0.0);
        // Doubling the rate multiplies the error by 8, up to rounding.
        assert!((term.error(200.0) / term.error(100.0) - 8.0).abs() < 1e-12);
    }

    #[test]
    fn asymmetry_applies_each_side_its_own_scale_error() {
        let term = NonlinearTerm::Asymmetry {
            positive: 0.002,
            negative: -0.001,
        };
        assert_eq!(term.error(0.0), 0.0);
        for w in RATES {
            assert_eq!(term.error(w), 0.002 * w);
            assert_eq!(term.error(-w), 0.001 * w);
            // Both errors positive here: a positive scale error above zero, a negative one
            // below (a negative rate times a negative factor) — the sign follows the factor.
            assert!(term.error(w) > 0.0 && term.error(-w) > 0.0);
        }
    }

    #[test]
    fn zero_step_jumps_by_its_size_across_zero_and_is_flat_elsewhere() {
        let term = NonlinearTerm::ZeroStep { size_dps: 0.04 };
        assert_eq!(term.error(0.0), 0.0);
        assert_eq!(term.error(-0.0), 0.0);
        assert_eq!(term.error(1e-9), 0.02);
        assert_eq!(term.error(-1e-9), -0.02);
        assert_eq!(term.error(1e-9) - term.error(-1e-9), 0.04);
        for w in RATES {
            assert_eq!(term.error(w), 0.02);
            assert_eq!(term.error(-w), -0.02);
        }
    }

    #[test]
    fn saturation_compresses_monotonically_towards_full_scale() {
        let fs = 1000.0;
        for softness in [0.5, 1.0, 2.0] {
            let term = NonlinearTerm::Saturation {
                full_scale_dps: fs,
                softness,
            };
            let out = |w: f64| w + term.error(w);
            assert_eq!(term.error(0.0), 0.0);
            let mut previous = 0.0;
            for i in 1..=200 {
                let w = i as f64 * 50.0;
                // Compression: the output is pulled towards zero, never past it, never above fs.
                assert!(term.error(w) < 0.0, "softness {softness} w {w}");
                assert_eq!(term.error(-w), -term.error(w));
                assert!(out(w) > previous && out(w) < fs);
                previous = out(w);
            }
            // Far beyond full scale the output has nearly reached it: at w = 1000 fs the
            // deficit is fs (1 - (1 + 1000^-p)^(-1/p)) < fs 1000^-p / p, under 0.1% of fs
            // for every p = 2 / softness >= 1 tried here.
            assert!(fs - out(1000.0 * fs) < 1e-3 * fs);
        }
        // At the full-scale rate the output is 2^(-1/p) of it: sqrt(1/2) for softness 1.
        let unit = NonlinearTerm::Saturation {
            full_scale_dps: fs,
            softness: 1.0,
        };
        assert!((fs + unit.error(fs) - fs / 2f64.sqrt()).abs() < 1e-9);
    }

    #[test]
    fn sharper_saturation_knee_leaves_the_low_range_more_linear() {
        let at_200 = |softness| {
            NonlinearTerm::Saturation {
                full_scale_dps: 1000.0,
                softness,
            }
            .error(200.0)
        };
        assert!(at_200(0.5).abs() < at_200(1.0).abs());
        assert!(at_200(1.0).abs() < at_200(2.0).abs());
    }

    #[test]
    fn saturation_error_is_accurate_where_it_is_tiny() {
        // Against the series n ≈ -w r^p / p for r = w/fs small, which the naive formula would
        // lose to cancellation: here r^p = 1e-12, so n = -1e-12 * 10 / 2 = -5e-12.
        let term = NonlinearTerm::Saturation {
            full_scale_dps: 1e7,
            softness: 1.0,
        };
        let n = term.error(10.0);
        assert!((n + 5e-12).abs() < 1e-20, "{n}");
    }

    #[test]
    fn dead_zone_holds_the_bias_inside_and_shifts_by_the_threshold_outside() {
        let term = NonlinearTerm::DeadZone {
            threshold_dps: 0.05,
        };
        let out = |w: f64| w + term.error(w);
        assert_eq!(out(0.0), 0.0);
        assert_eq!(out(0.03), 0.0);
        assert_eq!(out(-0.05), 0.0);
        for w in RATES {
            assert!((out(w) - (w - 0.05)).abs() < 1e-12);
            assert!((out(-w) + (w - 0.05)).abs() < 1e-12);
        }
    }

    #[test]
    fn tanh_saturation_loses_the_cubic_term_at_small_rates() {
        let term = NonlinearTerm::Tanh {
            full_scale_dps: 3000.0,
        };
        // tanh(r) = r - r^3/3 + ..., so n = -w (w/fs)^2 / 3 to first order.
        let w = 30.0;
        let expected = -w * (w / 3000.0f64).powi(2) / 3.0;
        assert!((term.error(w) - expected).abs() < 1e-3 * expected.abs());
        assert_eq!(term.error(-w), -term.error(w));
    }

    #[test]
    fn lines_read_literally_jump_where_no_range_continues() {
        let line = |lo_dps, hi_dps, k, b| RangeLine {
            lo_dps,
            hi_dps,
            k,
            b,
        };
        let term = NonlinearTerm::Lines {
            lines: vec![line(10.0, 20.0, 0.01, 0.0), line(-20.0, -10.0, 0.0, -0.1)],
        };
        assert_eq!(term.error(10.0), 0.1);
        assert_eq!(term.error(0.0), 0.0);
        assert_eq!(term.error(-10.0), -0.1);
        // Beyond the outermost ranges their lines continue.
        assert_eq!(term.error(30.0), 0.3);
        assert_eq!(term.error(-40.0), -0.1);
        let bad = NonlinearTerm::Lines {
            lines: vec![line(1.0, 1.0, 0.0, 0.0)],
        };
        assert!(Nonlinearity::new(vec![bad]).validate("z").is_err());
    }

    #[test]
    fn terms_sum() {
        let nl = Nonlinearity::new(vec![
            NonlinearTerm::Cubic { c3: 1e-8 },
            NonlinearTerm::ZeroStep { size_dps: 0.1 },
            NonlinearTerm::Asymmetry {
                positive: 0.001,
                negative: 0.0,
            },
        ]);
        // Tolerance: a few ulps of the 0.16 total, for the order of the additions.
        assert!((nl.error(100.0) - (0.01 + 0.05 + 0.1)).abs() < 1e-15);
        assert_eq!(Nonlinearity::linear().error(123.0), 0.0);
    }

    #[test]
    fn piecewise_linear_interpolates_and_extends_the_outer_segments() {
        let curve = PiecewiseLinear::new(vec![[-1.0, 2.0], [0.0, 0.0], [2.0, 1.0]]).unwrap();
        assert_eq!(curve.value(-1.0), 2.0);
        assert_eq!(curve.value(-0.5), 1.0);
        assert_eq!(curve.value(0.0), 0.0);
        assert_eq!(curve.value(1.0), 0.5);
        assert_eq!(curve.value(2.0), 1.0);
        assert_eq!(curve.value(-3.0), 6.0);
        assert_eq!(curve.value(4.0), 2.0);
    }

    #[test]
    fn piecewise_linear_rejects_bad_knots() {
        assert_eq!(
            PiecewiseLinear::new(vec![[0.0, 0.0]]),
            Err(SimulatorError::TooFewKnots(1))
        );
        assert!(matches!(
            PiecewiseLinear::new(vec![[0.0, 0.0], [0.0, 1.0]]),
            Err(SimulatorError::BadKnot { index: 1, .. })
        ));
        assert!(PiecewiseLinear::new(vec![[0.0, f64::NAN], [1.0, 1.0]]).is_err());
        let bad_json = r#"{"kind":"curve","knots":[[1.0,0.0],[0.0,1.0]]}"#;
        assert!(serde_json::from_str::<NonlinearTerm>(bad_json).is_err());
    }

    #[test]
    fn terms_round_trip_through_json() {
        let nl = Nonlinearity::new(vec![
            NonlinearTerm::Curve {
                knots: PiecewiseLinear::new(vec![[-1.0, 2.0], [2.0, 1.0]]).unwrap(),
            },
            NonlinearTerm::Saturation {
                full_scale_dps: 2000.0,
                softness: 0.5,
            },
            NonlinearTerm::ZeroStep { size_dps: 0.01 },
        ]);
        let json = serde_json::to_string(&nl).unwrap();
        assert!(json.starts_with(r#"[{"kind":"curve","knots":[[-1.0,2.0],[2.0,1.0]]}"#));
        assert_eq!(serde_json::from_str::<Nonlinearity>(&json).unwrap(), nl);
    }

    #[test]
    fn validation_rejects_non_physical_parameters() {
        let bad = [
            NonlinearTerm::Cubic { c3: f64::NAN },
            NonlinearTerm::Saturation {
                full_scale_dps: 0.0,
                softness: 1.0,
            },
            NonlinearTerm::Saturation {
                full_scale_dps: 2000.0,
                softness: -1.0,
            },
            NonlinearTerm::Asymmetry {
                positive: f64::INFINITY,
                negative: 0.0,
            },
            NonlinearTerm::ZeroStep { size_dps: f64::NAN },
        ];
        for term in bad {
            assert!(Nonlinearity::new(vec![term]).validate("x").is_err());
        }
    }
}
