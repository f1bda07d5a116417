//! The fit and the correction take any step aggregates and any settings without panicking.

use gyrocal::calib::axis::Axis;
use gyrocal::calib::axis_map::AxisMap;
use gyrocal::calib::fit::fit;
use gyrocal::calib::settings::{FitSettings, Joins, Segmentation};
use gyrocal::calib::steps::Step;
use proptest::prelude::*;

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        -400.0..400.0f64,
        Just(0.0),
        Just(1e-300),
        Just(1e300),
        Just(f64::NAN),
        Just(f64::INFINITY),
        any::<f64>(),
    ]
}

fn step() -> impl Strategy<Value = Step> {
    (
        0..3usize,
        prop_oneof![(-30..=30i32).prop_map(|i| i as f64 * 10.0), value()],
        0..2000u64,
        prop::array::uniform3(value()),
        prop::array::uniform3(prop_oneof![0.0..1.0f64, value()]),
    )
        .prop_map(|(axis, rate_dps, count, mean, variance)| Step {
            axis: Axis::ALL[axis],
            rate_dps,
            count,
            mean,
            covariance: [
                [variance[0], 0.0, 0.0],
                [0.0, variance[1], 0.0],
                [0.0, 0.0, variance[2]],
            ],
            temperature_c: None,
        })
}

fn settings() -> impl Strategy<Value = FitSettings> {
    (
        prop::option::of(prop_oneof![0.0..400.0f64, value()]),
        prop::option::of(prop::collection::vec(
            prop::array::uniform2(prop_oneof![-400.0..400.0f64, value()]),
            0..5,
        )),
        any::<bool>(),
        0..6usize,
        prop::option::of(0..12usize),
    )
        .prop_map(
            |(linear_range_dps, manual, independent, min_steps, max_segments)| FitSettings {
                linear_range_dps,
                segmentation: match manual {
                    None => Segmentation::Auto,
                    Some(ranges) => Segmentation::Manual(AxisMap {
                        x: Some(ranges),
                        y: None,
                        z: None,
                    }),
                },
                joins: if independent {
                    Joins::Independent
                } else {
                    Joins::Continuous
                },
                min_steps_per_segment: min_steps,
                max_segments,
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn any_steps_and_settings_give_a_result_or_an_error(
        steps in prop::collection::vec(step(), 0..80),
        settings in settings(),
    ) {
        if let Ok(set) = fit(&steps, &settings).map(|f| f.coefficients) {
            set.validate().unwrap();
            for s in &steps {
                let _ = set.apply(s.mean);
            }
        }
    }

    #[test]
    fn a_real_fit_corrects_any_raw_sample_without_panicking(raw in prop::array::uniform3(value())) {
        let steps: Vec<Step> = Axis::ALL
            .into_iter()
            .flat_map(|axis| {
                (-30..=30).map(move |i| {
                    let rate = i as f64 * 10.0;
                    let mut mean = [0.01; 3];
                    mean[axis.index()] = 1.01 * rate + 1e-6 * rate * rate;
                    Step {
                        axis,
                        rate_dps: rate,
                        count: 500,
                        mean,
                        covariance: [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.01]],
                        temperature_c: None,
                    }
                })
            })
            .collect();
        let set = fit(&steps, &FitSettings::default()).unwrap().coefficients;
        let out = set.apply(raw);
        if raw.iter().all(|v| v.is_finite() && v.abs() < 1e6) {
            prop_assert!(out.iter().all(|v| v.is_finite()));
        }
    }
}
