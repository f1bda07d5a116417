//! The calibration engine end to end: simulated sessions written as CSV, read back by ingest,
//! fitted, and judged on sessions the fit has not seen.

use gyrocal::calib::axis::Axis;
use gyrocal::calib::coefficients::CoefficientSet;
use gyrocal::calib::fit::fit;
use gyrocal::calib::metrics::evaluate;
use gyrocal::calib::settings::FitSettings;
use gyrocal::calib::simulator::{DeviceModel, SessionPlan, simulate};
use gyrocal::calib::steps::Step;
use gyrocal::ingest::{self, CsvColumns, IngestOptions};
use nalgebra::DMatrix;

fn session_csv(device: &DeviceModel, seed: u64) -> Vec<u8> {
    let plan = SessionPlan {
        seed,
        ..SessionPlan::default()
    };
    let mut csv = Vec::new();
    ingest::write_csv(&mut csv, simulate(device, &plan), CsvColumns::default()).unwrap();
    csv
}

fn steps_of(device: &DeviceModel, seed: u64) -> Vec<Step> {
    let csv = session_csv(device, seed);
    ingest::read_csv(&csv[..], &IngestOptions::default())
        .unwrap()
        .steps
}

fn fitted(device: &DeviceModel, seed: u64) -> (Vec<Step>, CoefficientSet) {
    let steps = steps_of(device, seed);
    let set = fit(&steps, &FitSettings::default()).unwrap().coefficients;
    (steps, set)
}

// Noise of one step mean: 0.1 deg/s per sample over 500 samples.
const STEP_MEAN_SIGMA: f64 = 0.1 / 22.360679774997898;

#[test]
fn a_linear_device_gets_its_bias_and_matrix_back_within_the_noise() {
    let device = DeviceModel::paper_linear();
    let (_, set) = fitted(&device, 11);
    // The rates of each axis are symmetric about zero, so the bias of output i is the mean of
    // all 183 step means of that output: sigma = 0.00447 / sqrt(183) = 3.3e-4 deg/s.
    let bias_sigma = STEP_MEAN_SIGMA / 183f64.sqrt();
    // M[i][j] is the slope of output i over the 61 steps of axis j:
    // sigma = 0.00447 / sqrt(sum rate^2) = 0.00447 / sqrt(1.891e6) = 3.3e-6.
    let matrix_sigma = STEP_MEAN_SIGMA / 1.891e6f64.sqrt();
    for i in 0..3 {
        // 5 sigma: a false failure once in ~2 million per value.
        assert!(
            (set.bias[i] - device.bias_dps[i]).abs() < 5.0 * bias_sigma,
            "bias[{i}] {} vs {}",
            set.bias[i],
            device.bias_dps[i]
        );
        for j in 0..3 {
            assert!(
                (set.matrix[i][j] - device.m[i][j]).abs() < 5.0 * matrix_sigma,
                "M[{i}][{j}] {} vs {}",
                set.matrix[i][j],
                device.m[i][j]
            );
        }
    }
    // With no nonlinearity, what stage 1 leaves is noise: its RMS is the noise floor, up to the
    // spread of an RMS over 61 steps (about 1/sqrt(2*61) = 9%, so 30% is over 3 sigma).
    for (axis, m) in set.metrics.axes.iter() {
        let ratio = m.errors.rms_stage1_dps / m.errors.noise_floor_dps;
        assert!((0.7..1.3).contains(&ratio), "axis {axis}: {ratio}");
    }
}

#[test]
fn stage_one_agrees_with_an_independent_least_squares_solve() {
    let steps = steps_of(&DeviceModel::paper(), 5);
    let set = fit(&steps, &FitSettings::default()).unwrap().coefficients;
    // Householder QR of the unscaled design, against the fit's SVD of the scaled one.
    let a = DMatrix::from_fn(steps.len(), 4, |r, c| match c {
        0 => 1.0,
        _ => steps[r].true_rate()[c - 1],
    });
    let b = DMatrix::from_fn(steps.len(), 3, |r, c| steps[r].mean[c]);
    let qr = a.qr();
    let x = qr
        .r()
        .solve_upper_triangular(&(qr.q().transpose() * b))
        .unwrap();
    for i in 0..3 {
        let relative = |fitted: f64, independent: f64| {
            (fitted - independent).abs() / independent.abs().max(1e-300)
        };
        assert!(relative(set.bias[i], x[(0, i)]) < 1e-9, "bias[{i}]");
        for j in 0..3 {
            assert!(
                relative(set.matrix[i][j], x[(1 + j, i)]) < 1e-9,
                "M[{i}][{j}]: {} vs {}",
                set.matrix[i][j],
                x[(1 + j, i)]
            );
        }
    }
}

#[test]
fn the_paper_device_held_out_beats_the_papers_reduction_and_reaches_the_noise_floor() {
    let device = DeviceModel::paper();
    let (_, set) = fitted(&device, 1);
    let held_out = steps_of(&device, 2);
    let evaluation = evaluate(&set.correction(), &held_out);
    for (axis, e) in evaluation.axes.iter() {
        assert!(
            e.reduction_pct >= 52.37,
            "axis {axis}: reduction {:.2}% (stage 1 {:.4}, stage 2 {:.4})",
            e.reduction_pct,
            e.rms_stage1_dps,
            e.rms_stage2_dps
        );
        // A held-out step carries its own noise (the floor) plus the fit's error at that rate,
        // about sqrt(p/n) of the floor for p ~ 2*10 curve parameters over n = 61 steps, so the
        // expected ratio is sqrt(1 + 20/61) = 1.15; 1.5 is the bound.
        assert!(
            e.rms_stage2_dps <= 1.5 * e.noise_floor_dps,
            "axis {axis}: stage 2 {:.5} vs floor {:.5}",
            e.rms_stage2_dps,
            e.noise_floor_dps
        );
    }
    for axis in Axis::ALL {
        let m = &set.metrics.axes[axis];
        assert!(m.monotonic && m.jumps_within_noise, "axis {axis}");
        let cv = m.cv_rms_stage2_dps.unwrap();
        assert!(cv <= 1.5 * m.errors.noise_floor_dps, "axis {axis}: cv {cv}");
    }
}

#[test]
fn the_coefficient_set_survives_a_json_round_trip_and_applies_the_same() {
    let (_, set) = fitted(&DeviceModel::paper(), 3);
    let json = serde_json::to_string(&set).unwrap();
    let back: CoefficientSet = serde_json::from_str(&json).unwrap();
    back.validate().unwrap();
    for raw in [[0.0, 0.0, 0.0], [305.0, -2.0, 1.0], [-250.0, 120.0, -299.0]] {
        assert_eq!(set.apply(raw), back.apply(raw));
    }
    let value: serde_json::Value = serde_json::from_str(&json).unwrap();
    let z = &value["segments"]["z"];
    assert!(z[0]["lo"].is_null() && z[z.as_array().unwrap().len() - 1]["hi"].is_null());
    assert_eq!(value["matrix"].as_array().unwrap().len(), 3);
}
