//! Acceptance limits of a device model and the judgement of a fit against them. Pure math: a
//! coefficient set's per-axis figures compared with the limits, each failure a [`Violation`]
//! with a sentence naming axis, figure, value and limit.
//!
//! Every limit is optional; with none set every fit passes. A figure that is not a number (NaN)
//! fails any limit on it.

use super::axis::Axis;
use super::coefficients::CoefficientSet;
use serde::{Deserialize, Serialize};

/// The limits of one device model; each applies to every axis.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Largest stage-2 RMS error, deg/s.
    pub max_rms_stage2_dps: Option<f64>,
    /// Largest |bias|, deg/s.
    pub max_abs_bias_dps: Option<f64>,
    /// Smallest scale factor (output per input, e.g. 0.98).
    pub min_scale_factor: Option<f64>,
    /// Largest scale factor (e.g. 1.02).
    pub max_scale_factor: Option<f64>,
    /// Largest stage-2 scale-factor nonlinearity, ppm of full scale.
    pub max_nonlinearity_ppm: Option<f64>,
    /// Smallest reduction of the RMS error by stage 2, percent.
    pub min_reduction_pct: Option<f64>,
}

impl Limits {
    /// Checks the limits themselves: finite, non-negative where a magnitude, min <= max.
    pub fn validate(&self) -> Result<(), String> {
        let named = [
            ("max_rms_stage2_dps", self.max_rms_stage2_dps, true),
            ("max_abs_bias_dps", self.max_abs_bias_dps, true),
            ("min_scale_factor", self.min_scale_factor, true),
            ("max_scale_factor", self.max_scale_factor, true),
            ("max_nonlinearity_ppm", self.max_nonlinearity_ppm, true),
            ("min_reduction_pct", self.min_reduction_pct, false),
        ];
        for (name, value, non_negative) in named {
            if let Some(v) = value {
                if !v.is_finite() {
                    return Err(format!("{name} must be a finite number"));
                }
                if non_negative && v < 0.0 {
                    return Err(format!("{name} must not be negative"));
                }
            }
        }
        if let (Some(lo), Some(hi)) = (self.min_scale_factor, self.max_scale_factor)
            && lo > hi
        {
            return Err(format!(
                "min_scale_factor {lo} is larger than max_scale_factor {hi}"
            ));
        }
        Ok(())
    }
}

/// One failed limit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Violation {
    pub axis: Axis,
    /// The limit's name, e.g. `max_rms_stage2_dps`.
    pub limit_name: String,
    pub value: f64,
    pub limit: f64,
    /// E.g. "axis x: stage-2 RMS 0.25 deg/s is above the limit 0.2 deg/s".
    pub reason: String,
}

/// The limits `set` breaks, axis by axis (empty: it passes).
pub fn evaluate(set: &CoefficientSet, limits: &Limits) -> Vec<Violation> {
    let mut out = Vec::new();
    for (axis, m) in set.metrics.axes.iter() {
        // (limit name, figure, unit, value, limit, whether the limit is a maximum)
        type Check<'a> = (&'a str, &'a str, &'a str, f64, Option<f64>, bool);
        let checks: [Check; 6] = [
            (
                "max_rms_stage2_dps",
                "stage-2 RMS",
                " deg/s",
                m.errors.rms_stage2_dps,
                limits.max_rms_stage2_dps,
                true,
            ),
            (
                "max_abs_bias_dps",
                "|bias|",
                " deg/s",
                m.bias_dps.abs(),
                limits.max_abs_bias_dps,
                true,
            ),
            (
                "min_scale_factor",
                "scale factor",
                "",
                m.scale_factor,
                limits.min_scale_factor,
                false,
            ),
            (
                "max_scale_factor",
                "scale factor",
                "",
                m.scale_factor,
                limits.max_scale_factor,
                true,
            ),
            (
                "max_nonlinearity_ppm",
                "stage-2 nonlinearity",
                " ppm",
                m.errors.nonlinearity_stage2_ppm,
                limits.max_nonlinearity_ppm,
                true,
            ),
            (
                "min_reduction_pct",
                "stage-2 reduction",
                " %",
                m.errors.reduction_pct,
                limits.min_reduction_pct,
                false,
            ),
        ];
        for (name, figure, unit, value, limit, is_max) in checks {
            let Some(limit) = limit else { continue };
            // Written so that NaN fails.
            let ok = if is_max {
                value <= limit
            } else {
                value >= limit
            };
            if !ok {
                let side = if is_max { "above" } else { "below" };
                out.push(Violation {
                    axis,
                    limit_name: name.to_string(),
                    value,
                    limit,
                    reason: format!(
                        "axis {axis}: {figure} {value}{unit} is {side} the limit {limit}{unit} ({name})"
                    ),
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::fit::fit;
    use crate::calib::settings::FitSettings;
    use crate::calib::simulator::{DeviceModel, SessionPlan, simulate};
    use crate::calib::steps::from_samples;

    /// A real fit of the paper's device, with its figures then set to round numbers.
    fn set() -> CoefficientSet {
        let plan = SessionPlan {
            samples_per_step: 50,
            ..SessionPlan::default()
        };
        let steps = from_samples(simulate(&DeviceModel::paper(), &plan));
        let mut set = fit(&steps, &FitSettings::default()).unwrap().coefficients;
        for axis in Axis::ALL {
            let m = &mut set.metrics.axes[axis];
            m.errors.rms_stage2_dps = 0.1;
            m.bias_dps = -0.5;
            m.scale_factor = 1.01;
            m.errors.nonlinearity_stage2_ppm = 300.0;
            m.errors.reduction_pct = 50.0;
        }
        set
    }

    #[test]
    fn no_limits_accept_every_fit() {
        assert!(evaluate(&set(), &Limits::default()).is_empty());
    }

    #[test]
    fn a_fit_inside_every_limit_passes_and_limits_are_inclusive() {
        let limits = Limits {
            max_rms_stage2_dps: Some(0.1),
            max_abs_bias_dps: Some(0.5),
            min_scale_factor: Some(1.01),
            max_scale_factor: Some(1.01),
            max_nonlinearity_ppm: Some(300.0),
            min_reduction_pct: Some(50.0),
        };
        assert_eq!(evaluate(&set(), &limits), []);
    }

    #[test]
    fn each_broken_limit_is_one_violation_per_axis_naming_axis_figure_value_and_limit() {
        let mut s = set();
        s.metrics.axes[Axis::Y].errors.rms_stage2_dps = 0.25;
        let limits = Limits {
            max_rms_stage2_dps: Some(0.2),
            ..Limits::default()
        };
        let v = evaluate(&s, &limits);
        assert_eq!(v.len(), 1);
        assert_eq!(v[0].axis, Axis::Y);
        assert_eq!(
            v[0].reason,
            "axis y: stage-2 RMS 0.25 deg/s is above the limit 0.2 deg/s (max_rms_stage2_dps)"
        );
        let limits = Limits {
            max_abs_bias_dps: Some(0.4),
            min_scale_factor: Some(1.02),
            max_nonlinearity_ppm: Some(100.0),
            min_reduction_pct: Some(60.0),
            ..Limits::default()
        };
        let v = evaluate(&s, &limits);
        assert_eq!(v.len(), 12, "{v:?}");
        assert!(v.iter().any(|x| x.reason
            == "axis z: |bias| 0.5 deg/s is above the limit 0.4 deg/s (max_abs_bias_dps)"));
        assert!(
            v.iter().any(|x| x.reason
                == "axis x: scale factor 1.01 is below the limit 1.02 (min_scale_factor)")
        );
        assert!(v.iter().any(|x| x.reason
            == "axis x: stage-2 reduction 50 % is below the limit 60 % (min_reduction_pct)"));
    }

    #[test]
    fn a_figure_that_is_not_a_number_fails_its_limit() {
        let mut s = set();
        s.metrics.axes[Axis::X].errors.rms_stage2_dps = f64::NAN;
        let limits = Limits {
            max_rms_stage2_dps: Some(1.0),
            ..Limits::default()
        };
        assert_eq!(evaluate(&s, &limits).len(), 1);
    }

    #[test]
    fn limits_must_be_finite_non_negative_and_ordered() {
        let bad = [
            Limits {
                max_rms_stage2_dps: Some(f64::INFINITY),
                ..Limits::default()
            },
            Limits {
                max_abs_bias_dps: Some(-1.0),
                ..Limits::default()
            },
            Limits {
                min_scale_factor: Some(1.1),
                max_scale_factor: Some(0.9),
                ..Limits::default()
            },
        ];
        for l in bad {
            assert!(l.validate().is_err(), "{l:?}");
        }
        assert!(Limits::default().validate().is_ok());
    }
}
