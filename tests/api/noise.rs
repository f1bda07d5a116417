//! `gyrocal simulate --static` and `gyrocal noise` end to end, through the real binary: the
//! overlapping Allan deviation against allantools' (fixture), the intervals, the figures on a
//! simulated hour, and the errors of bad static records.

use serde_json::Value;
use std::io::Write;
use std::process::{Command, Output, Stdio};

fn gyrocal(args: &[&str], stdin: Option<&[u8]>) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_gyrocal"))
        .args(args)
        .stdin(if stdin.is_some() {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary runs");
    if let Some(bytes) = stdin {
        child.stdin.take().unwrap().write_all(bytes).unwrap();
    }
    child.wait_with_output().unwrap()
}

fn ok(output: Output) -> Vec<u8> {
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    output.stdout
}

fn fixture() -> Value {
    serde_json::from_str(include_str!("../fixtures/noise/allantools-oadev.json")).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn relative(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

/// The record of the fixture, written by the same command (scripts/allan-fixture.py).
fn fixture_record() -> Vec<u8> {
    let made_by = fixture()["made_by"].as_str().unwrap().to_string();
    let command = made_by
        .split("gyrocal ")
        .nth(1)
        .and_then(|rest| rest.split(';').next())
        .unwrap()
        .to_string();
    let args: Vec<&str> = command.split(' ').collect();
    ok(gyrocal(&args, None))
}

#[test]
fn overlapping_adev_equals_allantools_within_1e_9() {
    let fixture = fixture();
    let csv = ok(gyrocal(
        &["noise", "-", "--format", "json", "--per-octave", "4"],
        Some(&fixture_record()),
    ));
    let report: Value = serde_json::from_slice(&csv).unwrap();
    assert_eq!(report["samples"], fixture["samples"]);
    for (i, axis) in ["x", "y", "z"].into_iter().enumerate() {
        let ours = &report["axes"][i];
        assert_eq!(ours["axis"], axis);
        let theirs = &fixture["axes"][axis];
        let (tau, adev) = (floats(&ours["tau_s"]), floats(&ours["adev_dps"]));
        let (want_tau, want_adev) = (floats(&theirs["tau_s"]), floats(&theirs["adev_dps"]));
        assert_eq!(tau.len(), want_tau.len(), "axis {axis}");
        for k in 0..tau.len() {
            assert!(relative(tau[k], want_tau[k]) < 1e-12, "axis {axis} tau {k}");
            // 1e-9, the bound: both sum the centred rates in f64, allantools naively
            // (numpy's cumsum), gyrocal compensated (cascaded TwoSum); measured 2.9e-15 at worst.
            let error = relative(adev[k], want_adev[k]);
            assert!(
                error < 1e-9,
                "axis {axis} tau {}: {} vs allantools {} ({error:e})",
                tau[k],
                adev[k],
                want_adev[k]
            );
        }
    }
}

#[test]
fn edf_and_chi_squared_intervals_equal_allantools() {
    use gyrocal::calib::noise::{NoiseType, chi_squared_interval, edf_simple};
    let fixture = fixture();
    let phase_points = fixture["samples"].as_u64().unwrap() as usize + 1;
    let ms: Vec<usize> = fixture["m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m.as_u64().unwrap() as usize)
        .collect();
    for (name, noise) in [
        ("white_fm", NoiseType::WhiteFm),
        ("flicker_fm", NoiseType::FlickerFm),
        ("random_walk_fm", NoiseType::RandomWalkFm),
    ] {
        let want = floats(&fixture["edf_simple"][name]);
        for (m, want) in ms.iter().zip(want) {
            let got = edf_simple(phase_points, *m, noise);
            // The same formulas in f64; below 1, gyrocal takes 1 (edf_simple's doc).
            let want = want.max(1.0);
            assert!(relative(got, want) < 1e-12, "{name} m {m}: {got} vs {want}");
        }
    }
    for case in fixture["intervals"].as_array().unwrap() {
        let (dev, edf) = (case["dev"].as_f64().unwrap(), case["edf"].as_f64().unwrap());
        let want = floats(&case["ci"]);
        let got = chi_squared_interval(dev, edf, fixture["confidence"].as_f64().unwrap());
        for side in 0..2 {
            // statrs inverts the chi-squared CDF numerically, scipy by its own series: they
            // agree to 1e-9 here, which matters nothing beside a chi-squared spread.
            let error = relative(got[side], want[side]);
            assert!(
                error < 1e-6,
                "dev {dev} edf {edf} side {side}: {got:?} vs {want:?}"
            );
        }
    }
}

#[test]
fn an_hour_at_100_hz_recovers_the_simulated_arw_within_10_percent() {
    // 360,000 samples: 25 MB of CSV; simulated and analysed in a few seconds in debug.
    let csv = ok(gyrocal(
        &[
            "simulate",
            "--static",
            "3600",
            "--rate-hz",
            "100",
            "--seed",
            "7",
            "--arw",
            "0.3",
            "--bias-instability",
            "5",
            "--rrw",
            "20",
        ],
        None,
    ));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("static.csv");
    std::fs::write(&path, &csv).unwrap();
    let report: Value = serde_json::from_slice(&ok(gyrocal(
        &["noise", path.to_str().unwrap(), "--format", "json"],
        None,
    )))
    .unwrap();
    assert_eq!(report["samples"], 360_000);
    for axis in report["axes"].as_array().unwrap() {
        let arw = &axis["arw_deg_per_sqrt_h"];
        let value = arw["value"].as_f64().unwrap();
        assert!(relative(value, 0.3) < 0.10, "{axis}");
        let ci = floats(&arw["ci"]);
        assert!(ci[0] < value && value < ci[1], "{arw}");
        // The other figures, where the hour resolves them (RRW of 20 deg/h/sqrt(h) is
        // marginal in an hour: docs/noise.md), each with an interval around its value.
        for name in ["bias_instability_deg_per_h", "rrw_deg_per_h_sqrt_h"] {
            let figure = &axis[name];
            if figure.is_null() {
                continue;
            }
            let ci = floats(&figure["ci"]);
            let value = figure["value"].as_f64().unwrap();
            assert!(ci[0] <= value && value <= ci[1], "{name}: {figure}");
        }
        // The plot: a point per octave, each inside its interval.
        let (adev, ci) = (
            floats(&axis["adev_dps"]),
            axis["adev_ci"].as_array().unwrap(),
        );
        // m = 1, 2, ..., 2^17 (the largest m leaving two differences is 179,999).
        assert_eq!(adev.len(), 18);
        for (a, ci) in adev.iter().zip(ci) {
            let ci = floats(ci);
            assert!(ci[0] < *a && *a < ci[1]);
        }
    }
}

#[test]
fn text_output_names_every_figure_and_null_where_the_record_is_too_short() {
    let csv = ok(gyrocal(
        &["simulate", "--static", "60", "--rate-hz", "50"],
        None,
    ));
    let text = String::from_utf8(ok(gyrocal(&["noise", "-"], Some(&csv)))).unwrap();
    assert!(text.contains("3000 samples at 0.02 s"), "{text}");
    assert_eq!(text.matches("ARW").count(), 3, "{text}");
    assert_eq!(
        text.matches("null (not resolved: record too short)")
            .count(),
        6,
        "a minute shows neither bias instability nor RRW: {text}"
    );
    let json: Value = serde_json::from_slice(&ok(gyrocal(
        &["noise", "-", "--format", "json"],
        Some(&csv),
    )))
    .unwrap();
    assert!(json["axes"][0]["rrw_deg_per_h_sqrt_h"].is_null());
    assert!(json["axes"][0]["arw_deg_per_sqrt_h"]["value"].is_f64());
}

#[test]
fn compressed_static_records_are_read() {
    let csv = ok(gyrocal(
        &["simulate", "--static", "10", "--rate-hz", "100"],
        None,
    ));
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(&csv).unwrap();
    let gz = gz.finish().unwrap();
    let zst = zstd::encode_all(&csv[..], 3).unwrap();
    let plain = ok(gyrocal(&["noise", "-", "--format", "json"], Some(&csv)));
    assert_eq!(
        ok(gyrocal(&["noise", "-", "--format", "json"], Some(&gz))),
        plain
    );
    assert_eq!(
        ok(gyrocal(&["noise", "-", "--format", "json"], Some(&zst))),
        plain
    );
}

fn refused(csv: &str) -> String {
    let output = gyrocal(&["noise", "-"], Some(csv.as_bytes()));
    assert_eq!(output.status.code(), Some(2), "{csv}");
    String::from_utf8(output.stderr).unwrap()
}

/// A regular record of `n` rows from line 2, with `edit` applied to row `i`'s time.
fn record(n: usize, edit: impl Fn(usize, f64) -> f64) -> String {
    let mut s = String::from("axis,rate_dps,gx,gy,gz,t_s\n");
    for i in 0..n {
        let t = edit(i, i as f64 * 0.01);
        s += &format!("x,0,0.{i},0.1,-0.2,{t}\n");
    }
    s
}

#[test]
fn bad_static_records_are_refused_naming_the_first_bad_line() {
    let no_time = "axis,rate_dps,gx,gy,gz\nx,0,1,2,3\n";
    assert!(
        refused(no_time).contains("line 2: no `t_s`"),
        "{}",
        refused(no_time)
    );

    // Row 10 (line 12) goes back in time.
    let backwards = record(100, |i, t| if i == 10 { 0.05 } else { t });
    let e = refused(&backwards);
    assert!(
        e.contains("line 12: time stamp 0.05 s does not increase (previous 0.09 s)"),
        "{e}"
    );

    // A repeated time stamp is not an increase either.
    let repeated = record(100, |i, t| if i == 40 { 0.39 } else { t });
    assert!(refused(&repeated).contains("line 42: time stamp 0.39 s does not increase"));

    // A dropped sample doubles one interval: refused, not resampled.
    let gap = record(100, |i, t| if i >= 50 { t + 0.01 } else { t });
    let e = refused(&gap);
    assert!(
        e.contains("line 52: irregular time stamps: interval 0.02")
            && e.contains("tolerance 5%")
            && e.contains("not resampled"),
        "{e}"
    );
    // Jitter inside the 5% tolerance is accepted.
    let jitter = record(100, |i, t| t + if i % 2 == 1 { 0.0002 } else { 0.0 });
    assert!(
        gyrocal(&["noise", "-"], Some(jitter.as_bytes()))
            .status
            .success()
    );

    let moving = record(100, |_, t| t).replacen("x,0,0.30,", "x,10,0.30,", 1);
    let e = refused(&moving);
    assert!(
        e.contains("line 32: commanded rate 10 deg/s: a static record is at rate 0"),
        "{e}"
    );

    let short = record(31, |_, t| t);
    let e = refused(&short);
    assert!(
        e.contains("too short: 31 sample(s), at least 32 required"),
        "{e}"
    );

    // Errors of the CSV itself are the ingest's, with their line and column.
    let e = refused("axis,rate_dps,gx,gy,gz,t_s\nx,0,1,2,3,zz\n");
    assert!(e.contains("line 2, column 6 (t_s)"), "{e}");
}

/// A 10-minute record at 100 Hz (2 MB: read in parts over the cores when mapped) with comment
/// and blank lines here and there.
fn commented_record() -> String {
    let csv = ok(gyrocal(
        &["simulate", "--static", "600", "--rate-hz", "100"],
        None,
    ));
    let mut text = String::new();
    for (i, line) in String::from_utf8(csv).unwrap().lines().enumerate() {
        if i % 7919 == 3 {
            text += "# the chamber door was opened (not really)\n\n";
        }
        text += line;
        text += "\n";
    }
    text
}

#[test]
fn a_mapped_record_read_over_the_cores_equals_it_streamed() {
    let text = commented_record();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("static.csv");
    std::fs::write(&path, &text).unwrap();
    let mapped = ok(gyrocal(
        &["noise", path.to_str().unwrap(), "--format", "json"],
        None,
    ));
    let streamed = ok(gyrocal(
        &["noise", "-", "--format", "json"],
        Some(text.as_bytes()),
    ));
    assert_eq!(mapped, streamed);
}

#[test]
fn a_bad_time_stamp_late_in_a_mapped_record_is_named_by_its_line() {
    let text = commented_record();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    // The 50,000th data row (of 60,000), behind the comments: its time goes back a step.
    let data: Vec<usize> = (1..lines.len())
        .filter(|&i| !lines[i].is_empty() && !lines[i].starts_with('#'))
        .collect();
    let bad = data[49_999];
    let previous_t = lines[data[49_998]].rsplit(',').next().unwrap().to_string();
    let fields: Vec<&str> = lines[bad].split(',').collect();
    let replaced = format!("{},{previous_t}", fields[..5].join(","));
    lines[bad] = replaced;
    // And one row, later still, moves: the earlier problem is the one named.
    let moving = data[55_000];
    lines[moving] = lines[moving].replacen("x,0,", "x,5,", 1);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.csv");
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    let output = gyrocal(&["noise", path.to_str().unwrap()], None);
    let stderr = String::from_utf8(output.stderr).unwrap();
    let want = format!(
        "line {}: time stamp {previous_t} s does not increase",
        bad + 1
    );
    assert!(stderr.contains(&want), "{stderr} (want {want})");

    lines[bad] = text.lines().nth(bad).unwrap().to_string();
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    let output = gyrocal(&["noise", path.to_str().unwrap()], None);
    let stderr = String::from_utf8(output.stderr).unwrap();
    let want = format!("line {}: commanded rate 5 deg/s", moving + 1);
    assert!(stderr.contains(&want), "{stderr} (want {want})");
}

#[test]
fn a_record_past_the_row_limit_is_refused_at_the_first_row_too_many() {
    use gyrocal::ingest::{IngestError, read_static_csv, read_static_csv_in_memory};
    // 300 KB: read in parts when in memory. Line 1 the header, a comment at line 2.
    let mut text = String::from("axis,rate_dps,gx,gy,gz,t_s\n# start\n");
    for i in 0..10_000 {
        text += &format!("x,0,0.0123{i},0.1,-0.2,{}\n", f64::from(i) * 0.01);
    }
    for max in [1, 4_999, 5_000, 9_999] {
        // Row `max` (0-based) is the first too many: line max + 3.
        let want = max as u64 + 3;
        match read_static_csv_in_memory(text.as_bytes(), max, &mut |_| {}) {
            Err(IngestError::TooManyRows { line, .. }) => assert_eq!(line, want, "max {max}"),
            other => panic!("max {max}: {other:?}"),
        }
        match read_static_csv(text.as_bytes(), max) {
            Err(IngestError::TooManyRows { line, .. }) => assert_eq!(line, want, "max {max}"),
            other => panic!("max {max}: {other:?}"),
        }
    }
    let all = read_static_csv_in_memory(text.as_bytes(), 10_000, &mut |_| {}).unwrap();
    assert_eq!(all.gyro[0].len(), 10_000);
    assert_eq!(all.lines.line_of(0), 3);
    assert_eq!(all.lines.line_of(9_999), 10_002);
    assert_eq!(all.gyro[0][9_999], 0.01239999);
}
