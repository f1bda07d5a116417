//! Stage 2 judged held out over the simulated device classes: each device is fitted on one
//! session and its coefficients judged on a second session with fresh noise
//! (`gyrocal::calib::heldout`; `cargo run --release --example heldout` prints the same figures
//! as a table, and docs/stage2.md records them).
//!
//! 32 devices, four of each of the eight classes, device seeds 1 to 4, noise seeds 1 and 2.

use gyrocal::calib::heldout::{self, Trial};
use gyrocal::calib::settings::{FitSettings, Joins};
use gyrocal::calib::simulator::DeviceClass;

const DEVICES_PER_CLASS: u64 = 4;

fn trials(settings: &FitSettings) -> Vec<Trial> {
    heldout::standard_scenarios(DEVICES_PER_CLASS)
        .iter()
        .map(|s| heldout::trial(s, settings).unwrap())
        .collect()
}

fn ratios<'a>(trials: impl Iterator<Item = &'a Trial>) -> Vec<f64> {
    trials
        .flat_map(|t| t.axes.iter().map(|(_, a)| a.ratio))
        .collect()
}

/// The median target. Over 96 axes the median ratio's own sampling spread is about
/// 1.25 * 9% / sqrt(96) = 1.2% (an RMS over ~60 steps spreads by 1/sqrt(2 * 60) = 9%), so a
/// model that met the target only by luck of the seeds would sit within a percent or two of it.
const MEDIAN_TARGET: f64 = 1.1;

#[test]
fn the_default_fit_is_near_the_noise_floor_in_the_median_and_beats_the_continuous_curve() {
    let default = trials(&FitSettings::default());
    let continuous = trials(&FitSettings {
        joins: Joins::Continuous,
        ..FitSettings::default()
    });
    let median = heldout::median(&mut ratios(default.iter()));
    assert!(median <= MEDIAN_TARGET, "median {median}");
    // No class worse than the continuous curve (the default before mixed joins): the same
    // sessions are fitted both ways, so this compares models, not noise draws.
    for class in DeviceClass::ALL {
        let of =
            |t: &Vec<Trial>| heldout::median(&mut ratios(t.iter().filter(|t| t.class == class)));
        let (now, before) = (of(&default), of(&continuous));
        assert!(now <= before, "{}: {now} vs {before}", class.name());
    }
    // Every axis: measured worst 1.43 (a 41-rate session of the continuous Table 2 curve, whose
    // six kinks at 15 deg/s spacing the criterion cannot all afford); the 1.25 is not
    // met on every axis. This bound only catches a regression to the continuous curve's 1.56.
    let worst = ratios(default.iter()).into_iter().fold(0.0, f64::max);
    assert!(worst < 1.5, "worst {worst}");
}

#[test]
fn with_the_papers_linear_range_stage_2_stays_near_the_noise_floor() {
    let settings = FitSettings {
        linear_range_dps: Some(100.0),
        ..FitSettings::default()
    };
    let median = heldout::median(&mut ratios(trials(&settings).iter()));
    assert!(median <= MEDIAN_TARGET, "median {median}");
}

/// The fit's predicted held-out RMS (`cv_rms_stage2_dps`, Mallows' C_p) against what the held-out
/// RMS is in expectation over the held-out session's noise (computable here, the devices being
/// simulated). The prediction is a sum of squares over the fitted session's `n` steps, so it
/// scatters about its target by about `1 / sqrt(2 n)` of the noise's share: 11% at the smallest
/// sessions (41 rates), and the worst of 96 axes at about 2.5 of those widths. Measured 0.75 to
/// 1.20, median 0.99; the bounds 0.7 and 1.3 allow that spread (selection makes C_p a little
/// optimistic where the chosen curve misses a feature of the device), and the median within 5%
/// catches a biased estimate (the former five-fold figure: median 0.93, up to 2.79).
#[test]
fn the_predicted_held_out_figure_tracks_its_expectation_on_every_axis() {
    let trials = trials(&FitSettings::default());
    let mut over: Vec<f64> = trials
        .iter()
        .flat_map(|t| {
            t.axes
                .iter()
                .map(|(_, a)| a.cv_rms_dps.unwrap() / a.expected_rms_dps)
        })
        .collect();
    for (i, r) in over.iter().enumerate() {
        assert!(
            (0.7..=1.3).contains(r),
            "axis {i}: predicted / expected {r}"
        );
    }
    let median = heldout::median(&mut over);
    assert!((median - 1.0).abs() <= 0.05, "median {median}");
}

/// `--joins mixed-trend`: mixed, with the trend-filtered curve (adaptive L1 trend filtering,
/// `lambda` by C_p) replacing the piecewise one on the axes where its C_p is lower. Measured on
/// these 96 axes: held-out median 1.083 (default 1.081), worst 1.404 (default 1.431); in
/// expectation median 1.033 (equal) and worst 1.395 (default 1.564). The median bound is the
/// issue's target, as for the default (its sampling spread, 1.2%, is above the 0.2% between the
/// two). The worst bound is on the *expected* figure, which is free of the held-out session's
/// noise, so it can be held close: 1.42 against the measured 1.395 (its own estimation noise, a
/// change of curve on one 41-rate axis, is of that order), and the default's 1.564 fails it,
/// so it catches a regression to the default's worst axes. The prediction is held to the
/// same 0.7-1.3 of its expectation as the default's (measured 0.72-1.20; the trend curve's
/// degrees of freedom are its knots plus two).
#[test]
fn mixed_trend_joins_cut_the_worst_expected_axis_and_keep_the_median() {
    let trend = trials(&FitSettings {
        joins: Joins::MixedTrend,
        ..FitSettings::default()
    });
    let median = heldout::median(&mut ratios(trend.iter()));
    assert!(median <= MEDIAN_TARGET, "median {median}");
    let axes: Vec<_> = trend
        .iter()
        .flat_map(|t| t.axes.iter().map(|(_, a)| *a))
        .collect();
    let expected_worst = axes
        .iter()
        .map(|a| a.expected_rms_dps / a.held_out_floor_dps)
        .fold(0.0, f64::max);
    assert!(expected_worst < 1.42, "expected worst {expected_worst}");
    for (i, a) in axes.iter().enumerate() {
        let r = a.cv_rms_dps.unwrap() / a.expected_rms_dps;
        assert!(
            (0.7..=1.3).contains(&r),
            "axis {i}: predicted / expected {r}"
        );
    }
}

/// `gyrocal simulate --class`, `fit` and `evaluate` end to end: the Table 2 curve read literally
/// jumps at the ends of the range the paper leaves uncovered, and the fit reports those jumps.
#[test]
fn the_binary_finds_and_reports_the_jumps_of_table2_read_literally() {
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_gyrocal"))
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        out.stdout
    };
    let path = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    // Device seed 4 of the class: ±300 deg/s in 15 deg/s steps (41 rates), so the gap's ends
    // fall between the steps at -60 and -45 and at 45 and 60.
    for (seed, file) in [("1", "fit.csv"), ("2", "held-out.csv")] {
        let csv = run(&[
            "simulate",
            "--class",
            "table2-literal",
            "--device-seed",
            "4",
            "--seed",
            seed,
        ]);
        std::fs::write(path(file), csv).unwrap();
    }
    let coefficients = run(&["fit", "--format", "json", &path("fit.csv")]);
    std::fs::write(path("c.json"), &coefficients).unwrap();
    let set: serde_json::Value = serde_json::from_slice(&coefficients).unwrap();
    assert_eq!(set["settings"]["joins"], "mixed");
    let evaluation: serde_json::Value = serde_json::from_slice(&run(&[
        "evaluate",
        "--format",
        "json",
        "--coefficients",
        &path("c.json"),
        &path("held-out.csv"),
    ]))
    .unwrap();
    for axis in ["x", "y", "z"] {
        let metrics = &set["metrics"]["axes"][axis];
        let jumps = metrics["jumps"].as_array().unwrap();
        // Each gap end lowers the corrected output by about 0.08 deg/s (the error rises from
        // -0.084 to 0 at -50 and from 0 to 0.077 at 60), some ten times the 0.009 deg/s noise
        // of a step mean here; 3 noise-widths leaves room for the noise of the two lines that
        // meet there.
        for end in [-52.5, 52.5] {
            let found = jumps.iter().any(|j| {
                (j["at_dps"].as_f64().unwrap() - end).abs() < 2.0
                    && j["size_dps"].as_f64().unwrap() < 0.0
                    && j["size_over_noise"].as_f64().unwrap() > 3.0
            });
            assert!(found, "{axis}: no jump at {end}: {jumps:?}");
        }
        assert_eq!(metrics["jumps_within_noise"], false);
        assert_eq!(metrics["monotonic"], false);
        // Held out, within the worst ratio the class showed over 4 devices (1.41).
        let judged = &evaluation["axes"][axis];
        let ratio = judged["rms_stage2_dps"].as_f64().unwrap()
            / judged["noise_floor_dps"].as_f64().unwrap();
        assert!(ratio < 1.5, "{axis}: {ratio}");
    }
}
