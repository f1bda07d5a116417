//! The dashboard's queries against the real database (SQLite, or PostgreSQL under
//! `scripts/with-postgres.sh`): the yield counted per model and station by the database, the
//! fleet view built on it, the serial-prefix search, and the columns of each version that the
//! control charts read (filled on insert, and backfilled by the migration for older rows).

use crate::support::{TestApp, session_csv, spawn_app, test_database};
use gyrocal::service::dashboard::fleet::{FleetQuery, fleet};
use gyrocal::store::{HistoryFilter, YieldCount};
use serde_json::{Value, json};

async fn upload(app: &TestApp, serial: &str, seed: u64, query: &str) -> Value {
    let r = app.upload_csv(serial, session_csv(seed), query).await;
    assert_eq!(r.status(), 201);
    r.json().await.unwrap()
}

/// `v` versions of `d` devices, `p` of them not rejected: passed, or for no model not judged
/// (never counted as passed).
fn count(model: Option<&str>, station: Option<&str>, v: i64, d: i64, p: i64) -> YieldCount {
    let (passed, not_judged) = if model.is_some() { (p, 0) } else { (0, p) };
    YieldCount {
        model: model.map(str::to_string),
        station: station.map(str::to_string),
        versions: v,
        devices: d,
        passed,
        failed: v - p,
        not_judged,
    }
}

fn everything() -> HistoryFilter {
    HistoryFilter {
        limit: i64::MAX,
        ..HistoryFilter::default()
    }
}

#[tokio::test]
async fn the_yield_per_model_and_station_is_counted_by_the_database_as_counted_by_hand() {
    let app = spawn_app().await;
    // MG-400's limit no fit meets (the paper device's stage-2 RMS is about 0.1 deg/s).
    let r = app
        .client
        .put(app.api("/models/MG-400/limits"))
        .json(&json!({"max_rms_stage2_dps": 1e-9}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    // In this order (the newest last): seven versions of six devices.
    let a1 = upload(&app, "A1", 1, "?model=MG-300&station=st1").await;
    upload(&app, "A2", 2, "?model=MG-300&station=st1").await;
    upload(&app, "A3", 3, "?model=MG-300&station=st2").await;
    upload(&app, "B1", 4, "?model=MG-400&station=st1").await;
    upload(&app, "B2", 5, "?model=MG-400&station=st2").await;
    let r = app
        .client
        .post(app.refit_url(&a1))
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    upload(&app, "C1", 6, "").await;

    let hand_counted = vec![
        count(None, None, 1, 1, 1),
        count(Some("MG-300"), Some("st1"), 3, 2, 3),
        count(Some("MG-300"), Some("st2"), 1, 1, 1),
        count(Some("MG-400"), Some("st1"), 1, 1, 0),
        count(Some("MG-400"), Some("st2"), 1, 1, 0),
    ];
    assert_eq!(
        app.repo.yield_counts(&everything()).await.unwrap(),
        hand_counted
    );
    // The newest two: C1's upload and A1's refit.
    let newest_two = HistoryFilter {
        limit: 2,
        ..HistoryFilter::default()
    };
    assert_eq!(
        app.repo.yield_counts(&newest_two).await.unwrap(),
        [
            count(None, None, 1, 1, 1),
            count(Some("MG-300"), Some("st1"), 1, 1, 1)
        ]
    );
    let st1 = HistoryFilter {
        station: Some("st1".into()),
        ..everything()
    };
    assert_eq!(
        app.repo.yield_counts(&st1).await.unwrap(),
        [
            count(Some("MG-300"), Some("st1"), 3, 2, 3),
            count(Some("MG-400"), Some("st1"), 1, 1, 0)
        ]
    );

    // GET /qa/summary counts the same.
    let summary = app.json("/qa/summary").await;
    let groups: Vec<YieldCount> = summary
        .as_array()
        .unwrap()
        .iter()
        .map(|g| YieldCount {
            model: g["model"].as_str().map(str::to_string),
            station: g["station"].as_str().map(str::to_string),
            versions: g["versions"].as_i64().unwrap(),
            devices: g["devices"].as_i64().unwrap(),
            passed: g["passed"].as_i64().unwrap(),
            failed: g["failed"].as_i64().unwrap(),
            not_judged: g["not_judged"].as_i64().unwrap(),
        })
        .collect();
    assert_eq!(groups, hand_counted);

    // The fleet view: the same yield, every version in the histogram, the newest first.
    let view = fleet(&app.service, &FleetQuery::default()).await.unwrap();
    assert_eq!(view.versions, 7);
    let yields: Vec<(Option<&str>, Option<&str>, usize, usize)> = view
        .yields
        .iter()
        .map(|y| (y.model.as_deref(), y.station.as_deref(), y.passed, y.failed))
        .collect();
    // C1 has no model: not judged, never a pass, and no yield.
    assert_eq!(view.yields[0].not_judged, 1);
    assert_eq!(view.yields[0].yield_pct, None);
    assert_eq!(
        yields,
        [
            (None, None, 0, 0),
            (Some("MG-300"), Some("st1"), 3, 0),
            (Some("MG-300"), Some("st2"), 1, 0),
            (Some("MG-400"), Some("st1"), 0, 1),
            (Some("MG-400"), Some("st2"), 0, 1),
        ]
    );
    assert_eq!(view.rms.counts.iter().sum::<u64>(), 7);
    let (history, total) = app.repo.history(&everything()).await.unwrap();
    assert_eq!(total, 7);
    let recent: Vec<(String, i64)> = view
        .recent
        .iter()
        .map(|r| (r.serial.clone(), r.version))
        .collect();
    let newest_first: Vec<(String, i64)> = history
        .iter()
        .rev()
        .map(|r| (r.serial.clone(), r.version))
        .collect();
    assert_eq!(recent, newest_first);
    assert_eq!(recent[..2], [("C1".to_string(), 1), ("A1".to_string(), 2)]);

    // The worst axis's stage-2 RMS of each version, as the history rows give it.
    let mut worst = app.repo.worst_stage2(&everything()).await.unwrap();
    worst.sort_by(f64::total_cmp);
    let mut expected: Vec<f64> = history
        .iter()
        .map(|r| r.rms.iter().map(|a| a.rms_stage2_dps).fold(0.0, f64::max))
        .collect();
    expected.sort_by(f64::total_cmp);
    assert_eq!(worst, expected);

    // The newest rows are the last page of the history.
    let latest = app
        .repo
        .latest_history(&HistoryFilter {
            limit: 3,
            ..HistoryFilter::default()
        })
        .await
        .unwrap();
    assert_eq!(latest, history[4..]);

    // Each version's columns hold its set's scale factors and biases (as parsed by serde_json
    // with float_roundtrip and by the database: both exact, so equal), and its session's station.
    for row in &history {
        let v = app
            .json(&format!(
                "/devices/{}/coefficients/versions/{}",
                row.serial, row.version
            ))
            .await;
        let axes = &v["coefficients"]["metrics"]["axes"];
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            assert_eq!(row.scale_factor[i], axes[axis]["scale_factor"].as_f64());
            assert_eq!(row.bias_dps[i], axes[axis]["bias_dps"].as_f64());
        }
        assert_eq!(
            app.repo
                .history_row(&row.serial, row.version)
                .await
                .unwrap()
                .as_ref(),
            Some(row)
        );
    }
    assert_eq!(history[0].station.as_deref(), Some("st1"));
    assert_eq!(app.repo.history_row("A1", 3).await.unwrap(), None);

    // The serial search: a prefix, and an exact serial (listed first).
    let found = |view: &gyrocal::service::dashboard::fleet::FleetView| -> Vec<String> {
        let matches = view.matches.as_ref().unwrap();
        matches.iter().map(|d| d.serial.clone()).collect()
    };
    let a = fleet(
        &app.service,
        &FleetQuery {
            search: Some("A".into()),
            ..FleetQuery::default()
        },
    )
    .await
    .unwrap();
    assert_eq!(found(&a), ["A1", "A2", "A3"]);
    assert_eq!(a.exact, None);
    let b1 = fleet(
        &app.service,
        &FleetQuery {
            search: Some("B1".into()),
            ..FleetQuery::default()
        },
    )
    .await
    .unwrap();
    assert_eq!(found(&b1), ["B1"]);
    assert_eq!(b1.exact.as_deref(), Some("B1"));
    assert_eq!(app.repo.devices_by_prefix("A", 2).await.unwrap().len(), 2);
    assert!(
        app.repo
            .devices_by_prefix("Z", 50)
            .await
            .unwrap()
            .is_empty()
    );

    // A period with nothing in it, and a bound that is not a date.
    let empty = fleet(
        &app.service,
        &FleetQuery {
            from: Some("2999-01-01".into()),
            ..FleetQuery::default()
        },
    )
    .await
    .unwrap();
    assert_eq!((empty.versions, empty.recent.len()), (0, 0));
    assert!(empty.yields.is_empty());
    let bad = fleet(
        &app.service,
        &FleetQuery {
            to: Some("2026-02-30".into()),
            ..FleetQuery::default()
        },
    )
    .await;
    assert!(bad.is_err());
    app.stop().await;
}

/// A coefficient set as the engine writes it, reduced to the members the migration reads.
const OLD_SET: &str = r#"{"metrics":{"axes":{"x":{"scale_factor":1.001,"bias_dps":0.5},"y":{"scale_factor":0.999,"bias_dps":-0.25},"z":{"scale_factor":"not a number","bias_dps":2}}}}"#;

#[tokio::test]
async fn the_migration_backfills_station_scale_factor_and_bias_of_older_versions() {
    let dir = tempfile::TempDir::new().unwrap();
    let url = test_database(dir.path()).await;
    // The schema as it was before migrations/*/20261216000001_history_columns.sql, with rows.
    let rows = |raw: &str| {
        format!(
            "INSERT INTO devices (serial, model, first_seen) \
             VALUES ('OLD-1', 'MG-300', '2026-12-01T00:00:00.000Z'); \
             INSERT INTO sessions (serial, station, operator, uploaded_at, content_type, raw, \
             client_gzip, sha256, size_bytes, row_count, steps_json, settings_json) \
             VALUES ('OLD-1', 'st-old', 'op', '2026-12-01T00:00:00.000Z', 'text/csv', {raw}, \
             TRUE, '{}', 1, 1, '[]', '{{}}'); \
             INSERT INTO coefficient_sets (serial, version, session_id, created_at, created_by, \
             coefficients_json, algorithm_version, rms_raw_x, rms_raw_y, rms_raw_z, \
             rms_stage1_x, rms_stage1_y, rms_stage1_z, rms_stage2_x, rms_stage2_y, \
             rms_stage2_z, reduction_x, reduction_y, reduction_z, judged_model) VALUES \
             ('OLD-1', 1, 1, '2026-12-01T00:00:01.000Z', 'op', '{OLD_SET}', 'a', \
              1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 'MG-300'), \
             ('OLD-1', 2, 1, '2026-12-01T00:00:02.000Z', 'op', 'not JSON', 'a', \
              1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 'MG-300');",
            "0".repeat(64)
        )
    };
    crate::support::database_before(&url, 20261215000001, 20261215000002, |on_postgres| {
        rows(if on_postgres {
            "'\\x1f8b'::bytea"
        } else {
            "X'1f8b'"
        })
    })
    .await;
    // Opening the store applies the rest.
    let repo = gyrocal::store::connect(&url).await.unwrap();
    let first = repo.history_row("OLD-1", 1).await.unwrap().unwrap();
    assert_eq!(first.station.as_deref(), Some("st-old"));
    assert_eq!(first.scale_factor, [Some(1.001), Some(0.999), None]);
    assert_eq!(first.bias_dps, [Some(0.5), Some(-0.25), Some(2.0)]);
    // A set that is not JSON at all: the station still, and no figures (the control chart then
    // reads the set, which names the corrupt row).
    let second = repo.history_row("OLD-1", 2).await.unwrap().unwrap();
    assert_eq!(second.station.as_deref(), Some("st-old"));
    assert_eq!(second.scale_factor, [None; 3]);
    assert_eq!(second.bias_dps, [None; 3]);
    // The indexed queries read the backfilled columns.
    let st_old = HistoryFilter {
        station: Some("st-old".into()),
        ..everything()
    };
    assert_eq!(
        repo.yield_counts(&st_old).await.unwrap(),
        [count(Some("MG-300"), Some("st-old"), 2, 1, 2)]
    );
    repo.close().await;
}

#[tokio::test]
async fn dashboard_sessions_are_bounded_and_expire_in_the_store() {
    use gyrocal::store::NewUiSession;
    let app = spawn_app().await;
    let admin = app.repo.list_tokens().await.unwrap()[0].clone();
    let session = |n: u8, expires: &str| NewUiSession {
        id_sha256: format!("{n:064x}"),
        token_id: admin.id,
        csrf: format!("csrf-{n}"),
        expires_at: expires.to_string(),
    };
    let now = "2026-12-16T00:00:00.000Z";
    let repo = &app.repo;
    // Kept at most two of a token: the third drops its own one closest to expiry.
    for (n, expires) in [
        (1, "2026-12-16T03:00:00.000Z"),
        (2, "2026-12-16T01:00:00.000Z"),
        (3, "2026-12-16T02:00:00.000Z"),
    ] {
        assert!(
            repo.insert_ui_session(session(n, expires), now, 100, 2)
                .await
                .unwrap()
        );
    }
    let found = |n: u8, at: &'static str| {
        let repo = repo.clone();
        async move {
            repo.ui_session(&format!("{n:064x}"), at)
                .await
                .unwrap()
                .map(|s| s.csrf)
        }
    };
    assert_eq!(found(1, now).await.as_deref(), Some("csrf-1"));
    assert_eq!(found(2, now).await, None);
    assert_eq!(found(3, now).await.as_deref(), Some("csrf-3"));
    // Expired at its expiry (not after it).
    assert_eq!(found(3, "2026-12-16T02:00:00.000Z").await, None);
    // A sign-in drops the expired ones first: at 02:30 session 3 has expired, so 1 stays.
    assert!(
        repo.insert_ui_session(
            session(4, "2026-12-16T10:00:00.000Z"),
            "2026-12-16T02:30:00.000Z",
            100,
            2,
        )
        .await
        .unwrap()
    );
    let at = "2026-12-16T02:30:00.000Z";
    assert_eq!(found(1, at).await.as_deref(), Some("csrf-1"));
    assert_eq!(found(4, at).await.as_deref(), Some("csrf-4"));
    // Another token's sign-ins never evict these two, however many: past its own two they
    // evict its own. With the whole store full (here 4), a new token's sign-in is refused
    // (nothing stored) rather than evicting anyone's.
    app.token(gyrocal::auth::Role::Qa, "other-qa", None).await;
    let other_id = app
        .repo
        .list_tokens()
        .await
        .unwrap()
        .into_iter()
        .find(|t| t.name == "other-qa")
        .unwrap()
        .id;
    for n in 10..20u8 {
        let s = NewUiSession {
            token_id: other_id,
            ..session(n, "2026-12-16T05:00:00.000Z")
        };
        assert!(repo.insert_ui_session(s, at, 4, 2).await.unwrap());
    }
    assert_eq!(found(1, at).await.as_deref(), Some("csrf-1"));
    assert_eq!(found(4, at).await.as_deref(), Some("csrf-4"));
    assert_eq!(found(18, at).await.as_deref(), Some("csrf-18"));
    assert_eq!(found(19, at).await.as_deref(), Some("csrf-19"));
    assert_eq!(found(17, at).await, None, "its own oldest evicted");
    app.token(gyrocal::auth::Role::Qa, "third-qa", None).await;
    let third_id = app
        .repo
        .list_tokens()
        .await
        .unwrap()
        .into_iter()
        .find(|t| t.name == "third-qa")
        .unwrap()
        .id;
    let refused = NewUiSession {
        token_id: third_id,
        ..session(30, "2026-12-16T09:00:00.000Z")
    };
    assert!(!repo.insert_ui_session(refused, at, 4, 2).await.unwrap());
    assert_eq!(found(30, at).await, None);
    assert_eq!(found(1, at).await.as_deref(), Some("csrf-1"));
    // The session carries its token; sign-out deletes it.
    let s = repo
        .ui_session(&format!("{:064x}", 4), at)
        .await
        .unwrap()
        .unwrap();
    assert_eq!(s.token, admin);
    repo.delete_ui_session(&format!("{:064x}", 4))
        .await
        .unwrap();
    assert_eq!(found(4, at).await, None);
    app.stop().await;
}
