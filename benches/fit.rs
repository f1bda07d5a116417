//! Parse + fit of whole sessions, the way `gyrocal fit` and the server run them.
//!
//! `cargo bench --bench fit`

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use gyrocal::calib::fit::fit;
use gyrocal::calib::settings::FitSettings;
use gyrocal::calib::simulator::{DeviceModel, SessionPlan, simulate};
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
}

criterion_group!(fit_benches, benches);
criterion_main!(fit_benches);
