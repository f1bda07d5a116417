//! The SQLite repository directly: a failure inside the upload transaction leaves nothing.

use gyrocal::store::{AxisRms, NewFit, NewUpload, Repository, SqliteRepository};

fn upload(rms_stage2: f64) -> NewUpload {
    let rms = AxisRms {
        rms_raw_dps: 1.0,
        rms_stage1_dps: 0.5,
        rms_stage2_dps: rms_stage2,
        reduction_pct: 50.0,
    };
    NewUpload {
        serial: "TX-1".into(),
        model: Some("M".into()),
        revision: None,
        station: None,
        operator: None,
        actor: "test".into(),
        content_type: "text/csv".into(),
        raw: vec![1, 2, 3],
        client_gzip: false,
        sha256: format!("{rms_stage2}"),
        size_bytes: 3,
        row_count: 1,
        steps_json: "[]".into(),
        settings_json: "{}".into(),
        idempotency_key: None,
        uploaded_by: None,
        fit: NewFit {
            coefficients_json: "{}".into(),
            algorithm_version: "test".into(),
            rms: [rms; 3],
            rejected_reasons: None,
        },
    }
}

#[tokio::test]
async fn a_failure_late_in_the_upload_transaction_leaves_no_device_session_or_version() {
    let dir = tempfile::TempDir::new().unwrap();
    let url = format!("sqlite://{}", dir.path().join("t.db").display());
    let repo = SqliteRepository::connect(&url).await.unwrap();
    // SQLite stores NaN as NULL, which the NOT NULL rms column refuses: the coefficient-set
    // insert fails after the device and the session rows were written in the same transaction.
    let err = repo.insert_upload(upload(f64::NAN)).await.unwrap_err();
    assert!(err.to_string().contains("NOT NULL"), "{err}");
    assert!(repo.list_devices().await.unwrap().is_empty());
    assert!(repo.list_sessions("TX-1").await.unwrap().is_empty());
    assert!(repo.audit("TX-1").await.unwrap().is_empty());
    // The next good upload gets version 1: nothing was allocated by the failed one.
    let ok = repo.insert_upload(upload(0.25)).await.unwrap();
    assert_eq!(ok.version.version, 1);
    assert!(ok.version.active);
    assert_eq!(repo.list_sessions("TX-1").await.unwrap().len(), 1);
    repo.close().await;
}
