//! The PostgreSQL repository directly, on the cluster of `GYROCAL_TEST_POSTGRES`
//! (`bash scripts/with-postgres.sh cargo test --test api -- postgres_backend::`): version numbers under
//! concurrent writers of several pools (as several server processes), immutability, a failed
//! transaction leaving nothing, migrations run by several processes at once, and the CLI.
//! Without a cluster each test says so and passes without checking anything.

use gyrocal::store::{
    AxisRms, NewFit, NewUpload, PostgresRepository, Repository, StoreError, StoredRaw,
};
use std::collections::BTreeSet;
use std::sync::Arc;

/// A fresh database on the test cluster, or `None` (after saying so) without one.
async fn fresh_database() -> Option<(tempfile::TempDir, String)> {
    if crate::support::test_postgres().is_none() {
        eprintln!("skipped: GYROCAL_TEST_POSTGRES is not set; run under scripts/with-postgres.sh");
        return None;
    }
    let dir = tempfile::TempDir::new().unwrap();
    let url = crate::support::test_database(dir.path()).await;
    Some((dir, url))
}

fn upload(serial: &str, n: u64, coefficients_json: &str) -> NewUpload {
    let rms = AxisRms {
        rms_raw_dps: 1.0,
        rms_stage1_dps: 0.5,
        rms_stage2_dps: 0.25,
        reduction_pct: 75.0,
    };
    NewUpload {
        serial: serial.into(),
        model: Some("M".into()),
        revision: None,
        station: Some("st-1".into()),
        operator: None,
        actor: "test".into(),
        content_type: "text/csv".into(),
        raw: StoredRaw::compress(bytes::Bytes::from(n.to_le_bytes().to_vec()), || {
            Ok::<_, ()>(())
        })
        .unwrap(),
        sha256: format!("{n:064x}"),
        size_bytes: 8,
        row_count: 1,
        steps_json: "[]".into(),
        settings_json: "{}".into(),
        idempotency_key: None,
        uploaded_by: None,
        fit: NewFit {
            coefficients_json: coefficients_json.into(),
            algorithm_version: "test".into(),
            rms: [rms; 3],
            rejected_reasons: None,
        },
    }
}

#[tokio::test]
async fn concurrent_uploads_and_refits_through_two_pools_number_the_versions_1_to_n() {
    let Some((_dir, url)) = fresh_database().await else {
        return;
    };
    // Two pools on one database: two server processes, with no lock in common but the
    // database's. Both run their migrations at the same time, too.
    let (a, b) = tokio::join!(
        PostgresRepository::connect(&url),
        PostgresRepository::connect(&url)
    );
    let repos: [Arc<PostgresRepository>; 2] = [Arc::new(a.unwrap()), Arc::new(b.unwrap())];
    let first = repos[0]
        .insert_upload(upload("RACE-1", 0, "{}"))
        .await
        .unwrap();
    let mut tasks = Vec::new();
    for n in 1..=24u64 {
        let repo = repos[(n % 2) as usize].clone();
        let session = first.session_id;
        tasks.push(tokio::spawn(async move {
            if n % 3 == 0 {
                let fit = upload("RACE-1", n, "{}").fit;
                repo.insert_refit(session, "test", Some("M"), fit)
                    .await
                    .unwrap()
                    .unwrap()
                    .version
                    .version
            } else {
                repo.insert_upload(upload("RACE-1", n, "{}"))
                    .await
                    .unwrap()
                    .version
                    .version
            }
        }));
    }
    let mut numbers = BTreeSet::new();
    for t in tasks {
        assert!(numbers.insert(t.await.unwrap()), "a version number twice");
    }
    numbers.insert(first.version.version);
    assert_eq!(
        numbers,
        (1..=25).collect::<BTreeSet<i64>>(),
        "no gap, no duplicate"
    );
    let stored: Vec<i64> = repos[1]
        .versions("RACE-1")
        .await
        .unwrap()
        .iter()
        .map(|v| v.version)
        .collect();
    assert_eq!(stored, (1..=25).collect::<Vec<i64>>());
    // Every write made its version active: the last one committed is the active one, and
    // its generation is the largest of the device's activations.
    let active = repos[0].active_version("RACE-1").await.unwrap().unwrap();
    let activations: Vec<i64> = repos[0]
        .audit("RACE-1")
        .await
        .unwrap()
        .iter()
        .filter(|e| e.action == "activate")
        .map(|e| e.id)
        .collect();
    assert_eq!(activations.len(), 25);
    assert_eq!(Some(&active.generation), activations.iter().max());
    let last_activated = repos[0]
        .audit("RACE-1")
        .await
        .unwrap()
        .into_iter()
        .filter(|e| e.action == "activate")
        .max_by_key(|e| e.id)
        .unwrap();
    assert_eq!(last_activated.version, Some(active.version.version));
    for repo in repos {
        repo.close().await;
    }
}

/// An admin changes a device's model while uploads judged by the old one run in another
/// process: each upload either committed before the change (its version judged by the old
/// model, its events before the change's) or is refused as a model conflict with nothing
/// written; no version judged by the old model is stored after the change. The check happens
/// under the device's row lock, inside the upload's transaction.
#[tokio::test]
async fn a_model_change_racing_uploads_judged_by_the_old_model_lets_none_through_after_it() {
    let Some((_dir, url)) = fresh_database().await else {
        return;
    };
    let a = Arc::new(PostgresRepository::connect(&url).await.unwrap());
    let b = Arc::new(PostgresRepository::connect(&url).await.unwrap());
    a.insert_upload(upload("MC-1", 0, "{}")).await.unwrap();
    let mut tasks = Vec::new();
    let mut change = None;
    for n in 1..=16u64 {
        let repo = a.clone();
        tasks.push(tokio::spawn(async move {
            repo.insert_upload(upload("MC-1", n, "{}")).await
        }));
        if n == 8 {
            let repo = b.clone();
            change = Some(tokio::spawn(async move {
                repo.set_model("MC-1", "N", "admin").await
            }));
        }
    }
    let changed = change.unwrap().await.unwrap().unwrap();
    assert_eq!(changed.model.as_deref(), Some("N"));
    let (mut stored, mut refused) = (0, 0);
    for t in tasks {
        match t.await.unwrap() {
            Ok(_) => stored += 1,
            Err(StoreError::ModelConflict {
                serial,
                device,
                request,
            }) => {
                assert_eq!(
                    (serial.as_str(), device.as_deref(), request.as_deref()),
                    ("MC-1", Some("N"), Some("M"))
                );
                refused += 1;
            }
            Err(e) => panic!("{e}"),
        }
    }
    assert_eq!(
        a.device("MC-1").await.unwrap().unwrap().model.as_deref(),
        Some("N")
    );
    let audit = a.audit("MC-1").await.unwrap();
    let change: Vec<_> = audit.iter().filter(|e| e.action == "model").collect();
    assert_eq!(change.len(), 1);
    assert_eq!(change[0].detail.as_deref(), Some("model \"M\" -> \"N\""));
    let fits: Vec<i64> = audit
        .iter()
        .filter(|e| e.action == "fit")
        .map(|e| e.id)
        .collect();
    // The first upload and every one stored; none of them after the change.
    assert_eq!(fits.len(), stored + 1);
    assert!(fits.iter().all(|id| *id < change[0].id), "{audit:?}");
    assert_eq!(stored + refused, 16);
    let all = gyrocal::store::HistoryFilter {
        limit: 100,
        ..Default::default()
    };
    let (history, total) = b.history(&all).await.unwrap();
    assert_eq!(total as usize, stored + 1);
    assert!(history.iter().all(|h| h.model.as_deref() == Some("M")));
    a.close().await;
    b.close().await;
}

#[tokio::test]
async fn versions_are_immutable_and_a_rejected_version_cannot_be_made_active_in_sql() {
    let Some((_dir, url)) = fresh_database().await else {
        return;
    };
    let repo = PostgresRepository::connect(&url).await.unwrap();
    repo.insert_upload(upload("IMM-1", 1, "{}")).await.unwrap();
    let mut rejected = upload("IMM-1", 2, "{}");
    rejected.fit.rejected_reasons = Some(vec!["too noisy".into()]);
    let r = repo.insert_upload(rejected).await.unwrap();
    assert!(!r.version.active);
    let pool = sqlx::PgPool::connect(&url).await.unwrap();
    let err = sqlx::query("UPDATE coefficient_sets SET created_by = 'mallory' WHERE version = 1")
        .execute(&pool)
        .await
        .unwrap_err();
    assert!(
        err.to_string().contains("coefficient sets are immutable"),
        "{err}"
    );
    let err = sqlx::query("UPDATE active_versions SET version = 2 WHERE serial = 'IMM-1'")
        .execute(&pool)
        .await
        .unwrap_err();
    assert!(
        err.to_string()
            .contains("a rejected version cannot be activated"),
        "{err}"
    );
    // Through the repository: a conflict naming the reason, and version 1 stays active.
    let e = repo.activate("IMM-1", 2, "test").await.unwrap_err();
    assert!(
        matches!(&e, StoreError::Conflict(m) if m.contains("too noisy")),
        "{e}"
    );
    let active = repo.active_version("IMM-1").await.unwrap().unwrap();
    assert_eq!(active.version.version, 1);
    assert_eq!(active.version.created_by, "test");
    pool.close().await;
    repo.close().await;
}

#[tokio::test]
async fn a_failure_late_in_the_upload_transaction_leaves_no_device_session_or_version() {
    let Some((_dir, url)) = fresh_database().await else {
        return;
    };
    let repo = PostgresRepository::connect(&url).await.unwrap();
    // PostgreSQL text cannot hold a NUL character: the coefficient-set insert fails after the
    // device, the session and the upload's audit event were written in the same transaction.
    let err = repo
        .insert_upload(upload("TX-1", 1, "{\"bad\": \"\0\"}"))
        .await
        .unwrap_err();
    assert!(matches!(err, StoreError::Database(_)), "{err}");
    assert!(repo.list_devices().await.unwrap().is_empty());
    assert!(repo.list_sessions("TX-1").await.unwrap().is_empty());
    assert!(repo.audit("TX-1").await.unwrap().is_empty());
    let ok = repo.insert_upload(upload("TX-1", 1, "{}")).await.unwrap();
    assert_eq!(ok.version.version, 1);
    assert!(ok.version.active);
    assert_eq!(repo.list_sessions("TX-1").await.unwrap().len(), 1);
    // The same bytes again: a conflict, as on SQLite, and still one session.
    let again = repo
        .insert_upload(upload("TX-1", 1, "{}"))
        .await
        .unwrap_err();
    assert!(matches!(again, StoreError::Conflict(_)), "{again}");
    assert_eq!(repo.list_sessions("TX-1").await.unwrap().len(), 1);
    repo.close().await;
}

#[tokio::test]
async fn serials_and_timestamps_order_bytewise_as_on_sqlite() {
    let Some((_dir, url)) = fresh_database().await else {
        return;
    };
    let repo = PostgresRepository::connect(&url).await.unwrap();
    // A locale collation would put "a-2" between "A1" and "B" and ignore the dash; the schema
    // asks for "C", byte order, which is SQLite's.
    for (n, serial) in ["b", "a-2", "B", "A1", "_x"].iter().enumerate() {
        repo.insert_upload(upload(serial, n as u64, "{}"))
            .await
            .unwrap();
    }
    let serials: Vec<String> = repo
        .list_devices()
        .await
        .unwrap()
        .into_iter()
        .map(|d| d.serial)
        .collect();
    assert_eq!(serials, ["A1", "B", "_x", "a-2", "b"]);
    repo.close().await;
}

fn gyrocal(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_gyrocal"))
        .args(args)
        .output()
        .expect("gyrocal runs")
}

#[tokio::test]
async fn the_token_commands_work_on_postgres_and_backup_names_pg_dump() {
    let Some((dir, url)) = fresh_database().await else {
        return;
    };
    let created = gyrocal(&[
        "token",
        "create",
        "--role",
        "admin",
        "--name",
        "pg-admin",
        "--database",
        &url,
    ]);
    assert!(created.status.success(), "{created:?}");
    let listed = gyrocal(&["token", "list", "--database", &url]);
    assert!(listed.status.success(), "{listed:?}");
    assert!(String::from_utf8_lossy(&listed.stdout).contains("\tpg-admin\tadmin\t"));
    let revoked = gyrocal(&["token", "revoke", "pg-admin", "--database", &url]);
    assert!(revoked.status.success(), "{revoked:?}");
    let repo = gyrocal::store::connect(&url).await.unwrap();
    let tokens = repo.list_tokens().await.unwrap();
    assert_eq!(tokens.len(), 1);
    assert!(tokens[0].revoked_at.is_some());
    repo.close().await;

    let out = dir.path().join("copy.db");
    let backup = gyrocal(&["backup", out.to_str().unwrap(), "--database", &url]);
    assert_eq!(backup.status.code(), Some(2), "{backup:?}");
    let message = String::from_utf8_lossy(&backup.stderr);
    assert!(message.contains("pg_dump"), "{message}");
    assert!(!out.exists());
}

#[tokio::test]
async fn a_password_in_the_url_is_not_shown_when_the_connection_fails() {
    // Nothing listens on port 1; no cluster needed.
    let url = "postgres://gyrocal:s3cret-pw@127.0.0.1:1/gyrocal";
    let listed = gyrocal(&["token", "list", "--database", url]);
    assert_eq!(listed.status.code(), Some(2), "{listed:?}");
    let message = String::from_utf8_lossy(&listed.stderr);
    assert!(message.contains("gyrocal:***@127.0.0.1:1"), "{message}");
    assert!(!message.contains("s3cret-pw"), "{message}");
}
