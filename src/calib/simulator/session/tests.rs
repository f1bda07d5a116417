use super::*;
use crate::calib::steps::from_samples as steps;

fn plan_with(rates_dps: Vec<f64>, samples_per_step: usize) -> SessionPlan {
    SessionPlan {
        rates_dps,
        samples_per_step,
        ..SessionPlan::default()
    }
}

#[test]
fn default_plan_is_the_paper_procedure() {
    let plan = SessionPlan::default();
    assert_eq!(plan.rates_dps.len(), 61);
    for (i, rate) in plan.rates_dps.iter().enumerate() {
        assert_eq!(*rate, -300.0 + 10.0 * i as f64);
    }
    assert_eq!(plan.samples_per_step, 500);
    assert_eq!(plan.noise_dps, 0.1);
    assert_eq!(plan.lsb_dps, None);
    assert_eq!(plan.sample_rate_hz, 1000.0);
    assert_eq!(plan.seed, 1);
    assert_eq!(plan.sample_count(), Some(3 * 61 * 500));
}

#[test]
fn length_is_axes_times_rates_times_samples() {
    let device = DeviceModel::paper();
    let plan = plan_with(vec![-20.0, 0.0, 15.0, 300.0], 37);
    let sim = simulate(&device, &plan);
    assert_eq!(sim.len(), 3 * 4 * 37);
    assert_eq!(sim.count(), 3 * 4 * 37);
    assert_eq!(
        simulate(&device, &SessionPlan::default()).count(),
        3 * 61 * 500
    );
    assert_eq!(simulate(&device, &plan_with(vec![], 10)).count(), 0);
    assert_eq!(simulate(&device, &plan_with(vec![1.0], 0)).count(), 0);
}

#[test]
fn steps_run_axis_by_axis_with_rates_in_plan_order() {
    let rates = vec![-300.0, -10.0, 0.0, 10.0, 300.0];
    let samples: Vec<Sample> =
        simulate(&DeviceModel::paper(), &plan_with(rates.clone(), 3)).collect();
    let mut expected = Vec::new();
    for axis in Axis::ALL {
        for &rate in &rates {
            expected.extend([(axis, rate); 3]);
        }
    }
    let got: Vec<(Axis, f64)> = samples.iter().map(|s| (s.axis, s.rate_dps)).collect();
    assert_eq!(got, expected);
    assert!(
        samples
            .iter()
            .all(|s| s.t_s.is_none() && s.temp_c.is_none())
    );
}

#[test]
fn same_seed_gives_identical_samples_and_another_seed_other_noise() {
    let device = DeviceModel::random(4);
    let base = SessionPlan {
        temperature: true,
        time: true,
        ..plan_with(vec![-100.0, 0.0, 100.0], 50)
    };
    let a: Vec<Sample> = simulate(&device, &base).collect();
    let b: Vec<Sample> = simulate(&device, &base).collect();
    assert_eq!(a, b);
    let other: Vec<Sample> = simulate(
        &device,
        &SessionPlan {
            seed: 2,
            ..base.clone()
        },
    )
    .collect();
    for (x, y) in a.iter().zip(&other) {
        assert_eq!((x.axis, x.rate_dps, x.t_s), (y.axis, y.rate_dps, y.t_s));
        for i in 0..3 {
            assert_ne!(x.gyro[i], y.gyro[i]);
        }
        assert_ne!(x.temp_c, y.temp_c);
    }
}

#[test]
fn recording_temperature_or_time_leaves_the_gyro_noise_unchanged() {
    let device = DeviceModel::paper();
    let bare = plan_with(vec![-50.0, 50.0], 40);
    let full = SessionPlan {
        temperature: true,
        time: true,
        ..bare.clone()
    };
    let a = simulate(&device, &bare).map(|s| s.gyro);
    let b = simulate(&device, &full).map(|s| s.gyro);
    assert!(a.eq(b));
}

#[test]
fn step_means_converge_to_the_noise_free_output() {
    let device = DeviceModel::paper();
    let n = 20_000;
    let plan = plan_with(vec![-300.0, -135.0, 0.0, 55.0, 250.0], n);
    // The mean of n samples with noise sd 0.1 has sd 0.1/sqrt(n) = 7e-4 deg/s; 5 sd bounds
    // each of these 45 comparisons with a false-failure chance of ~6e-7 apiece.
    let tolerance = 5.0 * plan.noise_dps / (n as f64).sqrt();
    for step in steps(simulate(&device, &plan)) {
        assert_eq!(step.count, n as u64);
        let expected = device.true_output(step.true_rate());
        for (mean, expected) in step.mean.iter().zip(expected) {
            let deviation = (mean - expected).abs();
            assert!(deviation < tolerance, "{step:?}: {deviation}");
        }
    }
}

#[test]
fn paper_session_after_perfect_stage1_shows_the_table2_curve() {
    use nalgebra::{Matrix3, Vector3};
    let device = DeviceModel::paper();
    let plan = SessionPlan::default();
    let m_inv = Matrix3::from_fn(|i, j| device.m[i][j])
        .try_inverse()
        .unwrap();
    // A step mean has sd 0.1/sqrt(500) = 0.0045 deg/s per raw axis; M^-1 is within 0.1% of
    // I/1.02, so the corrected axes have sd < 0.0045 and 5 sd = 0.022 bounds the residual.
    let tolerance = 5.0 * plan.noise_dps / (plan.samples_per_step as f64).sqrt();
    let steps = steps(simulate(&device, &plan));
    assert_eq!(steps.len(), 183);
    for step in steps {
        let raw = Vector3::from_fn(|i, _| step.mean[i] - device.bias_dps[i]);
        let v = m_inv * raw;
        let w = step.true_rate();
        for i in 0..3 {
            let expected = w[i] + device.error_curve(Axis::ALL[i], w[i]);
            assert!((v[i] - expected).abs() < tolerance, "{step:?}: {v:?}");
        }
    }
}

#[test]
fn noise_has_the_planned_std_and_is_independent_across_axes() {
    let n = 100_000;
    let plan = SessionPlan {
        noise_dps: 0.25,
        ..plan_with(vec![120.0], n)
    };
    let nf = n as f64;
    // For normal samples the sample sd has standard error sd / sqrt(2 (n - 1)) and the sample
    // correlation of independent axes standard error 1 / sqrt(n); 5 standard errors each.
    let sd_tolerance = 5.0 * plan.noise_dps / (2.0 * (nf - 1.0)).sqrt();
    let corr_tolerance = 5.0 / nf.sqrt();
    for step in steps(simulate(&DeviceModel::random(8), &plan)) {
        let c = step.covariance;
        for i in 0..3 {
            let sd = c[i][i].sqrt();
            assert!((sd - plan.noise_dps).abs() < sd_tolerance, "{sd}");
            for j in 0..i {
                let corr = c[i][j] / (c[i][i] * c[j][j]).sqrt();
                assert!(corr.abs() < corr_tolerance, "{i},{j}: {corr}");
            }
        }
    }
}

#[test]
fn consecutive_noise_samples_are_uncorrelated() {
    // White noise: the lag-1 autocorrelation of n samples has standard error 1/sqrt(n).
    let n = 100_000;
    let device = DeviceModel::paper_linear();
    let mean = device.true_output([0.0; 3])[0];
    let x: Vec<f64> = simulate(&device, &plan_with(vec![0.0], n))
        .take(n)
        .map(|s| s.gyro[0] - mean)
        .collect();
    let var: f64 = x.iter().map(|v| v * v).sum();
    let lag1: f64 = x.windows(2).map(|w| w[0] * w[1]).sum();
    assert!((lag1 / var).abs() < 5.0 / (n as f64).sqrt());
}

#[test]
fn quantised_outputs_are_whole_multiples_of_the_lsb_and_within_half_of_it() {
    let device = DeviceModel::random(2);
    let lsb = 0.07;
    let fine = plan_with(vec![-300.0, -0.5, 0.0, 33.3, 300.0], 200);
    let coarse = SessionPlan {
        lsb_dps: Some(lsb),
        ..fine.clone()
    };
    // Same seed, same noise: the quantised stream is the unquantised one rounded.
    for (q, u) in simulate(&device, &coarse).zip(simulate(&device, &fine)) {
        for i in 0..3 {
            assert_eq!(q.gyro[i], lsb * (q.gyro[i] / lsb).round(), "{q:?}");
            // Half an LSB, plus the rounding of one multiply and divide at 300 deg/s.
            assert!((q.gyro[i] - u.gyro[i]).abs() <= 0.5 * lsb + 1e-12);
        }
    }
}

#[test]
fn time_is_monotonic_with_a_settle_gap_between_steps() {
    let plan = SessionPlan {
        time: true,
        sample_rate_hz: 200.0,
        ..plan_with(vec![-10.0, 0.0, 10.0], 4)
    };
    let samples: Vec<Sample> = simulate(&DeviceModel::paper(), &plan).collect();
    let t: Vec<f64> = samples.iter().map(|s| s.t_s.unwrap()).collect();
    assert_eq!(t[0], 0.0);
    let period = 1.0 / plan.sample_rate_hz;
    for (i, pair) in t.windows(2).enumerate() {
        let dt = pair[1] - pair[0];
        let expected = if (i + 1) % plan.samples_per_step == 0 {
            period + SETTLE_S
        } else {
            period
        };
        // Times are ~20 s at most here, so 1e-12 s is a few ulps.
        assert!((dt - expected).abs() < 1e-12, "sample {i}: {dt}");
    }
    let last_step_start = (plan.step_count() - 1) as f64 * (4.0 * period + SETTLE_S);
    assert!((t.last().unwrap() - (last_step_start + 3.0 * period)).abs() < 1e-12);
}

#[test]
fn temperature_column_follows_the_warm_up_with_sensor_noise() {
    let n = 1000;
    let plan = SessionPlan {
        temperature: true,
        ..plan_with(vec![-300.0, 0.0, 300.0], n)
    };
    let steps = steps(simulate(&DeviceModel::paper(), &plan));
    let step_period = n as f64 / plan.sample_rate_hz + SETTLE_S;
    // A step's mean reading has sd TEMP_SENSOR_NOISE_C / sqrt(n) = 0.0016 °C. The true
    // temperature's mean over a step of length L differs from its value at the middle by
    // |T''| L^2 / 24 < (4 / 600^2) * 1 / 24 ≈ 5e-7 °C, allowed for with 1e-6.
    let tolerance = 5.0 * TEMP_SENSOR_NOISE_C / (n as f64).sqrt() + 1e-6;
    for (k, step) in steps.iter().enumerate() {
        let middle = k as f64 * step_period + 0.5 * (n - 1) as f64 / plan.sample_rate_hz;
        let measured = step.temperature_c.unwrap();
        assert!((measured - unit_temperature_c(middle)).abs() < tolerance);
    }
    assert!((unit_temperature_c(0.0) - START_TEMP_C).abs() < 1e-12);
    let end = unit_temperature_c(1e6);
    assert!((end - (START_TEMP_C + WARMUP_RISE_C)).abs() < 1e-9);
}

#[test]
fn bias_tempco_shows_in_the_step_means_against_the_temperature_column() {
    // 20 s steps, so the nine steps span ~200 s and the unit warms by ~1.1 °C.
    let n = 20_000;
    let tempco = [0.05, -0.03, 0.0];
    let device = DeviceModel {
        bias_tempco_dps_per_c: tempco,
        ..DeviceModel::paper()
    };
    let plan = SessionPlan {
        temperature: true,
        ..plan_with(vec![-200.0, 0.0, 200.0], n)
    };
    // The bias is linear in temperature, so a step's mean bias is the bias at its mean true
    // temperature, and the recorded mean differs from that only by sensor noise: sd
    // 0.05/sqrt(n) °C, times 0.05 deg/s/°C. Add the gyro mean's sd 0.1/sqrt(n) (0.0007) and
    // take 5 sd.
    let sqrt_n = (n as f64).sqrt();
    let tolerance = 5.0 * (plan.noise_dps / sqrt_n + 0.05 * TEMP_SENSOR_NOISE_C / sqrt_n);
    let steps = steps(simulate(&device, &plan));
    let last = steps.last().unwrap();
    // The drift must be well beyond the tolerance for this test to show anything.
    let drift = device.output_at(last.true_rate(), last.temperature_c.unwrap())[0]
        - device.true_output(last.true_rate())[0];
    assert!(drift > 10.0 * tolerance, "{drift} vs {tolerance}");
    for step in steps {
        let expected = device.output_at(step.true_rate(), step.temperature_c.unwrap());
        for (mean, expected) in step.mean.iter().zip(expected) {
            assert!((mean - expected).abs() < tolerance, "{step:?}");
        }
    }
}

#[test]
fn a_million_samples_stream_without_collecting() {
    let plan = plan_with(SessionPlan::paper_rates(), 5_465);
    let sim = simulate(&DeviceModel::random(1), &plan);
    // The whole session state: the plan's rates and one output per step, not the samples.
    assert!(sim.step_outputs.len() == 183 && sim.rates_dps.len() == 61);
    let (count, sum) = sim.fold((0usize, 0.0), |(c, s), sample| (c + 1, s + sample.gyro[0]));
    assert_eq!(count, 1_000_095);
    assert!(sum.is_finite());
}

#[test]
fn invalid_plans_and_devices_are_rejected() {
    let device = DeviceModel::paper();
    let good = SessionPlan::default();
    let bad_plans = [
        SessionPlan {
            noise_dps: -0.1,
            ..good.clone()
        },
        SessionPlan {
            lsb_dps: Some(0.0),
            ..good.clone()
        },
        SessionPlan {
            sample_rate_hz: f64::NAN,
            ..good.clone()
        },
        SessionPlan {
            rates_dps: vec![0.0, f64::INFINITY],
            ..good.clone()
        },
        SessionPlan {
            samples_per_step: usize::MAX,
            ..good.clone()
        },
    ];
    for plan in &bad_plans {
        assert!(try_simulate(&device, plan).is_err(), "{plan:?}");
    }
    let mut bad_device = device.clone();
    bad_device.bias_dps[0] = f64::NAN;
    assert!(try_simulate(&bad_device, &good).is_err());
    assert!(try_simulate(&device, &good).is_ok());
}

#[test]
#[should_panic(expected = "cannot simulate: noise_dps")]
fn simulate_panics_on_an_invalid_plan() {
    let plan = SessionPlan {
        noise_dps: f64::NAN,
        ..SessionPlan::default()
    };
    simulate(&DeviceModel::paper(), &plan);
}
