use super::*;
use crate::calib::simulator::{FlickerModel, NoiseFigures, StaticPlan, StaticSimulation};

fn plan(seconds: f64, rate_hz: f64, seed: u64) -> StaticPlan {
    StaticPlan {
        seconds,
        rate_hz,
        bias_dps: [0.25, -0.5, 0.125],
        noise: NoiseFigures::MEMS,
        seed,
    }
}

/// One axis analysed alone: its points, fitted, at 95%.
fn axis_noise_of(rates: Vec<f64>, tau0_s: f64) -> AxisNoise {
    let samples = rates.len();
    let ms = taus(samples, TauSpacing::Octave);
    let points = overlapping_adev(rates, tau0_s, &ms);
    super::axis_noise(Axis::X, points, samples, 0.95)
}

#[test]
fn bias_instability_and_rrw_intervals_hold_the_truth_in_at_least_90_percent_of_50_records() {
    // 50 simulated hours at 10 Hz of 0.1 deg/sqrt(h), 5 deg/h and 40 deg/h/sqrt(h): the
    // regimes are the same as at 100 Hz or 1 kHz (the figures are in absolute time), at a
    // tenth of the samples, so that debug builds run it in 2 s. Measured: 49/50 (bias
    // instability) and 45/50 (RRW) inside; the RRW misses are mostly records whose interval
    // reaches 0 (`None`, counted a miss). An hour of the MEMS figures (0.3, 5, 20) holds 45/50
    // and 20/50: there RRW is mostly unresolved (docs/noise.md).
    let truth = NoiseFigures {
        arw_deg_per_sqrt_h: 0.1,
        bias_instability_deg_per_h: 5.0,
        rrw_deg_per_h_sqrt_h: 40.0,
    };
    let (mut bi_inside, mut rrw_inside, mut arw_within) = (0, 0, 0);
    let mut report = String::new();
    for seed in 0..50 {
        let p = StaticPlan {
            noise: truth,
            ..plan(3600.0, 10.0, 1000 + seed)
        };
        let rates = StaticSimulation::axis_rates(&p, 0).unwrap();
        let noise = axis_noise_of(rates, 0.1);
        // A figure not resolved counts as a miss.
        let inside = |f: Option<Figure>, t: f64| f.is_some_and(|f| f.ci[0] <= t && t <= f.ci[1]);
        bi_inside += usize::from(inside(
            noise.bias_instability_deg_per_h,
            truth.bias_instability_deg_per_h,
        ));
        rrw_inside += usize::from(inside(
            noise.rrw_deg_per_h_sqrt_h,
            truth.rrw_deg_per_h_sqrt_h,
        ));
        arw_within += usize::from(
            noise
                .arw_deg_per_sqrt_h
                .is_some_and(|f| (f.value / truth.arw_deg_per_sqrt_h - 1.0).abs() < 0.1),
        );
        report += &format!(
            "seed {seed}: BI {:?}\n  RRW {:?}\n",
            noise.bias_instability_deg_per_h, noise.rrw_deg_per_h_sqrt_h
        );
    }
    eprintln!("BI {bi_inside}/50, RRW {rrw_inside}/50, ARW {arw_within}/50\n{report}");
    assert_eq!(arw_within, 50, "{report}");
    assert!(
        bi_inside >= 45,
        "bias instability: {bi_inside}/50 inside\n{report}"
    );
    assert!(
        rrw_inside >= 45,
        "rate random walk: {rrw_inside}/50 inside\n{report}"
    );
}

#[test]
fn centring_and_compensated_sums_keep_1e_9_under_a_large_bias() {
    // A million samples of 0.05 deg/s white noise on a bias of 1000 deg/s, and the same
    // without it: the Allan deviation ignores a constant, so the two agree but for rounding.
    // Summed naively without centring, the phase reaches 1e9 deg-samples and the short-tau
    // second differences lose about 1e-7 of themselves.
    let p = StaticPlan {
        noise: NoiseFigures {
            arw_deg_per_sqrt_h: 0.3,
            bias_instability_deg_per_h: 0.0,
            rrw_deg_per_h_sqrt_h: 0.0,
        },
        ..plan(10_000.0, 100.0, 3)
    };
    let rates = StaticSimulation::axis_rates(&p, 0).unwrap();
    let offset: Vec<f64> = rates.iter().map(|r| r + 1000.0).collect();
    let ms = taus(rates.len(), TauSpacing::Octave);
    let plain = overlapping_adev(rates, 0.01, &ms);
    let shifted = overlapping_adev(offset, 0.01, &ms);
    for (a, b) in plain.iter().zip(&shifted) {
        let error = (a.adev_dps - b.adev_dps).abs() / a.adev_dps;
        // The shifted rates are rounded to 1000's ulp (1.1e-13) when made: that much differs.
        assert!(error < 1e-9, "tau {}: {error:e}", a.tau_s);
    }
}

#[test]
fn the_simulated_flicker_is_flat_at_0_664_b_within_1_percent_over_the_record() {
    let b = 5.0 / 3600.0;
    let model = FlickerModel::new(b, 0.01, 3600.0);
    let floor = FLICKER_FLOOR * b;
    let mut tau: f64 = 1.0;
    while tau <= 3600.0 {
        let adev = model.avar(tau).sqrt();
        assert!(
            (adev / floor - 1.0).abs() < 0.01,
            "tau {tau}: {}",
            adev / floor
        );
        tau *= 1.5;
    }
}

#[test]
fn a_record_of_white_noise_alone_has_no_bias_instability_or_rrw() {
    let p = StaticPlan {
        noise: NoiseFigures {
            arw_deg_per_sqrt_h: 0.3,
            bias_instability_deg_per_h: 0.0,
            rrw_deg_per_h_sqrt_h: 0.0,
        },
        ..plan(600.0, 100.0, 5)
    };
    let noise = axis_noise_of(StaticSimulation::axis_rates(&p, 0).unwrap(), 0.01);
    assert!(noise.bias_instability_deg_per_h.is_none(), "{noise:?}");
    assert!(noise.rrw_deg_per_h_sqrt_h.is_none(), "{noise:?}");
    let arw = noise.arw_deg_per_sqrt_h.unwrap();
    assert!(arw.ci[0] <= 0.3 && 0.3 <= arw.ci[1], "{arw:?}");
}

#[test]
fn the_record_checks_name_what_is_wrong() {
    assert_eq!(
        StaticRecord::from_rates(0.0, [vec![0.0; 64], vec![0.0; 64], vec![0.0; 64]]),
        Err(NoiseError::Interval(0.0))
    );
    assert_eq!(
        StaticRecord::from_rates(0.01, [vec![0.0; 64], vec![0.0; 63], vec![0.0; 64]]),
        Err(NoiseError::AxisLengths)
    );
    assert_eq!(
        StaticRecord::from_rates(0.01, [vec![0.0; 8], vec![0.0; 8], vec![0.0; 8]]),
        Err(NoiseError::TooShort {
            samples: 8,
            min: MIN_SAMPLES
        })
    );
    let record = StaticRecord::from_rates(0.01, [vec![0.0; 64], vec![0.0; 64], vec![0.0; 64]]);
    let options = NoiseOptions {
        confidence: 1.0,
        ..NoiseOptions::default()
    };
    assert_eq!(
        analyse(record.unwrap(), &options),
        Err(NoiseError::Confidence(1.0))
    );
}

#[test]
fn octave_taus_stop_where_two_differences_are_left() {
    assert_eq!(taus(32, TauSpacing::Octave), vec![1, 2, 4, 8]);
    assert_eq!(taus(33, TauSpacing::Octave), vec![1, 2, 4, 8, 16]);
    assert_eq!(
        taus(40, TauSpacing::PerOctave(2)),
        vec![1, 2, 3, 4, 6, 8, 11, 16]
    );
}

#[test]
fn rates_near_the_range_of_f64_give_figures_or_none_never_a_hang_or_panic() {
    let huge: Vec<f64> = (0..256)
        .map(|i| if i % 2 == 0 { 1e300 } else { -1e300 })
        .collect();
    let noise = axis_noise_of(huge, 0.01);
    assert!(noise.arw_deg_per_sqrt_h.is_none_or(|f| !f.value.is_nan()));
    let constant = axis_noise_of(vec![3.0; 256], 0.01);
    assert_eq!(constant.arw_deg_per_sqrt_h, None);
    assert_eq!(constant.bias_instability_deg_per_h, None);
}
