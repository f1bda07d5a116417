//! Station control charts over real uploads: a station whose rate table is 0.1% off for its last
//! 30 devices is flagged, and steady stations are not.

use crate::support::spawn_app;
use gyrocal::auth::Role;
use gyrocal::calib::simulator::{DeviceModel, SessionPlan, simulate};
use gyrocal::ingest::{CsvColumns, write_csv};

/// A standard normal value per index (Box-Muller over a small LCG): reproducible device spread.
fn normal(i: u64) -> f64 {
    let mut s = i
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut uniform = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let (u, v) = (uniform(), uniform());
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// Device-to-device spread of the scale factors of one model: 0.02%, so a 0.1% offset is five
/// devices' sigma (and the fit's own error, about 1e-5, adds little).
const SPREAD: f64 = 2e-4;

/// The paper's device with its own scale factors (spread `SPREAD`), measured on a table whose
/// rate is `table_scale` times the commanded one: every output then reads `table_scale` more.
fn session(device: u64, table_scale: f64) -> Vec<u8> {
    let mut model = DeviceModel::paper();
    for a in 0..3 {
        let own = 1.0 + SPREAD * normal(1000 * device + a as u64);
        for j in 0..3 {
            model.m[a][j] *= table_scale;
        }
        model.m[a][a] *= own;
    }
    let plan = SessionPlan {
        seed: device,
        samples_per_step: 100,
        ..SessionPlan::default()
    };
    let mut out = Vec::new();
    write_csv(
        &mut out,
        simulate(&model, &plan),
        CsvColumns {
            time: false,
            temperature: false,
            ..CsvColumns::default()
        },
    )
    .expect("csv");
    out
}

#[tokio::test]
async fn a_station_drifting_by_a_tenth_of_a_percent_is_flagged_and_steady_ones_are_not() {
    let app = spawn_app().await;
    let mut device = 0u64;
    // ST-C: 20 good devices, then 30 measured on a table 0.1% fast.
    for (station, good, off) in [("ST-A", 40, 0), ("ST-B", 40, 0), ("ST-C", 20, 30)] {
        for i in 0..good + off {
            device += 1;
            let scale = if i < good { 1.0 } else { 1.001 };
            let r = app
                .upload_csv(
                    &format!("D{device:04}"),
                    session(device, scale),
                    &format!("?station={station}&model=MG-300"),
                )
                .await;
            assert_eq!(r.status(), 201);
        }
    }
    let qa = app.client_as(Role::Qa, "qa").await;
    let chart = |station: &str| {
        let qa = qa.clone();
        let url = app.api(&format!("/qa/stations/{station}/control"));
        async move {
            let r = qa.get(url).send().await.expect("request");
            assert_eq!(r.status(), 200);
            r.json::<serde_json::Value>().await.expect("json")
        }
    };
    let c = chart("ST-C").await;
    assert_eq!(c["model"], "MG-300");
    assert_eq!(c["points"].as_array().unwrap().len(), 50);
    assert_eq!(c["drifting"], true, "{}", c["series"]);
    for s in c["series"].as_array().unwrap() {
        if s["metric"] == "scale_factor" {
            let d = &s["drift"];
            // 0.1% over a spread of 0.02%: the median of 30 is 5 sigma / (1.25 * sqrt(1/30 +
            // 1/80)) = 19 standard errors off; 8 leaves room for the estimated spread.
            assert!(d["z"].as_f64().unwrap() > 8.0, "{s}");
            assert_eq!(d["drifting"], true);
            // The limits come from the 20 good devices: each drifted point is 5 sigma off, so
            // beyond 3 sigma unless its own deviation is below -2 sigma (2.3%) or the estimated
            // sigma is high (its relative error from 19 moving ranges is about 20%): at most 6
            // of 30 missed.
            let flagged = s["flags"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|f| f["index"].as_u64().unwrap() >= 20)
                .filter(|f| {
                    f["rules"]
                        .as_array()
                        .unwrap()
                        .contains(&"beyond3_sigma".into())
                })
                .count();
            assert!(flagged >= 24, "{flagged} of 30 flagged: {s}");
        }
    }
    for steady in ["ST-A", "ST-B"] {
        let c = chart(steady).await;
        assert_eq!(c["drifting"], false, "{steady}: {}", c["series"]);
        assert_eq!(c["others_points"], 90);
    }
    // A station token may not read it; an unknown station is 404.
    let station = app.client_as(Role::Station, "st").await;
    let r = station
        .get(app.api("/qa/stations/ST-A/control"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 403);
    let r = qa
        .get(app.api("/qa/stations/nowhere/control"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 404);
    let r = qa
        .get(app.api("/qa/stations/ST-A/control?window=2"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);
}
