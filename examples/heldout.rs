//! Held-out stage-2 accuracy over the simulated device classes: every device is fitted on one
//! session and judged on a second with fresh noise (`gyrocal::calib::heldout`).
//!
//! `cargo run --release --example heldout -- [DEVICES_PER_CLASS] [--linear-range DPS]
//!  [--joins continuous|independent|mixed|trend|mixed-trend] [--verbose] [--kfold K] [--oracle]
//!  [--first-seed S]`
//!
//! Prints, per class, the median and worst ratio of held-out stage-2 RMS to the held-out noise
//! floor over the axes of its devices, the same for its expectation over the held-out noise
//! (`AxisOutcome::expected_rms_dps`), the mean segment count, and the fit's predicted held-out
//! figure (`cv_rms_stage2_dps`) against the held-out one and against its expectation; then the
//! same over all devices.
//!
//! With `--oracle`, also the oracle of every axis (`gyrocal::calib::heldout::oracle`): the best
//! expected held-out figure a curve of our segment form reaches when its structure is chosen
//! knowing the simulated truth, against the fit's own; per class and over all axes.
//!
//! With `--kfold K`, also a K-fold cross-validation over steps that re-selects the model in
//! every fold (fold `j`: every K-th step of each axis from the `j`-th, fitted on the others),
//! against the same figures, to compare the two predictions of the held-out RMS.

use gyrocal::calib::axis_map::AxisMap;
use gyrocal::calib::fit::fit;
use gyrocal::calib::heldout::oracle::{OracleTrial, oracle};
use gyrocal::calib::heldout::{self, Trial};
use gyrocal::calib::metrics::evaluate;
use gyrocal::calib::settings::{FitSettings, Joins};
use gyrocal::calib::simulator::{DeviceClass, Scenario};

/// The K-fold cross-validated stage-2 RMS of the fitted session of `scenario`, per axis: the
/// model is selected again on every training set, each step predicted by the fit without it.
fn kfold_rms(scenario: &Scenario, settings: &FitSettings, k: usize) -> AxisMap<f64> {
    let steps = heldout::session_steps(scenario, heldout::FIT_SEED);
    // Each step's index among the steps of its axis, in session order (rate ascending).
    let mut seen = AxisMap::from_fn(|_| 0usize);
    let index: Vec<usize> = steps
        .iter()
        .map(|s| {
            let i = seen[s.axis];
            seen[s.axis] += 1;
            i
        })
        .collect();
    let mut squares = AxisMap::from_fn(|_| 0.0);
    let mut counts = AxisMap::from_fn(|_| 0usize);
    for fold in 0..k {
        let (held, kept): (Vec<_>, Vec<_>) =
            steps.iter().zip(&index).partition(|(_, i)| **i % k == fold);
        let kept: Vec<_> = kept.into_iter().map(|(s, _)| s.clone()).collect();
        let held: Vec<_> = held.into_iter().map(|(s, _)| s.clone()).collect();
        let fitted = fit(&kept, settings)
            .unwrap_or_else(|e| panic!("fold {fold}: {e}"))
            .coefficients;
        let judged = evaluate(&fitted.correction(), &held);
        for (axis, errors) in judged.axes.iter() {
            squares[axis] += errors.rms_stage2_dps.powi(2) * errors.steps as f64;
            counts[axis] += errors.steps;
        }
    }
    AxisMap::from_fn(|axis| (squares[axis] / counts[axis] as f64).sqrt())
}

fn main() {
    let mut args = std::env::args().skip(1);
    let mut per_class = 4;
    let mut settings = FitSettings::default();
    let mut verbose = false;
    let mut kfold = None;
    let mut with_oracle = false;
    let mut first_seed = 1;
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
                    Some("trend") => Joins::Trend,
                    Some("mixed-trend") => Joins::MixedTrend,
                    other => panic!("--joins {other:?}"),
                }
            }
            "--verbose" => verbose = true,
            "--oracle" => with_oracle = true,
            "--first-seed" => first_seed = args.next().expect("S").parse().expect("S"),
            "--kfold" => kfold = Some(args.next().expect("K").parse::<usize>().expect("K")),
            n => per_class = n.parse().expect("DEVICES_PER_CLASS"),
        }
    }
    let started = std::time::Instant::now();
    let scenarios = scenarios(first_seed, per_class);
    let trials: Vec<Trial> = scenarios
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
    if let Some(k) = kfold {
        compare_kfold(&trials, &scenarios, &settings, k);
    }
    if with_oracle {
        compare_oracle(&trials, &scenarios, &settings, verbose);
    }
}

/// `per_class` device seeds from `first` of every class (seeds 1.. are
/// `heldout::standard_scenarios`).
fn scenarios(first: u64, per_class: u64) -> Vec<Scenario> {
    DeviceClass::ALL
        .into_iter()
        .flat_map(|class| (first..first + per_class).map(move |seed| class.scenario(seed)))
        .collect()
}

/// The fit's expected held-out figure against the oracle's, per axis (verbose) and per class:
/// medians, worst, and the axes above 1.25x the floor.
fn compare_oracle(trials: &[Trial], scenarios: &[Scenario], settings: &FitSettings, verbose: bool) {
    let started = std::time::Instant::now();
    let oracles: Vec<OracleTrial> = scenarios
        .iter()
        .map(|s| {
            oracle(s, settings)
                .unwrap_or_else(|e| panic!("{} {}: {e}", s.class.name(), s.device_seed))
        })
        .collect();
    println!();
    if verbose {
        for (t, o) in trials.iter().zip(&oracles) {
            for ((axis, a), (_, b)) in t.axes.iter().zip(o.axes.iter()) {
                let full = b.full.as_ref().map_or("-".to_string(), |f| {
                    format!("{:.3} ({} p)", f.expected_ratio, f.parameters)
                });
                println!(
                    "{:15} seed {:2} {axis} rates {:3} fit expected {:.3} held-out {:.3} | oracle expected {:.3} held-out {:.3} ({} p, {}) | full truth {full}",
                    t.class.name(),
                    t.device_seed,
                    t.rates,
                    a.expected_rms_dps / a.held_out_floor_dps,
                    a.ratio,
                    b.best.expected_ratio,
                    b.best.held_out_ratio,
                    b.best.parameters,
                    b.best.structure,
                );
            }
        }
        println!();
    }
    println!(
        "| class | fit expected median | fit expected worst | oracle expected median | oracle expected worst | full truth expected median | full truth expected worst | oracle held-out median | oracle held-out worst | axes > 1.25 expected: fit / oracle | fit expected / oracle (max) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let row = |name: &str, pick: &dyn Fn(&Trial) -> bool| {
        let mut fit = Vec::new();
        let mut best = Vec::new();
        let mut full = Vec::new();
        let mut best_held = Vec::new();
        let mut gap: f64 = 0.0;
        for (t, o) in trials.iter().zip(&oracles).filter(|(t, _)| pick(t)) {
            for ((_, a), (_, b)) in t.axes.iter().zip(o.axes.iter()) {
                let e = a.expected_rms_dps / a.held_out_floor_dps;
                fit.push(e);
                best.push(b.best.expected_ratio);
                best_held.push(b.best.held_out_ratio);
                full.extend(b.full.as_ref().map(|f| f.expected_ratio));
                gap = gap.max(e / b.best.expected_ratio);
            }
        }
        let worst = |v: &[f64]| v.iter().cloned().fold(f64::NAN, f64::max);
        let over = |v: &[f64]| v.iter().filter(|&&r| r > 1.25).count();
        let (fit_over, best_over) = (over(&fit), over(&best));
        let (fit_worst, best_worst, full_worst, held_worst) =
            (worst(&fit), worst(&best), worst(&full), worst(&best_held));
        println!(
            "| {name} | {:.3} | {fit_worst:.3} | {:.3} | {best_worst:.3} | {:.3} | {full_worst:.3} | {:.3} | {held_worst:.3} | {fit_over} / {best_over} of {} | {gap:.3} |",
            heldout::median(&mut fit),
            heldout::median(&mut best),
            heldout::median(&mut full),
            heldout::median(&mut best_held),
            best.len(),
        );
    };
    for class in DeviceClass::ALL {
        row(class.name(), &|t: &Trial| t.class == class);
    }
    row("**all**", &|_: &Trial| true);
    eprintln!("oracles in {:.1?}", started.elapsed());
}

/// The C_p prediction (`cv_rms_stage2_dps`) and a re-selecting K-fold one, each over the
/// held-out RMS and over its expectation: the span, the median absolute deviation from 1, and
/// the axes within 20% of the held-out figure.
fn compare_kfold(trials: &[Trial], scenarios: &[Scenario], settings: &FitSettings, k: usize) {
    let mut rows: Vec<[f64; 4]> = Vec::new();
    for (t, scenario) in trials.iter().zip(scenarios) {
        let folds = kfold_rms(scenario, settings, k);
        for (axis, a) in t.axes.iter() {
            let cp = a.cv_rms_dps.unwrap_or(f64::NAN);
            rows.push([
                cp / a.held_out_rms_dps,
                folds[axis] / a.held_out_rms_dps,
                cp / a.expected_rms_dps,
                folds[axis] / a.expected_rms_dps,
            ]);
        }
    }
    println!();
    println!(
        "| estimator / target | min | max | median abs(ratio - 1) | axes within 20% of target |"
    );
    println!("|---|---|---|---|---|");
    let names = [
        "C_p / held-out",
        "{k}-fold / held-out",
        "C_p / expected",
        "{k}-fold / expected",
    ];
    for (c, name) in names.iter().enumerate() {
        let values: Vec<f64> = rows.iter().map(|r| r[c]).collect();
        let lo = values.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = values.iter().cloned().fold(0.0, f64::max);
        let mut deviation: Vec<f64> = values.iter().map(|v| (v - 1.0).abs()).collect();
        let within = values.iter().filter(|v| (**v - 1.0).abs() <= 0.2).count();
        println!(
            "| {} | {lo:.2} | {hi:.2} | {:.3} | {within} of {} |",
            name.replace("{k}", &k.to_string()),
            heldout::median(&mut deviation),
            values.len()
        );
    }
}
