//! The synthetic device: what a gyro outputs for a true rate, before noise and quantisation.

use super::error::{SimulatorError, check};
use super::nonlinearity::{NonlinearTerm, Nonlinearity};
use super::paper::{TABLE1_BIAS_DPS, TABLE1_M, table2_curve};
use super::rng::Xoshiro256StarStar;
use crate::calib::axis::Axis;
use serde::{Deserialize, Serialize};

/// The temperature at which `bias_dps` holds; the bias drifts by `bias_tempco_dps_per_c` per
/// degree away from it.
pub const BIAS_REFERENCE_TEMP_C: f64 = 25.0;

/// Substream of [`DeviceModel::random`]'s seed, distinct from the session's noise streams.
const DEVICE_STREAM: u64 = 1;

/// A three-axis gyro: `raw = bias(T) + M * (w + n(w))` (see the module documentation of
/// [`crate::calib::simulator`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DeviceModel {
    /// Zero-rate output at [`BIAS_REFERENCE_TEMP_C`], deg/s.
    pub bias_dps: [f64; 3],
    /// Scale and misalignment, row-major: `m[i][j]` is output axis `i`'s response to a true rate
    /// on axis `j`.
    pub m: [[f64; 3]; 3],
    /// Nonlinearity of each axis, applied to that axis's own true rate.
    pub nonlinearity: [Nonlinearity; 3],
    /// Bias drift with temperature, deg/s per °C.
    #[serde(default)]
    pub bias_tempco_dps_per_c: [f64; 3],
}

impl DeviceModel {
    /// The paper's device: Table 1 bias and matrix, the Table 2 error curve on every axis (the
    /// paper gives one curve; using it on all three axes is ours).
    pub fn paper() -> Self {
        let curve = Nonlinearity::new(vec![NonlinearTerm::Curve {
            knots: table2_curve(),
        }]);
        Self {
            nonlinearity: [curve.clone(), curve.clone(), curve],
            ..Self::paper_linear()
        }
    }

    /// Table 1 only: a device that stage 1 calibrates perfectly.
    pub fn paper_linear() -> Self {
        Self {
            bias_dps: TABLE1_BIAS_DPS,
            m: TABLE1_M,
            nonlinearity: Default::default(),
            bias_tempco_dps_per_c: [0.0; 3],
        }
    }

    /// A plausible MEMS gyro drawn from `seed`: bias within ±0.5 deg/s, scale 0.97..1.03,
    /// misalignment/cross-axis terms within ±0.003, no temperature drift, and on each axis each
    /// kind of nonlinearity (cubic, saturation, asymmetry, zero step) present with probability
    /// 1/2. The nonlinear terms are sized by their error at 300 deg/s (cubic ≤ 0.35, saturation
    /// loss ≤ 0.3, asymmetry ≤ 0.15, zero step ≤ 0.02 per side) so an axis's total stays below
    /// 1 deg/s there, the size of the paper's measured errors.
    pub fn random(seed: u64) -> Self {
        let mut rng = Xoshiro256StarStar::for_stream(seed, DEVICE_STREAM);
        let linear = Self::random_linear(&mut rng);
        let nonlinearity = [(); 3].map(|_| random_nonlinearity(&mut rng));
        Self {
            nonlinearity,
            ..linear
        }
    }

    /// A linear device drawn from `rng` as [`DeviceModel::random`] draws its bias and matrix.
    pub(super) fn random_linear(rng: &mut Xoshiro256StarStar) -> Self {
        let bias_dps = [(); 3].map(|_| rng.uniform(-0.5, 0.5));
        let mut m = [[0.0; 3]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, cell) in row.iter_mut().enumerate() {
                *cell = if i == j {
                    rng.uniform(0.97, 1.03)
                } else {
                    rng.uniform(-0.003, 0.003)
                };
            }
        }
        Self {
            bias_dps,
            m,
            nonlinearity: Default::default(),
            bias_tempco_dps_per_c: [0.0; 3],
        }
    }

    /// The noise-free raw output for the true rate vector `w` at the bias reference temperature,
    /// before quantisation: `bias + M * (w + n(w))`.
    pub fn true_output(&self, w: [f64; 3]) -> [f64; 3] {
        self.output_at(w, BIAS_REFERENCE_TEMP_C)
    }

    /// As [`true_output`](Self::true_output), at unit temperature `temp_c`.
    pub fn output_at(&self, w: [f64; 3], temp_c: f64) -> [f64; 3] {
        let perturbed: [f64; 3] = std::array::from_fn(|j| w[j] + self.nonlinearity[j].error(w[j]));
        let bias = self.bias_at(temp_c);
        std::array::from_fn(|i| {
            bias[i]
                + self.m[i][0] * perturbed[0]
                + self.m[i][1] * perturbed[1]
                + self.m[i][2] * perturbed[2]
        })
    }

    /// The bias at unit temperature `temp_c`.
    pub fn bias_at(&self, temp_c: f64) -> [f64; 3] {
        let dt = temp_c - BIAS_REFERENCE_TEMP_C;
        std::array::from_fn(|i| self.bias_dps[i] + self.bias_tempco_dps_per_c[i] * dt)
    }

    /// The error `n_a(w)` that remains on axis `a` after a perfect stage-1 correction.
    pub fn error_curve(&self, axis: Axis, w: f64) -> f64 {
        self.nonlinearity[axis.index()].error(w)
    }

    /// Rejects non-finite coefficients and non-physical nonlinearity parameters, as a device
    /// loaded from JSON may have.
    pub fn validate(&self) -> Result<(), SimulatorError> {
        let finite = |v: f64| v.is_finite();
        for axis in Axis::ALL {
            let i = axis.index();
            check(
                || format!("bias_dps[{axis}]"),
                self.bias_dps[i],
                "finite",
                finite,
            )?;
            check(
                || format!("bias_tempco_dps_per_c[{axis}]"),
                self.bias_tempco_dps_per_c[i],
                "finite",
                finite,
            )?;
            for (j, value) in self.m[i].iter().enumerate() {
                check(|| format!("m[{i}][{j}]"), *value, "finite", finite)?;
            }
            self.nonlinearity[i].validate(&format!("axis {axis}"))?;
        }
        Ok(())
    }
}

fn random_nonlinearity(rng: &mut Xoshiro256StarStar) -> Nonlinearity {
    const REFERENCE_DPS: f64 = 300.0;
    let mut terms = Vec::new();
    let signed = |rng: &mut Xoshiro256StarStar, lo: f64, hi: f64| {
        let magnitude = rng.uniform(lo, hi);
        if rng.next_u64() >> 63 == 0 {
            magnitude
        } else {
            -magnitude
        }
    };
    if rng.next_f64() < 0.5 {
        let at_reference = signed(rng, 0.05, 0.35);
        terms.push(NonlinearTerm::Cubic {
            c3: at_reference / REFERENCE_DPS.powi(3),
        });
    }
    if rng.next_f64() < 0.5 {
        let softness = rng.uniform(0.5, 1.0);
        let loss = rng.uniform(0.05, 0.3);
        // Invert the saturation error at the reference rate for the full scale that loses
        // exactly `loss` there: out/w = (1 + r^p)^(-1/p) with r = w/fs.
        let p = 2.0 / softness;
        let r = ((1.0 - loss / REFERENCE_DPS).powf(-p) - 1.0).powf(1.0 / p);
        terms.push(NonlinearTerm::Saturation {
            full_scale_dps: REFERENCE_DPS / r,
            softness,
        });
    }
    if rng.next_f64() < 0.5 {
        terms.push(NonlinearTerm::Asymmetry {
            positive: rng.uniform(-5e-4, 5e-4),
            negative: rng.uniform(-5e-4, 5e-4),
        });
    }
    if rng.next_f64() < 0.5 {
        terms.push(NonlinearTerm::ZeroStep {
            size_dps: signed(rng, 0.005, 0.04),
        });
    }
    Nonlinearity::new(terms)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Vector3};

    fn axis_rate(axis: Axis, rate: f64) -> [f64; 3] {
        let mut w = [0.0; 3];
        w[axis.index()] = rate;
        w
    }

    /// Stage 1 as gyrocal defines it: `v = M^-1 (raw - bias)`.
    fn stage1(device: &DeviceModel, raw: [f64; 3]) -> [f64; 3] {
        let m = Matrix3::from_fn(|i, j| device.m[i][j]);
        let d = Vector3::from_fn(|i, _| raw[i] - device.bias_dps[i]);
        let v = m.lu().solve(&d).expect("M is well conditioned");
        [v[0], v[1], v[2]]
    }

    #[test]
    fn paper_device_has_the_table1_coefficients_and_table2_curve() {
        let device = DeviceModel::paper();
        assert_eq!(device.bias_dps, TABLE1_BIAS_DPS);
        assert_eq!(device.m, TABLE1_M);
        let curve = table2_curve();
        for axis in Axis::ALL {
            for w in [-300.0, -135.0, 0.0, 42.0, 280.0] {
                assert_eq!(device.error_curve(axis, w), curve.value(w));
            }
        }
        assert!(
            DeviceModel::paper_linear()
                .nonlinearity
                .iter()
                .all(|n| n.terms.is_empty())
        );
    }

    #[test]
    fn linear_device_output_is_bias_plus_m_times_rate() {
        let device = DeviceModel::paper_linear();
        let w = [120.0, -40.0, 7.5];
        let out = device.true_output(w);
        for (i, &out_i) in out.iter().enumerate() {
            let expected = TABLE1_BIAS_DPS[i] + (0..3).map(|j| TABLE1_M[i][j] * w[j]).sum::<f64>();
            assert!((out_i - expected).abs() < 1e-12);
        }
        // Row-major convention: a rate on x alone shows on y through m[1][0].
        let x_only = device.true_output([100.0, 0.0, 0.0]);
        assert!((x_only[1] - (TABLE1_BIAS_DPS[1] + 100.0 * TABLE1_M[1][0])).abs() < 1e-12);
    }

    #[test]
    fn perfect_stage1_correction_leaves_exactly_the_error_curve() {
        for device in [DeviceModel::paper(), DeviceModel::random(9)] {
            for axis in Axis::ALL {
                for rate in [-300.0, -170.0, -20.0, 0.0, 30.0, 125.0, 300.0] {
                    let v = stage1(&device, device.true_output(axis_rate(axis, rate)));
                    let w = axis_rate(axis, rate);
                    for (i, &v_i) in v.iter().enumerate() {
                        // Every axis keeps its own error, the still ones too: n_i(0) is not 0
                        // for the Table 2 curve (its bridge over [-50, 60] passes -0.011 there).
                        let expected = w[i] + device.error_curve(Axis::ALL[i], w[i]);
                        // Rounding of the solve: ~1e-16 relative to rates of 300.
                        assert!((v_i - expected).abs() < 1e-11, "{axis} {rate}: {v:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn bias_drifts_with_temperature_by_the_coefficient() {
        let device = DeviceModel {
            bias_tempco_dps_per_c: [0.01, -0.02, 0.0],
            ..DeviceModel::paper()
        };
        assert_eq!(device.bias_at(BIAS_REFERENCE_TEMP_C), device.bias_dps);
        let warm = device.output_at([0.0; 3], BIAS_REFERENCE_TEMP_C + 10.0);
        let cold = device.true_output([0.0; 3]);
        assert!((warm[0] - cold[0] - 0.1).abs() < 1e-12);
        assert!((warm[1] - cold[1] + 0.2).abs() < 1e-12);
        assert_eq!(warm[2], cold[2]);
    }

    #[test]
    fn random_devices_are_deterministic_and_differ_by_seed() {
        assert_eq!(DeviceModel::random(5), DeviceModel::random(5));
        assert_ne!(DeviceModel::random(5), DeviceModel::random(6));
    }

    #[test]
    fn random_devices_stay_physically_plausible() {
        let mut kinds_seen = [false; 4];
        for seed in 0..300 {
            let device = DeviceModel::random(seed);
            device.validate().unwrap();
            for i in 0..3 {
                assert!(device.bias_dps[i].abs() <= 0.5);
                for j in 0..3 {
                    let c = device.m[i][j];
                    if i == j {
                        assert!((0.97..=1.03).contains(&c));
                    } else {
                        assert!(c.abs() <= 0.003);
                    }
                }
                for w in [-300.0, -150.0, -1.0, 1.0, 150.0, 300.0] {
                    assert!(device.nonlinearity[i].error(w).abs() < 1.0, "seed {seed}");
                }
                for term in &device.nonlinearity[i].terms {
                    let kind = match term {
                        NonlinearTerm::Cubic { .. } => 0,
                        NonlinearTerm::Saturation { .. } => 1,
                        NonlinearTerm::Asymmetry { .. } => 2,
                        NonlinearTerm::ZeroStep { .. } => 3,
                        other => unreachable!("random devices draw no {other:?}"),
                    };
                    kinds_seen[kind] = true;
                }
            }
        }
        assert_eq!(kinds_seen, [true; 4]);
    }

    #[test]
    fn random_saturation_loses_the_drawn_amount_at_300() {
        // The inversion in random_nonlinearity must land inside the drawn loss range.
        for seed in 0..200 {
            for nl in DeviceModel::random(seed).nonlinearity {
                for term in nl.terms {
                    if let NonlinearTerm::Saturation { .. } = term {
                        let loss = -term.error(300.0);
                        assert!((0.05 - 1e-9..=0.3 + 1e-9).contains(&loss), "{loss}");
                    }
                }
            }
        }
    }

    #[test]
    fn device_round_trips_through_json() {
        for device in [DeviceModel::paper(), DeviceModel::random(3)] {
            let json = serde_json::to_string(&device).unwrap();
            let back: DeviceModel = serde_json::from_str(&json).unwrap();
            // serde_json's default float parser may land one ulp off the printed shortest
            // representation (its `float_roundtrip` feature, not enabled in gyrocal, is exact),
            // so coefficients are compared to 2 ulps; the structure must match exactly.
            let close = |a: f64, b: f64| (a - b).abs() <= 2.0 * f64::EPSILON * a.abs().max(1e-300);
            for i in 0..3 {
                assert!(close(back.bias_dps[i], device.bias_dps[i]));
                for j in 0..3 {
                    assert!(close(back.m[i][j], device.m[i][j]));
                }
                assert_eq!(
                    back.nonlinearity[i].terms.len(),
                    device.nonlinearity[i].terms.len()
                );
                for w in [-300.0, -40.0, 0.0, 1.0, 77.0, 300.0] {
                    let (a, b) = (
                        back.nonlinearity[i].error(w),
                        device.nonlinearity[i].error(w),
                    );
                    assert!((a - b).abs() <= 1e-15, "{a} {b}");
                }
            }
        }
        // The temperature coefficient may be left out of a hand-written device.
        let json =
            r#"{"bias_dps":[0,0,0],"m":[[1,0,0],[0,1,0],[0,0,1]],"nonlinearity":[[],[],[]]}"#;
        let device: DeviceModel = serde_json::from_str(json).unwrap();
        assert_eq!(device.bias_tempco_dps_per_c, [0.0; 3]);
    }

    #[test]
    fn validation_names_the_bad_coefficient() {
        let mut device = DeviceModel::paper();
        device.m[2][1] = f64::NAN;
        let error = device.validate().unwrap_err().to_string();
        assert!(error.contains("m[2][1]"), "{error}");
    }
}
