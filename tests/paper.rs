//! Manual segmentation reproduces the paper's Table 2 from a simulated session of its device.

use gyrocal::calib::axis::Axis;
use gyrocal::calib::settings::Joins;
use gyrocal::calib::simulator::paper::{TABLE1_BIAS_DPS, TABLE1_M, TABLE2};
use gyrocal::calib::simulator::{DeviceModel, SessionPlan, simulate};
use gyrocal::calib::stage2::{self, Breaks, Point};
use gyrocal::calib::steps::StepAccumulator;
use nalgebra::{Matrix3, Vector3};

#[test]
fn table_two_ranges_fitted_independently_give_back_the_papers_lines() {
    // Low noise, so that what is left is the construction of the curve, not the noise.
    let noise = 0.01;
    let samples = 500;
    let plan = SessionPlan {
        noise_dps: noise,
        samples_per_step: samples,
        ..SessionPlan::default()
    };
    let mut steps: Vec<(f64, StepAccumulator)> = Vec::new();
    for sample in simulate(&DeviceModel::paper(), &plan).filter(|s| s.axis == Axis::Z) {
        if steps
            .last()
            .is_none_or(|(rate, _)| *rate != sample.rate_dps)
        {
            steps.push((sample.rate_dps, StepAccumulator::new()));
        }
        steps.last_mut().unwrap().1.push(sample.gyro);
    }
    // The paper's own stage 1 (Table 1): stage 2 then sees exactly the Table 2 error curve.
    let inverse = Matrix3::from_fn(|i, j| TABLE1_M[i][j])
        .try_inverse()
        .unwrap();
    let bias = Vector3::from(TABLE1_BIAS_DPS);
    let mean_sigma = noise / (samples as f64).sqrt();
    let points: Vec<Point> = steps
        .iter()
        .map(|(rate, acc)| {
            let step = acc.finish(Axis::Z, *rate);
            let x = (inverse * (Vector3::from(step.mean) - bias)).z;
            Point {
                x,
                error: x - rate,
                variance: mean_sigma * mean_sigma,
                rate_dps: *rate,
            }
        })
        .collect();
    let mut knots: Vec<f64> = TABLE2.iter().flat_map(|r| [r.lo_dps, r.hi_dps]).collect();
    knots.sort_by(f64::total_cmp);
    knots.dedup();
    let fit = stage2::fit(
        &points,
        Breaks::Fixed(&knots),
        Joins::Independent,
        &gyrocal::calib::budget::Budget::UNLIMITED,
    )
    .unwrap();
    // Eight ranges and the gap [-50, 60] the paper leaves: nine segments.
    assert_eq!(fit.segments.len(), 9);

    for row in TABLE2 {
        let mid = 0.5 * (row.lo_dps + row.hi_dps);
        let segment = fit
            .segments
            .iter()
            .find(|s| s.contains(mid))
            .expect("every value has a segment");
        // The simulated curve passes through the mean of neighbouring Table 2 lines at shared
        // ends, which differ by up to 0.0068 deg/s: half of that, 0.0034. It is a function of the
        // true rate while Table 2 is one of the output, which differ by |e| <= 0.47 deg/s, at
        // slopes up to 0.0035: 0.0017. The ends of a line fitted to 4-10 steps with 0.00045 deg/s
        // of noise each are known to about 0.0004, 5 sigma 0.002. In all 0.0071.
        for x in [row.lo_dps, row.hi_dps] {
            let difference = segment.error_at(x) - row.error(x);
            assert!(
                difference.abs() < 0.0071,
                "range [{}, {}] at {x}: fitted {:.5}, Table 2 {:.5}",
                row.lo_dps,
                row.hi_dps,
                segment.error_at(x),
                row.error(x)
            );
        }
    }
}
