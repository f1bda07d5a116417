//! Ingest throughput: `read_csv` on in-memory sessions, and `write_csv`.
//!
//! The sessions are made here by a small deterministic generator (no simulator dependency):
//! 61 rates x 3 axes x 500 samples, rows such as `z,-120,-121.47683,0.02170,-0.23349`.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use gyrocal::calib::axis::Axis;
use gyrocal::calib::sample::Sample;
use gyrocal::ingest::{CsvColumns, IngestOptions, read_csv, read_json, write_csv};
use std::fmt::Write as _;
use std::hint::black_box;

const RATES: usize = 61;
const SAMPLES_PER_STEP: usize = 500;

/// xorshift64*: enough noise for plausible digits, identical on every run.
struct Noise(u64);

impl Noise {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let bits = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11;
        bits as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

fn samples(samples_per_step: usize) -> Vec<Sample> {
    let mut noise = Noise(0x9e37_79b9_7f4a_7c15);
    let mut out = Vec::with_capacity(3 * RATES * samples_per_step);
    for axis in Axis::ALL {
        for r in 0..RATES {
            let rate_dps = -300.0 + 10.0 * r as f64;
            for i in 0..samples_per_step {
                let mut gyro = [0.0; 3];
                for (k, g) in gyro.iter_mut().enumerate() {
                    let signal = if k == axis.index() {
                        rate_dps * 1.0123
                    } else {
                        0.0
                    };
                    *g = signal + 0.3 * noise.next() + 0.05 * k as f64;
                }
                out.push(Sample {
                    axis,
                    rate_dps,
                    gyro,
                    t_s: Some(i as f64 * 0.01),
                    temp_c: Some(25.0 + 0.5 * noise.next()),
                });
            }
        }
    }
    out
}

/// Five decimals, as a rate-table export prints them: about 35 bytes a row.
fn csv(samples: &[Sample], time_and_temperature: bool) -> Vec<u8> {
    let mut text = String::with_capacity(samples.len() * 48);
    text.push_str("axis,rate_dps,gx,gy,gz");
    if time_and_temperature {
        text.push_str(",t_s,temp_c");
    }
    text.push('\n');
    for s in samples {
        let _ = write!(text, "{},{}", s.axis, s.rate_dps);
        for g in s.gyro {
            let _ = write!(text, ",{g:.5}");
        }
        if time_and_temperature {
            let _ = write!(text, ",{:.2},{:.2}", s.t_s.unwrap(), s.temp_c.unwrap());
        }
        text.push('\n');
    }
    text.into_bytes()
}

fn json(samples: &[Sample]) -> Vec<u8> {
    let mut text = String::from("{\"steps\": [");
    for (i, step) in samples.chunks(SAMPLES_PER_STEP).enumerate() {
        if i > 0 {
            text.push(',');
        }
        let _ = write!(
            text,
            "\n{{\"axis\": \"{}\", \"rate_dps\": {}, \"samples\": [",
            step[0].axis, step[0].rate_dps
        );
        for (j, s) in step.iter().enumerate() {
            let sep = if j > 0 { "," } else { "" };
            let [x, y, z] = s.gyro;
            let _ = write!(text, "{sep}[{x:.5},{y:.4},{z:.4}]");
        }
        text.push_str("]}");
    }
    text.push_str("]}\n");
    text.into_bytes()
}

fn bench_read(c: &mut Criterion) {
    let options = IngestOptions::default();
    let standard = samples(SAMPLES_PER_STEP);
    let json_text = json(&standard);
    let inputs = [
        ("standard_91500_rows", csv(&standard, false)),
        ("standard_with_t_s_temp_c", csv(&standard, true)),
        // 61 x 3 x 5464 = 999,912 rows.
        ("one_million_rows", csv(&samples(5464), false)),
    ];
    drop(standard);
    let mut group = c.benchmark_group("read_csv");
    for (name, data) in &inputs {
        assert!(read_csv(&data[..], &options).is_ok());
        group.throughput(Throughput::Bytes(data.len() as u64));
        group.bench_function(*name, |b| {
            b.iter(|| read_csv(black_box(&data[..]), &options).unwrap())
        });
    }
    group.finish();

    let data = json_text;
    let mut group = c.benchmark_group("read_json");
    group.sample_size(20);
    group.throughput(Throughput::Bytes(data.len() as u64));
    group.bench_function("standard_91500_samples", |b| {
        b.iter(|| read_json(black_box(&data[..]), &options).unwrap())
    });
    group.finish();
}

fn bench_write(c: &mut Criterion) {
    let million = samples(5464);
    let mut group = c.benchmark_group("write_csv");
    group.sample_size(10);
    group.throughput(Throughput::Elements(million.len() as u64));
    let mut out = Vec::with_capacity(64 << 20);
    group.bench_function("one_million_rows", |b| {
        b.iter(|| {
            out.clear();
            write_csv(&mut out, million.iter().copied(), CsvColumns::default()).unwrap();
            black_box(out.len())
        })
    });
    group.finish();
}

criterion_group!(benches, bench_read, bench_write);
criterion_main!(benches);
