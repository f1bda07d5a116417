//! Seeds a database for the dashboard benchmark (BENCHMARKS.md): DEVICES devices with VERSIONS
//! versions each (one upload and VERSIONS - 1 refits of its session), over 10 stations and 2
//! models, through the repository (the same writes an upload and a refit make). The sessions are
//! 20 real simulated sessions (paper device, 100 samples a step) fitted once and reused.
//!
//! `cargo run --release --example seed_dashboard -- sqlite://bench.db [DEVICES] [VERSIONS]`

use gyrocal::calib::fit::fit;
use gyrocal::calib::settings::FitSettings;
use gyrocal::calib::simulator::{DeviceModel, SessionPlan, simulate};
use gyrocal::ingest::{CsvColumns, IngestOptions, read_csv, write_csv};
use gyrocal::store::{AxisRms, NewFit, NewUpload, StoredRaw};
use sha2::{Digest, Sha256};
use std::io::Write;

struct Template {
    gzip: Vec<u8>,
    rows: i64,
    size: i64,
    steps_json: String,
    settings_json: String,
    fit: NewFit,
}

fn template(seed: u64) -> Template {
    let plan = SessionPlan {
        seed,
        samples_per_step: 100,
        ..SessionPlan::default()
    };
    let mut csv = Vec::new();
    let columns = CsvColumns {
        time: false,
        temperature: false,
        ..CsvColumns::default()
    };
    write_csv(&mut csv, simulate(&DeviceModel::paper(), &plan), columns).expect("csv");
    let parsed = read_csv(&csv[..], &IngestOptions::default()).expect("parse");
    let set = fit(&parsed.steps, &FitSettings::default())
        .expect("fit")
        .coefficients;
    let a = &set.metrics.axes;
    let rms = [&a.x, &a.y, &a.z].map(|m| AxisRms {
        rms_raw_dps: m.errors.rms_raw_dps,
        rms_stage1_dps: m.errors.rms_stage1_dps,
        rms_stage2_dps: m.errors.rms_stage2_dps,
        reduction_pct: m.errors.reduction_pct,
    });
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(&csv).expect("gzip");
    Template {
        gzip: gz.finish().expect("gzip"),
        rows: parsed.rows as i64,
        size: csv.len() as i64,
        steps_json: serde_json::to_string(&parsed.steps).expect("steps"),
        settings_json: serde_json::to_string(&set.settings).expect("settings"),
        fit: NewFit {
            coefficients_json: serde_json::to_string(&set).expect("set"),
            algorithm_version: set.algorithm_version.clone(),
            rms,
            rejected_reasons: None,
        },
    }
}

#[tokio::main]
async fn main() {
    let mut args = std::env::args().skip(1);
    let url = args.next().expect("DATABASE URL");
    let devices: usize = args.next().map_or(10_000, |n| n.parse().expect("DEVICES"));
    let versions: usize = args.next().map_or(5, |n| n.parse().expect("VERSIONS"));
    let repo = gyrocal::store::connect(&url).await.expect("database");
    let templates: Vec<Template> = (1..=20).map(template).collect();
    let started = std::time::Instant::now();
    for d in 0..devices {
        let t = &templates[d % templates.len()];
        let serial = format!("SN{d:06}");
        let model = format!("MG-{}", 300 + 100 * (d % 2));
        let outcome = repo
            .insert_upload(NewUpload {
                serial: serial.clone(),
                model: Some(model.clone()),
                revision: None,
                station: Some(format!("ST-{:02}", d % 10)),
                operator: Some("bench".into()),
                actor: "bench".into(),
                content_type: "text/csv".into(),
                raw: StoredRaw::Gzip(t.gzip.clone()),
                sha256: gyrocal::hex::encode(&Sha256::digest(serial.as_bytes())),
                size_bytes: t.size,
                row_count: t.rows,
                steps_json: t.steps_json.clone(),
                settings_json: t.settings_json.clone(),
                idempotency_key: None,
                uploaded_by: None,
                fit: t.fit.clone(),
            })
            .await
            .expect("upload");
        for _ in 1..versions {
            repo.insert_refit(outcome.session_id, "bench", Some(&model), t.fit.clone())
                .await
                .expect("refit");
        }
        if (d + 1) % 1000 == 0 {
            eprintln!("{} devices in {:.0?}", d + 1, started.elapsed());
        }
    }
    repo.close().await;
}
