use super::scale_factor::asymmetry_ppm;
use super::{AxisErrors, SessionMetrics, StepRow};
use crate::calib::axis::Axis;
use crate::calib::axis_map::AxisMap;
use crate::calib::correction::Correction;
use crate::calib::steps::Step;

/// Judges a correction on the steps of a session.
pub fn evaluate(correction: &Correction<'_>, steps: &[Step]) -> SessionMetrics {
    let rows: Vec<StepRow> = steps.iter().map(|s| row(correction, s)).collect();
    let axes = AxisMap::from_fn(|axis| {
        let on_axis: Vec<(&Step, &StepRow)> = steps
            .iter()
            .zip(&rows)
            .filter(|(s, _)| s.axis == axis)
            .collect();
        axis_errors(correction, axis, &on_axis)
    });
    SessionMetrics { axes, steps: rows }
}

fn row(correction: &Correction<'_>, step: &Step) -> StepRow {
    let a = step.axis.index();
    let v = correction.stage1(step.mean);
    let out = correction.stage2(step.axis, v[a]);
    StepRow {
        axis: step.axis,
        rate_dps: step.rate_dps,
        count: step.count,
        mean: step.mean,
        std: [0, 1, 2].map(|i| step.covariance[i][i].max(0.0).sqrt()),
        stage1_dps: v[a],
        error_raw_dps: step.mean[a] - step.rate_dps,
        error_stage1_dps: v[a] - step.rate_dps,
        error_stage2_dps: out - step.rate_dps,
    }
}

/// Root mean square of the values, 0 for none.
pub(crate) fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    if n == 0 { 0.0 } else { (sum / n as f64).sqrt() }
}

fn axis_errors(correction: &Correction<'_>, axis: Axis, steps: &[(&Step, &StepRow)]) -> AxisErrors {
    let full_scale_dps = steps
        .iter()
        .map(|(s, _)| s.rate_dps.abs())
        .fold(0.0, f64::max);
    let rms_stage1_dps = rms(steps.iter().map(|(_, r)| r.error_stage1_dps));
    let rms_stage2_dps = rms(steps.iter().map(|(_, r)| r.error_stage2_dps));
    let noise_floor_dps = rms(steps.iter().map(|(s, _)| {
        correction
            .stage1_variance(axis, &s.mean_covariance())
            .max(0.0)
            .sqrt()
    }));
    let max_abs =
        |f: fn(&StepRow) -> f64| steps.iter().map(|(_, r)| f(r).abs()).fold(0.0, f64::max);
    let ppm = |max: f64| {
        if full_scale_dps > 0.0 {
            max / full_scale_dps * 1e6
        } else {
            0.0
        }
    };
    let a = axis.index();
    let raw: Vec<(f64, f64)> = steps.iter().map(|(s, _)| (s.rate_dps, s.mean[a])).collect();
    let corrected: Vec<(f64, f64)> = steps
        .iter()
        .map(|(s, r)| (s.rate_dps, s.rate_dps + r.error_stage2_dps))
        .collect();
    AxisErrors {
        steps: steps.len(),
        full_scale_dps,
        rms_raw_dps: rms(steps.iter().map(|(_, r)| r.error_raw_dps)),
        rms_stage1_dps,
        rms_stage2_dps,
        reduction_pct: if rms_stage1_dps > 0.0 {
            100.0 * (1.0 - rms_stage2_dps / rms_stage1_dps)
        } else {
            0.0
        },
        noise_floor_dps,
        nonlinearity_stage1_ppm: ppm(max_abs(|r| r.error_stage1_dps)),
        nonlinearity_stage2_ppm: ppm(max_abs(|r| r.error_stage2_dps)),
        asymmetry_raw_ppm: asymmetry_ppm(&raw),
        asymmetry_stage2_ppm: asymmetry_ppm(&corrected),
    }
}
