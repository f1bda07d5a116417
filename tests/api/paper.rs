//! Manual segmentation reproduces the paper's Table 2 from a simulated session of its device.

use gyrocal::calib::axis::Axis;
use gyrocal::calib::settings::Joins;
use gyrocal::calib::simulator::paper::{TABLE1_BIAS_DPS, TABLE1_M, TABLE2, table2_curve};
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

    let curve = table2_curve();
    let (mut worst_noise, mut worst_table, mut largest_budget) = (0.0f64, 0.0f64, 0.0f64);
    for row in TABLE2 {
        let mid = 0.5 * (row.lo_dps + row.hi_dps);
        let segment = fit
            .segments
            .iter()
            .find(|s| s.contains(mid))
            .expect("every value has a segment");
        // What the session holds on this range: the simulator's curve (`table2_curve`), linear
        // between the range's ends, `c(w) = k*w + b` in the true rate `w`. Stage 2 sees it
        // against the output `x = w + c(w)`, so the line it should find is `c` at
        // `w = (x - b) / (1 + k)`: exactly a line in `x` too.
        let (c_lo, c_hi) = (curve.value(row.lo_dps), curve.value(row.hi_dps));
        let k = (c_hi - c_lo) / (row.hi_dps - row.lo_dps);
        let b = c_lo - k * row.lo_dps;
        let simulated = |x: f64| k * (x - b) / (1.0 + k) + b;
        for x in [row.lo_dps, row.hi_dps] {
            let fitted = segment.error_at(x);
            // Only noise is left between the fitted and the simulated line: a step mean has
            // 0.01/sqrt(500) = 0.00045 deg/s; the end of a line fitted to m steps has
            // sd sqrt((4m - 2)/(m(m + 1))) of that, at most 1 (m = 2; 0.84 for m = 4): 5 sigma
            // is 0.0022.
            let noise = 0.0022;
            let off = fitted - simulated(x);
            worst_noise = worst_noise.max(off.abs());
            assert!(
                off.abs() < noise,
                "range [{}, {}] at {x}: fitted {fitted:.5}, simulated {:.5}",
                row.lo_dps,
                row.hi_dps,
                simulated(x)
            );
            // Against Table 2 itself, the budget of this end: the noise, plus how far the
            // simulator's curve is from this line here (half the disagreement of the two Table 2
            // lines at a shared end, 0 at an unshared one; at most 0.0034 deg/s), plus the shift
            // from indexing by the true rate instead of the output (|k| * |e| <= 0.0017).
            let budget = noise
                + (curve.value(x) - row.error(x)).abs()
                + (simulated(x) - curve.value(x)).abs();
            let difference = fitted - row.error(x);
            worst_table = worst_table.max(difference.abs() / budget);
            largest_budget = largest_budget.max(budget);
            assert!(
                difference.abs() < budget,
                "range [{}, {}] at {x}: fitted {fitted:.5}, Table 2 {:.5}, budget {budget:.5}",
                row.lo_dps,
                row.hi_dps,
                row.error(x)
            );
        }
    }
    eprintln!(
        "largest distance from the simulated line {worst_noise:.5} deg/s; from Table 2, \
         {:.0}% of that end's budget (the largest budget {largest_budget:.5})",
        100.0 * worst_table
    );
}
