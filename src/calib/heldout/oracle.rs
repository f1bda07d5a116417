//! The oracle: the best expected held-out figure that a stage-2 curve of our segment form
//! (`{lo, hi, k, b}` pieces, jumps allowed) reaches on an axis when its *structure* is chosen
//! with knowledge of the simulated truth, the coefficients still fitted by least squares on the
//! noisy fitted session.
//!
//! It measures what is achievable, not what a fit may do: the fit never sees the truth. Two
//! families are searched, each scored by the expected held-out RMS over the floor (as
//! [`super::AxisOutcome::expected_rms_dps`]):
//!
//! - **the true structure and every sub-structure of it**: a line plus a kink at every knot of
//!   the device's piecewise error curve (mapped to the stage-1 output through the fitted stage 1)
//!   and a jump in every gap between two steps where the curve is discontinuous; every subset of
//!   those features is fitted (dropping a weak kink can beat fitting it), exhaustively up to
//!   [`MAX_EXHAUSTIVE_FEATURES`] features;
//! - **every smooth curve the default compares** (each polynomial degree, each set of zero-rate
//!   features: `stage2::smooth`), for the curves that bend everywhere.
//!
//! The best of both is chosen knowing the fitted session's noise as well, so it is a lower bound
//! on what any selection among those structures can reach on that session.

use super::{FIT_SEED, HELD_OUT_SEED, session_steps};
use crate::calib::axis::Axis;
use crate::calib::axis_map::AxisMap;
use crate::calib::correction::Correction;
use crate::calib::error::FitError;
use crate::calib::fit::{fit, stage2_points};
use crate::calib::metrics;
use crate::calib::segment::{self, Segment};
use crate::calib::settings::FitSettings;
use crate::calib::simulator::{DeviceClass, NonlinearTerm, Nonlinearity, Scenario};
use crate::calib::stage2::{Point, smooth_candidates};
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

/// Most truth features whose subsets are all tried (2^16 fits of at most 18 columns: the
/// literal Table 2 curve's eight kinks and eight jumps); beyond, features are dropped greedily.
pub const MAX_EXHAUSTIVE_FEATURES: usize = 16;

/// Two values of the error curve closer than this are one value (deg/s): far above the
/// rounding of the curves and far below any jump they have.
const SAME_VALUE_DPS: f64 = 1e-9;

/// One structure and how it does.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Choice {
    /// Expected held-out RMS over the held-out floor.
    pub expected_ratio: f64,
    /// Realised held-out RMS over the held-out floor (the held-out session of the trials).
    pub held_out_ratio: f64,
    /// Fitted coefficients (values, slopes, jump sizes; where the features sit is known).
    pub parameters: usize,
    /// What it is, e.g. `truth: 6 of 8 kinks, 2 of 2 jumps` or `smooth: 4 terms`.
    pub structure: String,
}

/// The oracle of one axis.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AxisOracle {
    /// The whole true structure, when the truth is piecewise linear (no smooth term).
    pub full: Option<Choice>,
    /// The best structure of either family.
    pub best: Choice,
}

/// The oracle of every axis of one device.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OracleTrial {
    pub class: DeviceClass,
    pub device_seed: u64,
    pub rates: usize,
    pub axes: AxisMap<AxisOracle>,
}

/// A feature of the true curve, at a stage-1 output.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Feature {
    /// The slope changes at `x`.
    Kink(f64),
    /// The value changes at `x` (the middle of a gap between two steps).
    Jump(f64),
}

/// The oracle of `scenario` (fitted on [`FIT_SEED`], judged on [`HELD_OUT_SEED`]) with
/// `settings`' stage 1.
pub fn oracle(scenario: &Scenario, settings: &FitSettings) -> Result<OracleTrial, FitError> {
    let fit_steps = session_steps(scenario, FIT_SEED);
    let held_steps = session_steps(scenario, HELD_OUT_SEED);
    let fitted = fit(&fit_steps, settings)?.coefficients;
    let no_segments = AxisMap::default();
    let stage1 = Correction {
        bias: &fitted.bias,
        inverse_matrix: &fitted.inverse_matrix,
        segments: &no_segments,
    };
    let held_out = metrics::evaluate(&fitted.correction(), &held_steps);
    let floors = AxisMap::from_fn(|axis| held_out.axes[axis].noise_floor_dps);
    let axes = AxisMap::try_from_fn(|axis| {
        let points = stage2_points(&stage1, &fit_steps, axis);
        let truth = Truth::new(scenario, &stage1, axis);
        let floor = floors[axis];
        let held_out_ratio = |segments: Vec<Segment>| {
            let mut all = fitted.segments.clone();
            all[axis] = segments;
            let correction = Correction {
                bias: &fitted.bias,
                inverse_matrix: &fitted.inverse_matrix,
                segments: &all,
            };
            metrics::evaluate(&correction, &held_steps).axes[axis].rms_stage2_dps / floor
        };
        let features = truth_features(&scenario.device.nonlinearity[axis.index()], &truth);
        let pieces = Pieces::new(&points, &truth, &features.features);
        let (full, best_pieces) = pieces.search(floor);
        let choice = |subset: &Subset, what: String| Choice {
            expected_ratio: subset.expected_ratio,
            held_out_ratio: held_out_ratio(pieces.segments(subset)),
            parameters: subset.columns.len(),
            structure: what,
        };
        let describe = |subset: &Subset| pieces.describe(subset);
        let mut best = best_pieces.map(|s| choice(&s, describe(&s)));
        for (segments, parameters) in smooth_candidates(&points) {
            let expected_ratio = truth.expected_ratio(floor, |x| {
                segment::find(&segments, x).map_or(f64::NAN, |s| s.error_at(x))
            });
            if best
                .as_ref()
                .is_none_or(|b| expected_ratio < b.expected_ratio)
            {
                best = Some(Choice {
                    expected_ratio,
                    held_out_ratio: held_out_ratio(segments),
                    parameters: parameters as usize,
                    structure: format!("smooth: {parameters} terms"),
                });
            }
        }
        let full = (!features.smooth)
            .then_some(full)
            .flatten()
            .map(|s| choice(&s, describe(&s)));
        let best = best.ok_or_else(|| FitError::Segmentation {
            axis,
            message: "the oracle found no curve".into(),
        })?;
        Ok::<_, FitError>(AxisOracle { full, best })
    })?;
    Ok(OracleTrial {
        class: scenario.class,
        device_seed: scenario.device_seed,
        rates: scenario.plan.rates_dps.len(),
        axes,
    })
}

/// The noise-free truth of one axis through the fitted stage 1: at each rate of the plan, the
/// stage-1 output of the device's noise-free output and its error.
struct Truth {
    rates: Vec<f64>,
    x: Vec<f64>,
    error: Vec<f64>,
}

impl Truth {
    fn new(scenario: &Scenario, stage1: &Correction<'_>, axis: Axis) -> Self {
        let x_of = |rate: f64| {
            let mut w = [0.0; 3];
            w[axis.index()] = rate;
            stage1.stage1(scenario.device.true_output(w))[axis.index()]
        };
        let rates = scenario.plan.rates_dps.clone();
        let x: Vec<f64> = rates.iter().map(|&r| x_of(r)).collect();
        let error = x.iter().zip(&rates).map(|(x, r)| x - r).collect();
        Truth { rates, x, error }
    }

    /// The stage-1 output of the noise-free device at `rate`, interpolated between the plan's
    /// rates (stage 1 is affine and the curve moves it by under 1 deg/s, so between two steps
    /// this is exact to the curve's error times the gap's share).
    fn x_at(&self, rate: f64) -> f64 {
        let i = self
            .rates
            .partition_point(|&r| r <= rate)
            .clamp(1, self.rates.len() - 1);
        let (r0, r1) = (self.rates[i - 1], self.rates[i]);
        self.x[i - 1] + (self.x[i] - self.x[i - 1]) * (rate - r0) / (r1 - r0)
    }

    /// The middle, in stage-1 output, of the gap between plan rates `i` and `i + 1`.
    fn gap_middle(&self, i: usize) -> f64 {
        0.5 * (self.x[i] + self.x[i + 1])
    }

    /// `sqrt(floor^2 + mean(d^2)) / floor`, `d` the corrected noise-free output's error at each
    /// rate when the curve `model` is the stage-2 error model.
    fn expected_ratio(&self, floor: f64, model: impl Fn(f64) -> f64) -> f64 {
        let n = self.x.len() as f64;
        let squares: f64 = self
            .x
            .iter()
            .zip(&self.error)
            .map(|(&x, &e)| (e - model(x)).powi(2))
            .sum();
        (floor * floor + squares / n).sqrt() / floor
    }
}

/// The features of an axis's true curve, and whether it also has a smooth (everywhere bending)
/// term that no finite set of features represents.
struct TruthFeatures {
    features: Vec<Feature>,
    smooth: bool,
}

fn truth_features(curve: &Nonlinearity, truth: &Truth) -> TruthFeatures {
    let (lo, hi) = (truth.rates[0], *truth.rates.last().expect("rates"));
    let inside = |t: f64| lo < t && t < hi;
    let mut knots: Vec<f64> = Vec::new();
    let mut smooth = false;
    for term in &curve.terms {
        match term {
            NonlinearTerm::Curve { knots: k } => knots.extend(k.knots().iter().map(|k| k[0])),
            NonlinearTerm::Lines { lines } => {
                knots.extend(lines.iter().flat_map(|l| [l.lo_dps, l.hi_dps]))
            }
            NonlinearTerm::Asymmetry { .. } | NonlinearTerm::ZeroStep { .. } => knots.push(0.0),
            NonlinearTerm::DeadZone { threshold_dps } => {
                knots.extend([-threshold_dps, 0.0, *threshold_dps])
            }
            NonlinearTerm::Cubic { .. }
            | NonlinearTerm::Tanh { .. }
            | NonlinearTerm::Saturation { .. } => smooth = true,
        }
    }
    knots.retain(|&t| inside(t));
    knots.sort_by(f64::total_cmp);
    knots.dedup();
    let e = |w: f64| curve.error(w);
    let mut features = Vec::new();
    for &t in &knots {
        // One-sided values: the curve's slope is at most a few 1e-3, so over 1e-7 deg/s it moves
        // by under 1e-9; slopes over 1e-3 deg/s carry rounding of some 1e-13, and the weakest
        // kink of the classes changes the slope by 1e-4.
        let (left, here, right) = (e(t - 1e-7), e(t), e(t + 1e-7));
        let slope = |a: f64, b: f64| (e(b) - e(a)) / (b - a);
        let kinked = (slope(t - 1e-3, t - 1e-7) - slope(t + 1e-7, t + 1e-3)).abs() > 1e-8;
        let is_step = truth.rates.binary_search_by(|r| r.total_cmp(&t));
        // A kink at a step, or between two: its own place either way.
        if kinked {
            features.push(Feature::Kink(truth.x_at(t)));
        }
        match is_step {
            Ok(i) => {
                if (here - left).abs() > SAME_VALUE_DPS && i > 0 {
                    features.push(Feature::Jump(truth.gap_middle(i - 1)));
                }
                if (right - here).abs() > SAME_VALUE_DPS && i + 1 < truth.rates.len() {
                    features.push(Feature::Jump(truth.gap_middle(i)));
                }
            }
            Err(i) => {
                if (right - left).abs() > SAME_VALUE_DPS {
                    features.push(Feature::Jump(truth.gap_middle(i - 1)));
                }
            }
        }
    }
    features.dedup();
    // Every subset is a bit mask.
    features.truncate(63);
    TruthFeatures { features, smooth }
}

/// The least-squares problem of the line plus the truth's features, on the fitted session.
struct Pieces {
    features: Vec<Feature>,
    /// Scale of `x` in the kink columns, so that the normal equations are well conditioned.
    scale: f64,
    gram: DMatrix<f64>,
    rhs: DVector<f64>,
    /// The basis at the truth's stage-1 outputs, one row per rate.
    truth_rows: DMatrix<f64>,
    truth_error: DVector<f64>,
}

/// A fitted subset of the columns.
struct Subset {
    columns: Vec<usize>,
    coefficients: DVector<f64>,
    expected_ratio: f64,
}

impl Pieces {
    fn new(points: &[Point], truth: &Truth, features: &[Feature]) -> Self {
        let scale = points.iter().map(|p| p.x.abs()).fold(1.0, f64::max);
        let p = 2 + features.len();
        let row = |x: f64| -> Vec<f64> {
            let mut r = vec![1.0, x / scale];
            r.extend(features.iter().map(|f| match *f {
                Feature::Kink(t) => (x - t).max(0.0) / scale,
                Feature::Jump(s) => (x > s) as u8 as f64,
            }));
            r
        };
        let mut gram = DMatrix::zeros(p, p);
        let mut rhs = DVector::zeros(p);
        for point in points {
            let r = row(point.x);
            let w = 1.0 / point.variance;
            for i in 0..p {
                rhs[i] += w * r[i] * point.error;
                for j in 0..p {
                    gram[(i, j)] += w * r[i] * r[j];
                }
            }
        }
        let truth_rows = DMatrix::from_fn(truth.x.len(), p, |i, j| row(truth.x[i])[j]);
        Pieces {
            features: features.to_vec(),
            scale,
            gram,
            rhs,
            truth_rows,
            truth_error: DVector::from_column_slice(&truth.error),
        }
    }

    /// The subset of features `mask` fitted, with its expected ratio; `None` if singular.
    fn fit(&self, mask: u64, floor: f64) -> Option<Subset> {
        let columns: Vec<usize> = [0, 1]
            .into_iter()
            .chain(
                (0..self.features.len())
                    .filter(|f| mask >> f & 1 == 1)
                    .map(|f| f + 2),
            )
            .collect();
        let k = columns.len();
        let g = DMatrix::from_fn(k, k, |i, j| self.gram[(columns[i], columns[j])]);
        let r = DVector::from_fn(k, |i, _| self.rhs[columns[i]]);
        let coefficients = g.cholesky()?.solve(&r);
        let n = self.truth_rows.nrows();
        let squares: f64 = (0..n)
            .map(|i| {
                let model: f64 = columns
                    .iter()
                    .zip(coefficients.iter())
                    .map(|(&c, a)| self.truth_rows[(i, c)] * a)
                    .sum();
                (self.truth_error[i] - model).powi(2)
            })
            .sum();
        let expected_ratio = (floor * floor + squares / n as f64).sqrt() / floor;
        expected_ratio.is_finite().then_some(Subset {
            columns,
            coefficients,
            expected_ratio,
        })
    }

    /// The whole structure and the best subset of it.
    fn search(&self, floor: f64) -> (Option<Subset>, Option<Subset>) {
        let f = self.features.len();
        let all = if f == 0 { 0 } else { u64::MAX >> (64 - f) };
        let full = self.fit(all, floor);
        let better = |best: Option<Subset>, candidate: Option<Subset>| match (best, candidate) {
            (Some(b), Some(c)) if c.expected_ratio < b.expected_ratio => Some(c),
            (None, c) => c,
            (b, _) => b,
        };
        let mut best = None;
        if f <= MAX_EXHAUSTIVE_FEATURES {
            for mask in 0..=all {
                best = better(best, self.fit(mask, floor));
            }
        } else {
            // Backward elimination: drop the feature whose removal helps most, while one does.
            let mut mask = all;
            best = self.fit(mask, floor);
            loop {
                let step = (0..f)
                    .filter(|i| mask >> i & 1 == 1)
                    .filter_map(|i| self.fit(mask & !(1 << i), floor).map(|s| (i, s)))
                    .min_by(|a, b| a.1.expected_ratio.total_cmp(&b.1.expected_ratio));
                match step {
                    Some((i, s))
                        if best
                            .as_ref()
                            .is_some_and(|b| s.expected_ratio < b.expected_ratio) =>
                    {
                        mask &= !(1 << i);
                        best = Some(s);
                    }
                    _ => break,
                }
            }
        }
        (full, best)
    }

    /// The subset's curve as segments: a breakpoint at every kink and jump it keeps.
    fn segments(&self, subset: &Subset) -> Vec<Segment> {
        let kept: Vec<Feature> = subset
            .columns
            .iter()
            .filter(|&&c| c >= 2)
            .map(|&c| self.features[c - 2])
            .collect();
        let mut at: Vec<f64> = kept
            .iter()
            .map(|f| match *f {
                Feature::Kink(x) | Feature::Jump(x) => x,
            })
            .collect();
        at.sort_by(f64::total_cmp);
        at.dedup();
        let coefficient = |c: usize| {
            subset
                .columns
                .iter()
                .position(|&k| k == c)
                .map_or(0.0, |i| subset.coefficients[i])
        };
        // Value and slope of the model at x, strictly inside an interval.
        let line = |x: f64| {
            let mut value = coefficient(0) + coefficient(1) * x / self.scale;
            let mut slope = coefficient(1) / self.scale;
            for (i, f) in self.features.iter().enumerate() {
                let a = coefficient(i + 2);
                match *f {
                    Feature::Kink(t) if x > t => {
                        value += a * (x - t) / self.scale;
                        slope += a / self.scale;
                    }
                    Feature::Jump(s) if x > s => value += a,
                    _ => {}
                }
            }
            (slope, value - slope * x)
        };
        let inner = |j: usize| -> f64 {
            match (j.checked_sub(1).map(|i| at[i]), at.get(j)) {
                (None, None) => 0.0,
                (None, Some(&hi)) => hi - 1.0,
                (Some(lo), None) => lo + 1.0,
                (Some(lo), Some(&hi)) => 0.5 * (lo + hi),
            }
        };
        (0..=at.len())
            .map(|j| {
                let (k, b) = line(inner(j));
                Segment {
                    lo: j.checked_sub(1).map(|i| at[i]),
                    hi: at.get(j).copied(),
                    k,
                    b,
                }
            })
            .collect()
    }

    fn describe(&self, subset: &Subset) -> String {
        let count = |kinks: bool| {
            self.features
                .iter()
                .enumerate()
                .filter(|(_, f)| matches!(f, Feature::Kink(_)) == kinks)
                .fold((0, 0), |(kept, all), (i, _)| {
                    (kept + subset.columns.contains(&(i + 2)) as usize, all + 1)
                })
        };
        let (k, kn) = count(true);
        let (j, jn) = count(false);
        format!("truth: {k} of {kn} kinks, {j} of {jn} jumps")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::simulator::DeviceClass;

    /// The fitted session's stage-1 correction, its stage-2 points, the truth and its features
    /// on `axis`, and the held-out floor.
    fn problem(scenario: &Scenario, axis: Axis) -> (Pieces, Truth, f64) {
        let steps = session_steps(scenario, FIT_SEED);
        let fitted = fit(&steps, &FitSettings::default()).unwrap().coefficients;
        let none = AxisMap::default();
        let stage1 = Correction {
            bias: &fitted.bias,
            inverse_matrix: &fitted.inverse_matrix,
            segments: &none,
        };
        let points = stage2_points(&stage1, &steps, axis);
        let truth = Truth::new(scenario, &stage1, axis);
        let features = truth_features(&scenario.device.nonlinearity[axis.index()], &truth);
        assert!(!features.smooth);
        let floor = metrics::evaluate(
            &fitted.correction(),
            &session_steps(scenario, HELD_OUT_SEED),
        )
        .axes[axis]
            .noise_floor_dps;
        (
            Pieces::new(&points, &truth, &features.features),
            truth,
            floor,
        )
    }

    #[test]
    fn the_literal_table2_truth_has_its_eight_kinks_and_jumps_and_the_full_fit_is_near_the_floor() {
        // 121 rates (seed 3): the full structure's 18 parameters cost sqrt(1 + 18/121) = 1.07
        // in expectation. Judged by the expected figure, which carries no held-out noise: the
        // fitted curve's error is a chi-square of 18 degrees over 121 steps (relative spread
        // sqrt(2/18) = 0.33 of the 0.07 excess), so 1.15 is far above what the noise gives;
        // a curve missing a jump of 0.08 deg/s (tens of floors) would be far above it.
        let scenario = DeviceClass::Table2Literal.scenario(3);
        assert_eq!(scenario.plan.rates_dps.len(), 121);
        for axis in Axis::ALL {
            let (pieces, _, floor) = problem(&scenario, axis);
            let all = (1u64 << pieces.features.len()) - 1;
            let full = pieces.fit(all, floor).unwrap();
            assert_eq!(pieces.describe(&full), "truth: 8 of 8 kinks, 8 of 8 jumps");
            assert!(
                full.expected_ratio < 1.15,
                "{axis}: {}",
                full.expected_ratio
            );
            // With no feature, a line: it misses the curve by more than the floor everywhere
            // (measured 2.4x on axis x); 1.5 leaves room and still fails a feature-less
            // structure that fitted the curve.
            let line = pieces.fit(0, floor).unwrap();
            assert!(line.expected_ratio > 1.5, "{axis}: {}", line.expected_ratio);
        }
    }

    #[test]
    fn on_an_asymmetric_axis_the_oracle_is_the_kink_at_zero_or_better() {
        let scenario = DeviceClass::Asymmetry.scenario(2);
        let trial = oracle(&scenario, &FitSettings::default()).unwrap();
        for (axis, a) in trial.axes.iter() {
            let full = a.full.as_ref().expect("piecewise truth");
            assert_eq!(
                full.structure, "truth: 1 of 1 kinks, 0 of 0 jumps",
                "{axis}"
            );
            assert_eq!(full.parameters, 3);
            assert!(
                a.best.expected_ratio <= full.expected_ratio,
                "{axis}: {a:?}"
            );
            // Three parameters over 81 steps: sqrt(1 + 3/81) = 1.018 in expectation; the
            // estimation error is a chi-square of 3 degrees (at most some 4 times its mean in
            // one session in a thousand), so under 1.08.
            assert!(full.expected_ratio < 1.08, "{axis}: {full:?}");
        }
    }

    #[test]
    fn the_segments_reproduce_the_fitted_model_at_every_step() {
        let scenario = DeviceClass::Table2Literal.scenario(4);
        let (pieces, truth, floor) = problem(&scenario, Axis::Y);
        for mask in [0, 0b1010_1010, 0xffff] {
            let subset = pieces.fit(mask, floor).unwrap();
            let segments = pieces.segments(&subset);
            let via_segments = truth.expected_ratio(floor, |x| {
                segment::find(&segments, x).map_or(f64::NAN, |s| s.error_at(x))
            });
            // The same curve evaluated two ways: equal to rounding.
            assert!(
                (via_segments - subset.expected_ratio).abs() < 1e-9,
                "{via_segments} vs {}",
                subset.expected_ratio
            );
        }
    }
}
