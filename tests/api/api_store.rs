//! The repository directly: a failure inside the upload transaction leaves nothing (SQLite;
//! tests/postgres_backend.rs has PostgreSQL's), and a caller's idempotency key finds a session
//! from before access control by its bytes (both backends, by `GYROCAL_TEST_POSTGRES`).

use gyrocal::store::{
    AxisRms, CallerKey, NewFit, NewUpload, Repository, SqliteRepository, StoredRaw,
};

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
        raw: StoredRaw::compress(bytes::Bytes::from_static(&[1, 2, 3]), || Ok::<_, ()>(()))
            .unwrap(),
        // Stands for the bytes' hash: one per rms figure, 64 hex digits as stored.
        sha256: format!("{:064x}", rms_stage2.to_bits()),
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

/// A session stored before access control has no `uploaded_by`. Sent again with a caller's
/// idempotency key, the same bytes find it by their SHA-256 (not by the key, which was never
/// that caller's). The comparison with its missing uploader is NULL in SQL: PostgreSQL would
/// sort it first and refuse it as a bool unless the query makes it false.
#[tokio::test]
async fn an_upload_from_before_access_control_is_found_by_its_bytes_when_a_key_is_given() {
    let dir = tempfile::TempDir::new().unwrap();
    let url = crate::support::test_database(dir.path()).await;
    let repo = gyrocal::store::connect(&url).await.unwrap();
    let mut legacy = upload(0.25);
    legacy.idempotency_key = Some("k-1".into());
    assert_eq!(legacy.uploaded_by, None);
    let stored = repo.insert_upload(legacy.clone()).await.unwrap();
    for key in ["k-1", "k-2"] {
        let caller = CallerKey { token_id: 7, key };
        let prior = repo
            .find_upload("TX-1", &legacy.sha256, Some(caller))
            .await
            .unwrap()
            .expect("found by its bytes");
        assert!(!prior.by_key, "{key}");
        assert_eq!(prior.sha256, legacy.sha256);
        assert_eq!(prior.outcome.session_id, stored.session_id);
    }
    // Other bytes under the legacy session's key: not this caller's key, nothing found.
    let caller = CallerKey {
        token_id: 7,
        key: "k-1",
    };
    assert_eq!(
        repo.find_upload("TX-1", "other", Some(caller))
            .await
            .unwrap(),
        None
    );
    repo.close().await;
}
