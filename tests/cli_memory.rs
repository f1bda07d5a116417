//! `gyrocal fit` on a 1,000,000-row file stays under 64 MiB of peak RSS.
//!
//! One test in its own binary: the peak RSS of waited-for children is per process.

use std::process::{Command, Stdio};

#[test]
fn fitting_a_million_row_file_peaks_under_64_mib() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("million.csv");
    // 61 rates x 3 axes x 5465 samples = 1,000,095 rows.
    let simulate = Command::new(env!("CARGO_BIN_EXE_gyrocal"))
        .args(["simulate", "--samples", "5465"])
        .stdout(std::fs::File::create(&file).unwrap())
        .status()
        .unwrap();
    assert!(simulate.success());
    assert!(std::fs::metadata(&file).unwrap().len() > 30_000_000);

    let fit = Command::new(env!("CARGO_BIN_EXE_gyrocal"))
        .args(["fit", file.to_str().unwrap(), "--format", "json"])
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(fit.success());

    // SAFETY: getrusage writes one rusage struct into the zeroed value we own.
    let usage = unsafe {
        let mut usage: libc::rusage = std::mem::zeroed();
        assert_eq!(libc::getrusage(libc::RUSAGE_CHILDREN, &mut usage), 0);
        usage
    };
    // ru_maxrss is in KiB on Linux; it is the largest of the children (simulate streams too).
    let peak_mib = usage.ru_maxrss as f64 / 1024.0;
    assert!(peak_mib < 64.0, "peak RSS {peak_mib:.1} MiB");
}
