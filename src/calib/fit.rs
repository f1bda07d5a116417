//! The two-stage fit of a session: stage 1, stage 2 on each axis, and the metrics.

use super::axis::Axis;
use super::axis_map::AxisMap;
use super::budget::Budget;
use super::coefficients::{ALGORITHM_VERSION, CoefficientSet, Range};
use super::correction::Correction;
use super::error::FitError;
use super::metrics::{self, AxisFitMetrics, FitDiagnostics, FitMetrics, Jump, Stage1Metrics};
use super::moderated::Prior;
use super::settings::{FitSettings, Segmentation};
use super::stage1;
use super::stage2::{self, Breaks, Point, Stage2Error};
use super::steps::Step;
use std::collections::BTreeMap;

/// A step mean's variance is never taken below this fraction of its magnitude squared: a
/// noise-free or coarsely quantised session would otherwise give steps infinite weight.
const RELATIVE_VARIANCE_FLOOR: f64 = 1e-18;

/// A fit: the coefficient set, and the detail behind it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Fit {
    pub coefficients: CoefficientSet,
    pub diagnostics: FitDiagnostics,
}

/// How many threads one fit may use for its three axes' stage 2.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AxisThreads {
    /// One thread per axis: the fastest single fit (the CLI, benchmarks).
    Parallel,
    /// The calling thread alone: a server bounds its CPU use by its number of fit workers, which
    /// nested threads would multiply by three.
    Sequential,
}

/// Fits bias, matrix and stage-2 segments to the steps of a session, with no time bound and the
/// axes in parallel.
pub fn fit(steps: &[Step], settings: &FitSettings) -> Result<Fit, FitError> {
    fit_with(steps, settings, &Budget::UNLIMITED, AxisThreads::Parallel)
}

/// [`fit`] on the calling thread alone, stopping with [`FitError::OutOfBudget`] once `budget`
/// runs out: what a server's fit worker runs.
pub fn fit_within(
    steps: &[Step],
    settings: &FitSettings,
    budget: &Budget,
) -> Result<Fit, FitError> {
    fit_with(steps, settings, budget, AxisThreads::Sequential)
}

/// The fit, with the given budget and threads.
pub fn fit_with(
    steps: &[Step],
    settings: &FitSettings,
    budget: &Budget,
    threads: AxisThreads,
) -> Result<Fit, FitError> {
    check_steps(steps)?;
    check_settings(settings)?;
    let stage1 = stage1::fit(steps, settings.linear_range_dps)?;
    let bias = [stage1.bias.x, stage1.bias.y, stage1.bias.z];
    let matrix = [0, 1, 2].map(|i| [0, 1, 2].map(|j| stage1.matrix[(i, j)]));
    let inverse_matrix = [0, 1, 2].map(|i| [0, 1, 2].map(|j| stage1.inverse_matrix[(i, j)]));
    let no_segments = AxisMap::default();
    let stage1_only = Correction {
        bias: &bias,
        inverse_matrix: &inverse_matrix,
        segments: &no_segments,
    };

    let points = AxisMap::from_fn(|axis| stage2_points(&stage1_only, steps, axis));
    let knots = manual_knots(&settings.segmentation)?;
    let breaks = |axis: Axis| match &knots[axis] {
        Some(knots) => Breaks::Fixed(knots),
        None => Breaks::Auto {
            min_steps_per_segment: settings.min_steps_per_segment,
            max_segments: settings.max_segments,
        },
    };
    // The three axes' selections are independent: with
    // `AxisThreads::Parallel` one thread each (two spawned, the third on this one), every one
    // checking the same budget.
    let per_axis = |axis: Axis| {
        let fit = stage2::fit(&points[axis], breaks(axis), settings.joins, budget).map_err(
            |e| match e {
                Stage2Error::Unfittable(message) => FitError::Segmentation { axis, message },
                Stage2Error::OutOfBudget(out) => FitError::OutOfBudget(out),
            },
        )?;
        let cv = Some(stage2::predicted_held_out_rms(&points[axis], &fit));
        Ok::<_, FitError>((fit, cv))
    };
    let [x, y, z] = match threads {
        AxisThreads::Sequential => Axis::ALL.map(per_axis),
        AxisThreads::Parallel => std::thread::scope(|scope| {
            let x = crate::threads::spawn_elsewhere(scope, || per_axis(Axis::X));
            let y = crate::threads::spawn_elsewhere(scope, || per_axis(Axis::Y));
            let z = per_axis(Axis::Z);
            let join = |handle: std::thread::ScopedJoinHandle<'_, _>| {
                handle
                    .join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            };
            [join(x), join(y), z]
        }),
    };
    let (x, y, z) = (x?, y?, z?);
    let fits = AxisMap {
        x: x.0,
        y: y.0,
        z: z.0,
    };
    let cv_rms = AxisMap {
        x: x.1,
        y: y.1,
        z: z.1,
    };
    let segments = AxisMap::from_fn(|axis| fits[axis].segments.clone());
    let correction = Correction {
        bias: &bias,
        inverse_matrix: &inverse_matrix,
        segments: &segments,
    };

    let session = metrics::evaluate(&correction, steps);
    let axes = AxisMap::from_fn(|axis| {
        let errors = session.axes[axis].clone();
        let (max_jump_dps, monotonic) = stage2::continuity(&segments[axis]);
        let cv_rms_stage2_dps = cv_rms[axis];
        let a = axis.index();
        let jumps = stage2::jumps(&segments[axis])
            .into_iter()
            .map(|(at_dps, size_dps)| Jump {
                at_dps,
                size_dps,
                size_over_noise: (errors.noise_floor_dps > 0.0)
                    .then(|| size_dps.abs() / errors.noise_floor_dps),
            })
            .collect();
        AxisFitMetrics {
            jumps_within_noise: max_jump_dps <= errors.noise_floor_dps,
            jumps,
            errors,
            cv_rms_stage2_dps,
            scale_factor: matrix[a][a],
            bias_dps: bias[a],
            cross_axis: Axis::ALL
                .into_iter()
                .filter(|&b| b != axis)
                .map(|b| (b, matrix[a][b.index()]))
                .collect::<BTreeMap<_, _>>(),
            segments: segments[axis].len(),
            max_jump_dps,
            monotonic,
        }
    });
    let calibrated_range = AxisMap::from_fn(|axis| {
        let xs = points[axis].iter().map(|p| p.x);
        Range {
            lo: xs.clone().fold(f64::INFINITY, f64::min),
            hi: xs.fold(f64::NEG_INFINITY, f64::max),
        }
    });
    let coefficients = CoefficientSet {
        algorithm_version: ALGORITHM_VERSION.to_string(),
        bias,
        matrix,
        inverse_matrix,
        segments,
        calibrated_range,
        settings: settings.clone(),
        metrics: FitMetrics {
            stage1: Stage1Metrics {
                condition_number: stage1.condition_number,
                steps_used: stage1.steps_used,
            },
            axes,
        },
    };
    coefficients
        .check_round_trip()
        .map_err(FitError::Unrepresentable)?;
    Ok(Fit {
        coefficients,
        diagnostics: FitDiagnostics {
            steps: session.steps,
            stage1_residuals_dps: stage1.residuals,
            candidates: AxisMap::from_fn(|axis| fits[axis].candidates.clone()),
        },
    })
}

/// The steps exciting `axis` as stage 2 sees them, sorted by stage-1 output.
pub(crate) fn stage2_points(stage1: &Correction<'_>, steps: &[Step], axis: Axis) -> Vec<Point> {
    // Each step's per-sample variance of the stage-1 output on `axis`, and its degrees of
    // freedom. The weights use the moderated variance (`calib::moderated`): a step of few
    // samples alone can claim many times its due weight (at the step cap with 3 samples a
    // step, 400-536 segments an axis and 7 s, against 7 segments and 0.11 s moderated:
    // docs/stage2.md). The noise floor and the metrics keep each step's own variance.
    let own: Vec<(&Step, f64, f64)> = steps
        .iter()
        .filter(|s| s.axis == axis)
        .map(|s| {
            let variance = stage1.stage1_variance(axis, &s.covariance);
            (s, variance, s.count.saturating_sub(1) as f64)
        })
        .collect();
    let prior = Prior::estimate(own.iter().map(|&(_, variance, dof)| (variance, dof)));
    let mut points: Vec<Point> = own
        .iter()
        .map(|&(s, variance, dof)| {
            let x = stage1.stage1(s.mean)[axis.index()];
            let floor = RELATIVE_VARIANCE_FLOOR * x.abs().max(1.0).powi(2);
            let moderated = prior.map_or(variance, |p| p.posterior(variance, dof));
            Point {
                x,
                error: x - s.rate_dps,
                variance: (moderated / s.count as f64).max(floor),
                rate_dps: s.rate_dps,
            }
        })
        .collect();
    points.sort_by(|a, b| a.x.total_cmp(&b.x));
    points
}

/// The breakpoints of each manually segmented axis: the distinct ends of its ranges.
fn manual_knots(segmentation: &Segmentation) -> Result<AxisMap<Option<Vec<f64>>>, FitError> {
    let Segmentation::Manual(ranges) = segmentation else {
        return Ok(AxisMap::default());
    };
    AxisMap::try_from_fn(|axis| {
        let Some(ranges) = &ranges[axis] else {
            return Ok(None);
        };
        let invalid =
            |message: String| FitError::InvalidSettings(format!("segments.{axis}: {message}"));
        if ranges.is_empty() {
            return Err(invalid("needs at least one range".into()));
        }
        let mut knots = Vec::with_capacity(ranges.len() * 2);
        for (i, [lo, hi]) in ranges.iter().enumerate() {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(invalid(format!(
                    "range {i} [{lo}, {hi}] must be two finite numbers, low before high"
                )));
            }
            knots.extend([*lo, *hi]);
        }
        knots.sort_by(f64::total_cmp);
        knots.dedup();
        Ok(Some(knots))
    })
}

fn check_settings(settings: &FitSettings) -> Result<(), FitError> {
    if settings.min_steps_per_segment < 2 {
        return Err(FitError::InvalidSettings(
            "min_steps_per_segment must be at least 2 (a line needs two steps)".into(),
        ));
    }
    if settings.max_segments == Some(0) {
        return Err(FitError::InvalidSettings(
            "max_segments must be at least 1".into(),
        ));
    }
    Ok(())
}

fn check_steps(steps: &[Step]) -> Result<(), FitError> {
    for s in steps {
        let bad = |field| {
            Err(FitError::NonFiniteStep {
                axis: s.axis,
                rate_dps: s.rate_dps,
                field,
            })
        };
        if !s.rate_dps.is_finite() {
            return bad("rate_dps");
        }
        // One sample has no spread: its step's weight (1 / variance) would be the variance
        // floor's, a million million times any real step's.
        if s.count < 2 {
            return Err(FitError::TooFewSamples {
                axis: s.axis,
                rate_dps: s.rate_dps,
                count: s.count,
            });
        }
        if s.mean.iter().any(|v| !v.is_finite()) {
            return bad("mean");
        }
        if s.covariance.iter().flatten().any(|v| !v.is_finite()) {
            return bad("covariance");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::error::CoefficientError;
    use crate::calib::metrics::evaluate;
    use crate::calib::simulator::{DeviceModel, SessionPlan, simulate};
    use crate::calib::steps::from_samples;

    fn paper_steps(samples_per_step: usize) -> Vec<Step> {
        let plan = SessionPlan {
            samples_per_step,
            ..SessionPlan::default()
        };
        from_samples(simulate(&DeviceModel::paper(), &plan))
    }

    #[test]
    fn a_session_with_no_spread_fits_to_a_set_that_reads_back_as_itself() {
        // Steps whose samples are all the same: a logger that writes step means, or a
        // noise-free simulation written to five decimals. The noise floor is 0, so a jump's size
        // over it has no finite value; before, it was written as `null` where readers expect a
        // number, and the stored set was refused on every fetch.
        let mut steps = paper_steps(20);
        for step in &mut steps {
            step.covariance = [[0.0; 3]; 3];
        }
        let set = fit(&steps, &FitSettings::default()).unwrap().coefficients;
        let jumps: Vec<&Jump> = Axis::ALL
            .iter()
            .flat_map(|&a| &set.metrics.axes[a].jumps)
            .collect();
        assert!(!jumps.is_empty(), "the test needs a set with jumps");
        for axis in Axis::ALL {
            assert_eq!(set.metrics.axes[axis].errors.noise_floor_dps, 0.0);
        }
        assert!(
            jumps.iter().all(|j| j.size_over_noise.is_none()),
            "{jumps:?}"
        );
        let json = serde_json::to_string(&set).unwrap();
        let back: CoefficientSet = serde_json::from_str(&json).unwrap();
        assert_eq!(back, set);
        back.validate().unwrap();
    }

    #[test]
    fn a_noisy_session_gives_every_jump_its_size_over_the_noise() {
        // Table 2 read literally jumps at the uncovered range, so the fit keeps jumps.
        let scenario = crate::calib::simulator::DeviceClass::Table2Literal.scenario(1);
        let steps = from_samples(simulate(&scenario.device, &scenario.session(1)));
        let set = fit(&steps, &FitSettings::default()).unwrap().coefficients;
        let mut jumps = 0;
        for axis in Axis::ALL {
            let m = &set.metrics.axes[axis];
            for j in &m.jumps {
                assert_eq!(
                    j.size_over_noise,
                    Some(j.size_dps.abs() / m.errors.noise_floor_dps)
                );
                jumps += 1;
            }
        }
        assert!(jumps > 0, "the test needs a set with jumps");
    }

    #[test]
    fn a_step_of_one_sample_is_refused_by_name() {
        let mut steps = paper_steps(20);
        steps[7].count = 1;
        steps[7].covariance = [[0.0; 3]; 3];
        let (axis, rate_dps) = (steps[7].axis, steps[7].rate_dps);
        assert_eq!(
            fit(&steps, &FitSettings::default()),
            Err(FitError::TooFewSamples {
                axis,
                rate_dps,
                count: 1
            })
        );
    }

    #[test]
    fn a_set_that_json_cannot_carry_is_named_where() {
        let good = fit(&paper_steps(20), &FitSettings::default())
            .unwrap()
            .coefficients;
        good.check_round_trip().unwrap();

        let mut bad = good.clone();
        bad.metrics.axes.y.errors.reduction_pct = f64::NAN;
        let error = bad.check_round_trip().unwrap_err();
        // serde's flattened `AxisErrors` are read as one map: the path stops at the axis.
        assert_eq!(error.field, "metrics.axes.y", "{error:?}");
        assert!(error.message.contains("not a finite number"), "{error:?}");

        let mut bad = good.clone();
        bad.bias[1] = f64::NEG_INFINITY;
        assert_eq!(bad.check_round_trip().unwrap_err().field, "bias[1]");

        let mut bad = good.clone();
        bad.metrics.axes.x.cv_rms_stage2_dps = Some(f64::INFINITY);
        assert!(matches!(
            bad.check_round_trip(),
            Err(CoefficientError { message, .. }) if message.contains("not a finite number")
        ));
    }

    #[test]
    fn steps_of_three_samples_give_a_curve_near_the_truth() {
        // Each step mean carries noise 0.1 / sqrt(3) = 0.058 deg/s; a curve of about ten
        // parameters over 61 steps is then off the truth by about 0.058 * sqrt(10 / 61) = 0.023
        // RMS, and the RMS over 9 axes of such curves scatters by about 1 / sqrt(2 * 9 * 10) =
        // 7%. 0.032 (1.4x) leaves room for the model's own misfit of the Table 2 curve.
        // Measured: 0.027 with moderated variances; 0.037 with each step's own, a chi-square
        // of 2 degrees of freedom (0.027-0.048 an axis, against 0.023-0.036).
        let device = DeviceModel::paper();
        let truth = from_samples(simulate(
            &device,
            &SessionPlan {
                samples_per_step: 2,
                noise_dps: 0.0,
                ..SessionPlan::default()
            },
        ));
        let mut squares = Vec::new();
        for seed in 1..=3 {
            let plan = SessionPlan {
                samples_per_step: 3,
                seed,
                ..SessionPlan::default()
            };
            let steps = from_samples(simulate(&device, &plan));
            let set = fit(&steps, &FitSettings::default()).unwrap().coefficients;
            let off = evaluate(&set.correction(), &truth);
            squares.extend(off.axes.iter().map(|(_, e)| e.rms_stage2_dps.powi(2)));
        }
        let rms = (squares.iter().sum::<f64>() / squares.len() as f64).sqrt();
        assert!(rms < 0.032, "{rms}: {squares:?}");
    }
}
