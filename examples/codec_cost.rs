//! What it costs to keep a session's raw bytes: CPU time (this thread's, so other load on the
//! machine disturbs it less than wall time) and stored size of the candidate codecs on one
//! session file, and SHA-256 and decoding for scale (BENCHMARKS.md, "Uploads against the fit
//! ceiling").
//!
//! `cargo run --release --example codec_cost -- SESSION_FILE [RUNS=15]`
//! (e.g. the standard session: `gyrocal simulate --seed 1 > session.csv`). Prints, per codec,
//! the median CPU milliseconds of RUNS runs and the stored bytes.

use sha2::Digest;
use std::time::Duration;
use zstd::zstd_safe::CParameter;

fn thread_cpu() -> Duration {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid timespec for the call to write.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    Duration::new(t.tv_sec as u64, t.tv_nsec as u32)
}

fn median_ms(runs: usize, mut f: impl FnMut() -> usize) -> (f64, usize) {
    let mut times = Vec::with_capacity(runs);
    let mut size = 0;
    for _ in 0..runs {
        let start = thread_cpu();
        size = std::hint::black_box(f());
        times.push((thread_cpu() - start).as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    (times[runs / 2], size)
}

fn zstd_with(body: &[u8], level: i32, params: &[CParameter]) -> Vec<u8> {
    let mut c = zstd::bulk::Compressor::new(level).unwrap();
    for p in params {
        c.set_parameter(*p).unwrap();
    }
    c.compress(body).unwrap()
}

fn main() {
    let mut args = std::env::args().skip(1);
    let path = args.next().expect("usage: codec_cost SESSION_FILE [RUNS]");
    let runs: usize = args.next().and_then(|r| r.parse().ok()).unwrap_or(15);
    let body = std::fs::read(&path).unwrap();
    println!(
        "{path}: {} bytes, median of {runs} runs, thread CPU time",
        body.len()
    );
    let report = |name: &str, (ms, size): (f64, usize)| {
        println!("{name:<44} {ms:>7.2} ms {size:>10} bytes");
    };
    report(
        "zstd level 1 (zstd::bulk::compress, as stored)",
        median_ms(runs, || zstd::bulk::compress(&body, 1).unwrap().len()),
    );
    for level in [-1, 2, 3] {
        report(
            &format!("zstd level {level}"),
            median_ms(runs, || zstd_with(&body, level, &[]).len()),
        );
    }
    use CParameter::*;
    let variants: [(&str, Vec<CParameter>); 8] = [
        ("zstd 1, hash log 10", vec![HashLog(10)]),
        ("zstd 1, hash log 11", vec![HashLog(11)]),
        ("zstd 1, hash log 12", vec![HashLog(12)]),
        (
            "zstd 1, hash log 12, window log 17",
            vec![HashLog(12), WindowLog(17)],
        ),
        ("zstd 1, hash log 16", vec![HashLog(16)]),
        ("zstd 1, min match 7", vec![MinMatch(7)]),
        ("zstd 1, min match 5", vec![MinMatch(5)]),
        ("zstd 1, window log 17", vec![WindowLog(17)]),
    ];
    for (name, params) in &variants {
        report(name, median_ms(runs, || zstd_with(&body, 1, params).len()));
    }
    report(
        "lz4_flex block (compress_prepend_size)",
        median_ms(runs, || lz4_flex::compress_prepend_size(&body).len()),
    );
    report(
        "lz4_flex frame",
        median_ms(runs, || {
            use std::io::Write;
            let mut e = lz4_flex::frame::FrameEncoder::new(Vec::new());
            e.write_all(&body).unwrap();
            e.finish().unwrap().len()
        }),
    );
    report(
        "gzip fast (flate2, miniz_oxide)",
        median_ms(runs, || {
            use std::io::Write;
            let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
            e.write_all(&body).unwrap();
            e.finish().unwrap().len()
        }),
    );
    report(
        "SHA-256",
        median_ms(runs, || sha2::Sha256::digest(&body).len()),
    );
    let frame = zstd::bulk::compress(&body, 1).unwrap();
    report(
        "zstd level 1 decode (streaming, as ingest reads)",
        median_ms(runs, || {
            use std::io::Read;
            let mut out = Vec::with_capacity(body.len());
            zstd::stream::read::Decoder::new(&frame[..])
                .unwrap()
                .read_to_end(&mut out)
                .unwrap()
        }),
    );
    let gz = {
        use std::io::Write;
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        e.write_all(&body).unwrap();
        e.finish().unwrap()
    };
    report(
        "gzip decode (flate2, miniz_oxide)",
        median_ms(runs, || {
            use std::io::Read;
            let mut out = Vec::with_capacity(body.len());
            flate2::read::MultiGzDecoder::new(&gz[..])
                .read_to_end(&mut out)
                .unwrap()
        }),
    );
}
