//! Readable reports, laid out like the paper's Tables 1-3.

use crate::calib::axis::Axis;
use crate::calib::coefficients::CoefficientSet;
use crate::calib::metrics::{AxisErrors, SessionMetrics};
use crate::ingest::ParsedSession;
use std::fmt::Write;

fn optional(value: Option<f64>, decimals: usize) -> String {
    value.map_or_else(|| "-".to_string(), |v| format!("{v:.decimals$}"))
}

fn bound(value: Option<f64>) -> String {
    value.map_or_else(|| "unbounded".to_string(), |v| format!("{v:.3}"))
}

fn session_line(out: &mut String, session: &ParsedSession) {
    let _ = writeln!(
        out,
        "Session: {} steps, {} samples",
        session.steps.len(),
        session.rows
    );
}

fn errors_table(out: &mut String, rows: impl Iterator<Item = (Axis, AxisErrors, Option<f64>)>) {
    let _ = writeln!(
        out,
        "  axis  steps   raw RMS  stage-1 RMS  stage-2 RMS  reduction  noise floor  CV stage-2  NL st.1  NL st.2  asym raw  asym st.2"
    );
    let _ = writeln!(
        out,
        "                (deg/s)      (deg/s)      (deg/s)        (%)      (deg/s)     (deg/s)    (ppm)    (ppm)     (ppm)      (ppm)"
    );
    for (axis, e, cv) in rows {
        let _ = writeln!(
            out,
            "  {axis:<4}  {:>5}  {:>8.4}  {:>11.4}  {:>11.4}  {:>9.2}  {:>11.4}  {:>10}  {:>7.0}  {:>7.0}  {:>8}  {:>9}",
            e.steps,
            e.rms_raw_dps,
            e.rms_stage1_dps,
            e.rms_stage2_dps,
            e.reduction_pct,
            e.noise_floor_dps,
            optional(cv, 4),
            e.nonlinearity_stage1_ppm,
            e.nonlinearity_stage2_ppm,
            optional(e.asymmetry_raw_ppm, 0),
            optional(e.asymmetry_stage2_ppm, 0),
        );
    }
}

/// The report of `gyrocal fit`.
pub fn fit(set: &CoefficientSet, session: &ParsedSession) -> String {
    let mut out = String::new();
    let m = &set.metrics;
    session_line(&mut out, session);
    let _ = writeln!(out, "Algorithm: {}\n", set.algorithm_version);
    let _ = writeln!(
        out,
        "Stage 1: bias and scale/misalignment, raw = bias + M * true (cf. Table 1, Eq. (8))"
    );
    let _ = writeln!(
        out,
        "  {} steps used{}, condition number {:.3}",
        m.stage1.steps_used,
        set.settings
            .linear_range_dps
            .map_or(String::new(), |r| format!(" (|rate| <= {r} deg/s)")),
        m.stage1.condition_number
    );
    let _ = writeln!(
        out,
        "  axis  bias (deg/s)    M[axis][x]      M[axis][y]      M[axis][z]"
    );
    for axis in Axis::ALL {
        let a = axis.index();
        let row = set.matrix[a];
        let _ = writeln!(
            out,
            "  {axis:<4}  {:>12.9}  {:>14.9}  {:>14.9}  {:>14.9}",
            set.bias[a], row[0], row[1], row[2]
        );
    }
    let _ = writeln!(
        out,
        "\nStage 2: dynamic compensation, out = v - (k*v + b) (cf. Table 2)"
    );
    for (axis, segments) in set.segments.iter() {
        let a = &m.axes[axis];
        let range = &set.calibrated_range[axis];
        let _ = writeln!(
            out,
            "  axis {axis}: {} segments over [{:.3}, {:.3}] deg/s, largest jump {:.2e} deg/s{}, {}",
            segments.len(),
            range.lo,
            range.hi,
            a.max_jump_dps,
            if a.jumps_within_noise {
                " (within noise)"
            } else {
                " (ABOVE the noise of a step mean)"
            },
            if a.monotonic {
                "monotonic"
            } else {
                "NOT monotonic"
            },
        );
        let _ = writeln!(
            out,
            "     #  from (deg/s)   to (deg/s)             k            b"
        );
        for (i, s) in segments.iter().enumerate() {
            let _ = writeln!(
                out,
                "    {:>2}  {:>11}  {:>11}  {:>12.6}  {:>11.6}",
                i + 1,
                bound(s.lo),
                bound(s.hi),
                s.k,
                s.b
            );
        }
    }
    let _ = writeln!(
        out,
        "\nRoot mean square errors over step means (cf. Table 3)"
    );
    errors_table(
        &mut out,
        m.axes
            .iter()
            .map(|(axis, a)| (axis, a.errors.clone(), a.cv_rms_stage2_dps)),
    );
    out
}

/// The report of `gyrocal evaluate`.
pub fn evaluation(evaluation: &SessionMetrics, session: &ParsedSession) -> String {
    let mut out = String::new();
    session_line(&mut out, session);
    let _ = writeln!(
        out,
        "\nRoot mean square errors over step means of this session (held out from the fit)"
    );
    errors_table(
        &mut out,
        evaluation
            .axes
            .iter()
            .map(|(axis, e)| (axis, e.clone(), None)),
    );
    out
}
