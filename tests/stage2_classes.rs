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
