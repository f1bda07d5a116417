//! The `gyrocal` binary end to end: simulate, fit, evaluate and apply through files, and the
//! errors a user sees.

use gyrocal::ingest::{IngestOptions, read_csv};
use std::path::Path;
use std::process::{Command, Output};

fn gyrocal(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gyrocal"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn write(path: &Path, output: Output) {
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    std::fs::write(path, output.stdout).unwrap();
}

#[test]
fn simulate_fit_evaluate_and_apply_work_together_through_files() {
    let dir = tempfile::tempdir().unwrap();
    let fit_csv = dir.path().join("fit.csv");
    let held_out = dir.path().join("held-out.csv");
    let coefficients = dir.path().join("c.json");
    let corrected = dir.path().join("corrected.csv");
    let path = |p: &Path| p.to_str().unwrap().to_string();

    write(
        &fit_csv,
        gyrocal(&["simulate", "--seed", "1", "--time", "--temperature"]),
    );
    write(&held_out, gyrocal(&["simulate", "--seed", "2"]));
    write(
        &coefficients,
        gyrocal(&["fit", &path(&fit_csv), "--format", "json"]),
    );

    let table = gyrocal(&["fit", &path(&fit_csv)]);
    let report = String::from_utf8(table.stdout).unwrap();
    assert!(
        report.contains("Stage 1") && report.contains("Stage 2"),
        "{report}"
    );

    let evaluation = gyrocal(&[
        "evaluate",
        "--coefficients",
        &path(&coefficients),
        &path(&held_out),
        "--format",
        "json",
    ]);
    assert!(evaluation.status.success());
    let metrics: serde_json::Value = serde_json::from_slice(&evaluation.stdout).unwrap();
    // Held out, stage 2 leaves the noise of the held-out step means (the floor, sigma/sqrt(n) =
    // 0.1/sqrt(500) = 0.0045 deg/s) plus the fit's own error at each rate, about sqrt(20/61) of
    // the floor for ~20 curve parameters over 61 steps: an expected 1.15 x the floor, which the
    // RMS of 61 steps knows to 1/sqrt(2*61) = 9%; 1.5 is 3.4 sd above (1.02-1.28 measured over
    // seeds 1, 3, 5). Stage 1 leaves the Table 2 curve, 0.0335 deg/s RMS (33.3-34.3 mdps
    // measured), more than 31 mdps at 5 sd of its noise: so the reduction is at least
    // 1 - 1.5 * 0.0045 / 0.031 = 78% (83.5-86.9% measured).
    for axis in ["x", "y", "z"] {
        let m = &metrics["axes"][axis];
        let stage2 = m["rms_stage2_dps"].as_f64().unwrap();
        let floor = m["noise_floor_dps"].as_f64().unwrap();
        assert!(stage2 <= 1.5 * floor, "{axis}: {m}");
        assert!(m["reduction_pct"].as_f64().unwrap() >= 78.0, "{axis}: {m}");
    }

    write(
        &corrected,
        gyrocal(&[
            "apply",
            "--coefficients",
            &path(&coefficients),
            &path(&held_out),
        ]),
    );
    let text = std::fs::read_to_string(&corrected).unwrap();
    assert!(text.starts_with("axis,rate_dps,gx,gy,gz\n"));
    let corrected_session =
        read_csv(text.as_bytes(), &IngestOptions::default()).expect("apply writes a session");
    assert_eq!(corrected_session.rows, 91_500);
    for step in &corrected_session.steps {
        let m = &metrics["axes"][step.axis.name()];
        let row = metrics["steps"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["axis"] == step.axis.name() && r["rate_dps"] == step.rate_dps)
            .unwrap();
        // The mean of corrected samples equals the correction of the mean except where a
        // step's samples straddle a breakpoint: there the slope changes by at most 0.0025 for
        // the samples beyond it, which lie within a few noise widths (0.1 deg/s), so the two
        // differ by at most 0.0025 * 0.1 = 2.5e-4 deg/s.
        let via_samples = step.mean[step.axis.index()] - step.rate_dps;
        let via_mean = row["error_stage2_dps"].as_f64().unwrap();
        assert!(
            (via_samples - via_mean).abs() < 2.5e-4,
            "{} {}: {via_samples} vs {via_mean} (rms {})",
            step.axis,
            step.rate_dps,
            m["rms_stage2_dps"]
        );
    }
}

#[test]
fn a_bad_value_is_reported_with_its_line_and_column_and_a_nonzero_exit() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.csv");
    std::fs::write(
        &bad,
        "axis,rate_dps,gx,gy,gz\nx,10,10.1,0.0,0.0\nx,10,1O.2,0.0,0.0\n",
    )
    .unwrap();
    let output = gyrocal(&["fit", bad.to_str().unwrap()]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8(output.stderr).unwrap();
    assert!(
        stderr.contains("line 3, column 3 (gx)") && stderr.contains("\"1O.2\""),
        "{stderr}"
    );
    assert!(output.stdout.is_empty());
}

#[test]
fn a_session_too_short_to_fit_names_the_step_and_its_line() {
    let output = gyrocal(&["simulate", "--samples", "20"]);
    let dir = tempfile::tempdir().unwrap();
    let short = dir.path().join("short.csv");
    write(&short, output);
    let output = gyrocal(&["fit", short.to_str().unwrap()]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8(output.stderr).unwrap();
    assert!(
        stderr.contains("line 2") && stderr.contains("20"),
        "{stderr}"
    );
}

#[test]
fn bad_options_and_missing_files_are_refused_with_a_message() {
    let output = gyrocal(&["simulate", "--rates", "300:-300:10"]);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("--rates"));
    let output = gyrocal(&["fit", "/nonexistent/session.csv"]);
    assert_eq!(output.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&output.stderr).contains("/nonexistent/session.csv"));
}

/// `gyrocal` with `input` as its standard input.
fn gyrocal_with_stdin(args: &[&str], input: &[u8]) -> Output {
    use std::io::Write;
    let mut child = Command::new(env!("CARGO_BIN_EXE_gyrocal"))
        .args(args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the binary runs");
    let mut stdin = child.stdin.take().unwrap();
    let input = input.to_vec();
    // Written from another thread: the child's output pipe could fill while its input is fed.
    let feeder = std::thread::spawn(move || stdin.write_all(&input));
    let output = child.wait_with_output().unwrap();
    feeder.join().unwrap().unwrap();
    output
}

/// A regular file is read mapped, standard input streamed: `apply` writes the same bytes from
/// both, for layouts with and without time and temperature, CRLF line ends and a last line
/// without its newline, and stops at a bad row with the same output and message.
#[test]
fn apply_from_a_mapped_file_writes_what_it_writes_from_standard_input() {
    let dir = tempfile::tempdir().unwrap();
    let path = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let coefficients = path("c.json");
    write(
        Path::new(&path("fit.csv")),
        gyrocal(&["simulate", "--seed", "3"]),
    );
    write(
        Path::new(&coefficients),
        gyrocal(&["fit", "--format", "json", &path("fit.csv")]),
    );
    let simulated = gyrocal(&["simulate", "--seed", "4", "--time", "--temperature"]);
    assert!(simulated.status.success());
    let timed = String::from_utf8(simulated.stdout).unwrap();
    let plain = gyrocal(&["simulate", "--seed", "5", "--decimals", "shortest"]);
    let plain = String::from_utf8(plain.stdout).unwrap();
    let mut bad: Vec<&str> = plain.lines().take(5000).collect();
    bad.insert(3000, "y,10,1.0,2.0,zz");
    let sessions = [
        timed.clone(),
        timed.replace('\n', "\r\n"),
        plain.trim_end().to_string(),
        bad.join("\n"),
    ];
    for (i, session) in sessions.iter().enumerate() {
        let file = path(&format!("s{i}.csv"));
        std::fs::write(&file, session).unwrap();
        for decimals in [None, Some("3")] {
            let mut args = vec!["apply", "--coefficients", &coefficients];
            if let Some(d) = decimals {
                args.extend(["--decimals", d]);
            }
            let from_file = gyrocal(&[&args[..], &[&file[..]]].concat());
            let from_stdin = gyrocal_with_stdin(&[&args[..], &["-"]].concat(), session.as_bytes());
            assert_eq!(
                from_file.status.code(),
                from_stdin.status.code(),
                "session {i}"
            );
            assert!(
                from_file.stdout == from_stdin.stdout,
                "session {i}, decimals {decimals:?}: outputs differ"
            );
            let message = String::from_utf8_lossy(&from_file.stderr);
            assert_eq!(
                message.replace(&file, "-"),
                String::from_utf8_lossy(&from_stdin.stderr),
                "session {i}"
            );
            if i == 3 {
                assert!(message.contains("line 3001, column 5 (gz)"), "{message}");
                assert!(!from_file.stdout.is_empty());
            } else {
                assert!(from_file.status.success(), "{message}");
                assert_eq!(
                    from_file.stdout.iter().filter(|&&b| b == b'\n').count(),
                    session.trim_end().lines().count(),
                    "session {i}: one line out for every line in"
                );
            }
        }
    }
}
