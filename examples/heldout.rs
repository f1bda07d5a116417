//! Held-out stage-2 accuracy over the simulated device classes: every device is fitted on one
//! session and judged on a second with fresh noise (`gyrocal::calib::heldout`).
//!
//! `cargo run --release --example heldout -- [DEVICES_PER_CLASS] [--linear-range DPS]
//!  [--joins continuous|independent|mixed] [--verbose]`
//!
//! Prints, per class, the median and worst ratio of held-out stage-2 RMS to the held-out noise
//! floor over the axes of its devices, the same for its expectation over the held-out noise
//! (`AxisOutcome::expected_rms_dps`), the mean segment count, and the fit's predicted held-out
//! figure (`cv_rms_stage2_dps`) against the held-out one and against its expectation; then the
//! same over all devices.

use gyrocal::calib::heldout::{self, Trial};
use gyrocal::calib::settings::{FitSettings, Joins};
use gyrocal::calib::simulator::DeviceClass;

fn main() {
    let mut args = std::env::args().skip(1);
    let mut per_class = 4;
    let mut settings = FitSettings::default();
    let mut verbose = false;
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--linear-range" => {
                settings.linear_range_dps = Some(args.next().expect("DPS").parse().expect("DPS"))
            }
            "--joins" => {
                settings.joins = match args.next().as_deref() {
                    Some("continuous") => Joins::Continuous,
                    Some("independent") => Joins::Independent,
                    Some("mixed") => Joins::Mixed,
                    other => panic!("--joins {other:?}"),
                }
            }
            "--verbose" => verbose = true,
            n => per_class = n.parse().expect("DEVICES_PER_CLASS"),
        }
    }
    let started = std::time::Instant::now();
    let trials: Vec<Trial> = heldout::standard_scenarios(per_class)
        .iter()
        .map(|s| {
            heldout::trial(s, &settings)
                .unwrap_or_else(|e| panic!("{} {}: {e}", s.class.name(), s.device_seed))
        })
        .collect();
    if verbose {
        for t in &trials {
            for (axis, a) in t.axes.iter() {
                println!(
                    "{:15} seed {:2} {axis} rates {:3} ratio {:.3} expected {:.3} segments {:2} cv/held-out {:.3} cv/expected {:.3} jump/floor {:.2}",
                    t.class.name(),
                    t.device_seed,
                    t.rates,
                    a.ratio,
                    a.expected_rms_dps / a.held_out_floor_dps,
                    a.segments,
                    a.cv_rms_dps.unwrap_or(f64::NAN) / a.held_out_rms_dps,
                    a.cv_rms_dps.unwrap_or(f64::NAN) / a.expected_rms_dps,
                    a.max_jump_dps / a.held_out_floor_dps,
                );
            }
        }
    }
    println!(
        "| class | devices | median ratio | worst ratio | expected median | expected worst | mean segments | cv / held-out (min..max) | cv / expected (min..max) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let row = |name: &str, trials: Vec<&Trial>| {
        let outcomes: Vec<_> = trials
            .iter()
            .flat_map(|t| t.axes.iter().map(|(_, a)| *a))
            .collect();
        let mut ratios: Vec<f64> = outcomes.iter().map(|a| a.ratio).collect();
        let worst = ratios.iter().cloned().fold(0.0, f64::max);
        let segments =
            outcomes.iter().map(|a| a.segments as f64).sum::<f64>() / outcomes.len() as f64;
        let cv: Vec<f64> = outcomes
            .iter()
            .map(|a| a.cv_rms_dps.unwrap_or(f64::NAN) / a.held_out_rms_dps)
            .collect();
        let span = |values: &[f64]| {
            values.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &c| {
                (lo.min(c), hi.max(c))
            })
        };
        let (cv_lo, cv_hi) = span(&cv);
        let cv_expected: Vec<f64> = outcomes
            .iter()
            .map(|a| a.cv_rms_dps.unwrap_or(f64::NAN) / a.expected_rms_dps)
            .collect();
        let (cve_lo, cve_hi) = span(&cv_expected);
        let mut expected: Vec<f64> = outcomes
            .iter()
            .map(|a| a.expected_rms_dps / a.held_out_floor_dps)
            .collect();
        let expected_worst = expected.iter().cloned().fold(0.0, f64::max);
        println!(
            "| {name} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.1} | {:.2}..{:.2} | {:.2}..{:.2} |",
            trials.len(),
            heldout::median(&mut ratios),
            worst,
            heldout::median(&mut expected),
            expected_worst,
            segments,
            cv_lo,
            cv_hi,
            cve_lo,
            cve_hi
        );
    };
    for class in DeviceClass::ALL {
        row(
            class.name(),
            trials.iter().filter(|t| t.class == class).collect(),
        );
    }
    row("**all**", trials.iter().collect());
    eprintln!("{} devices in {:.1?}", trials.len(), started.elapsed());
}
