//! Parse + fit of whole sessions, the way `gyrocal fit` and the server run them.
//!
//! `cargo bench --bench fit`

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use gyrocal::calib::axis::Axis;
use gyrocal::calib::fit::fit;
use gyrocal::calib::settings::{FitSettings, Joins};
use gyrocal::calib::simulator::{DeviceModel, SessionPlan, simulate};
use gyrocal::calib::steps::Step;
use gyrocal::ingest::{self, CsvColumns, IngestOptions};
use std::hint::black_box;

fn session_csv(samples_per_step: usize) -> Vec<u8> {
    let plan = SessionPlan {
        samples_per_step,
        ..SessionPlan::default()
    };
    let mut csv = Vec::new();
    // Five decimals, as `gyrocal simulate` and a logger write them: about 33 bytes a row.
    let columns = CsvColumns {
        decimals: Some(5),
        ..CsvColumns::default()
    };
    ingest::write_csv(&mut csv, simulate(&DeviceModel::paper(), &plan), columns)
        .expect("writing to memory");
    csv
}

/// Steps of the paper device at `rates` evenly spaced rates per axis over ±300 deg/s, each the
/// mean of 100 samples of 0.1 deg/s noise, aggregated directly (the fit sees only aggregates;
/// writing and parsing millions of rows would dwarf what this measures).
fn many_rate_steps(rates: usize) -> Vec<Step> {
    use gyrocal::calib::simulator::rng::Xoshiro256StarStar;
    let device = DeviceModel::paper();
    let mut noise = Xoshiro256StarStar::for_stream(1, 9);
    let (count, sigma) = (100u64, 0.1);
    let mut steps = Vec::with_capacity(3 * rates);
    for axis in Axis::ALL {
        for i in 0..rates {
            let rate = -300.0 + 600.0 * i as f64 / (rates - 1) as f64;
            let mut w = [0.0; 3];
            w[axis.index()] = rate;
            let clean = device.true_output(w);
            let mean = clean.map(|c| c + sigma / (count as f64).sqrt() * noise.gaussian());
            let v = sigma * sigma;
            steps.push(Step {
                axis,
                rate_dps: rate,
                count,
                mean,
                covariance: [[v, 0.0, 0.0], [0.0, v, 0.0], [0.0, 0.0, v]],
                temperature_c: None,
            });
        }
    }
    steps
}

fn parse_and_fit(csv: &[u8]) {
    let session = ingest::read_csv(csv, &IngestOptions::default()).expect("a valid session");
    black_box(fit(&session.steps, &FitSettings::default()).expect("a fit"));
}

fn benches(c: &mut Criterion) {
    // 61 rates x 3 axes x 500 samples = 91,500 rows.
    let standard = session_csv(500);
    // 61 x 3 x 5465 = 1,000,095 rows.
    let million = session_csv(5465);
    let steps = ingest::read_csv(&standard[..], &IngestOptions::default())
        .expect("a valid session")
        .steps;

    let mut group = c.benchmark_group("session");
    group.sample_size(50);
    group.throughput(Throughput::Bytes(standard.len() as u64));
    group.bench_function("standard 91,500 rows: parse + fit", |b| {
        b.iter(|| parse_and_fit(&standard))
    });
    group.bench_function("standard 91,500 rows: parse only", |b| {
        b.iter(|| black_box(ingest::read_csv(&standard[..], &IngestOptions::default())))
    });
    group.throughput(Throughput::Bytes(million.len() as u64));
    group.sample_size(20);
    group.bench_function("1,000,095 rows: parse + fit", |b| {
        b.iter(|| parse_and_fit(&million))
    });
    group.finish();

    c.bench_function("fit only (183 steps)", |b| {
        b.iter(|| black_box(fit(&steps, &FitSettings::default())))
    });

    // The cost as the number of rates per axis grows, up to the step cap (65,536 steps in all:
    // 21,845 per axis).
    let mut group = c.benchmark_group("fit only, rates per axis");
    group.sample_size(10);
    for rates in [500, 2000, 21_845] {
        let steps = many_rate_steps(rates);
        group.bench_function(format!("{rates}"), |b| {
            b.iter(|| black_box(fit(&steps, &FitSettings::default()).expect("a fit")))
        });
    }
    group.finish();
    // The same with the trend-filtered joins (`--joins trend` and `mixed-trend`, not default).
    let mut group = c.benchmark_group("fit only, trend joins, rates per axis");
    group.sample_size(10);
    for rates in [2000, 21_845] {
        let steps = many_rate_steps(rates);
        for joins in [Joins::Trend, Joins::MixedTrend] {
            let settings = FitSettings {
                joins,
                ..FitSettings::default()
            };
            group.bench_function(format!("{joins:?} {rates}"), |b| {
                b.iter(|| black_box(fit(&steps, &settings).expect("a fit")))
            });
        }
    }
    group.finish();
}

criterion_group!(fit_benches, benches);
criterion_main!(fit_benches);
