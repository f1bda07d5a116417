//! Stored rows, against the real binary and the real database (SQLite, or PostgreSQL with
//! `GYROCAL_TEST_POSTGRES`): raw sessions come back byte for byte through the stored codec (zstd
//! for a plain body, the client's own gzip as sent), and a row corrupted behind the server's
//! back (with SQL) is a generic 500 problem+json that shows nothing of it, while the log names
//! the table, the column and the row.

use crate::support::{Served, assert_problem, client_with, create_token_cli, session_csv};
use std::io::Write;

/// Runs `sql` on the server's database from outside the server, as an operator's `sqlite3` or
/// `psql` would.
async fn execute(database: &str, sql: &str) {
    use sqlx::Connection;
    let sql = sqlx::AssertSqlSafe(sql.to_string());
    if database.starts_with("sqlite:") {
        let mut c = sqlx::SqliteConnection::connect(database).await.unwrap();
        sqlx::query(sql).execute(&mut c).await.unwrap();
        c.close().await.unwrap();
    } else {
        let mut c = sqlx::PgConnection::connect(database).await.unwrap();
        sqlx::query(sql).execute(&mut c).await.unwrap();
        c.close().await.unwrap();
    }
}

/// `bytes` as an SQL literal of the database's dialect.
fn bytes_literal(database: &str, bytes: &[u8]) -> String {
    let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    if database.starts_with("sqlite:") {
        format!("X'{hex}'")
    } else {
        format!("'\\x{hex}'::bytea")
    }
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

/// The response to a GET, its status, headers and body.
async fn get(
    client: &reqwest::Client,
    url: String,
) -> (u16, reqwest::header::HeaderMap, bytes::Bytes) {
    let r = client.get(url).send().await.unwrap();
    let status = r.status().as_u16();
    let headers = r.headers().clone();
    (status, headers, r.bytes().await.unwrap())
}

#[tokio::test]
async fn raw_sessions_round_trip_and_corrupt_rows_are_a_logged_500() {
    let dir = tempfile::TempDir::new().unwrap();
    let database = crate::support::test_database(dir.path()).await;
    let station = client_with(&create_token_cli(&database, "station", "line-1"));
    let admin = client_with(&create_token_cli(&database, "admin", "ops"));
    let server = Served::start_in(dir.path(), &database, &[]).await;

    // One session a device, each to be corrupted in its own way; the last one gzip.
    let mut ids = Vec::new();
    let mut sent = Vec::new();
    for n in 0..6u64 {
        let csv = session_csv(n);
        let (body, encoding) = if n == 5 {
            (gzip(&csv), "gzip")
        } else {
            (csv, "identity")
        };
        let r = station
            .post(server.api(&format!("/devices/C-{n}/sessions")))
            .header("content-type", "text/csv")
            .header("content-encoding", encoding)
            .body(body.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), 201);
        let v: serde_json::Value = r.json().await.unwrap();
        ids.push(v["session_id"].as_i64().expect("session_id"));
        sent.push(body);
    }

    // Before any damage: the exact bytes back, a plain body inflated from its zstd, the gzip
    // one as it was sent.
    for (n, id) in ids.iter().enumerate() {
        let (status, headers, body) = get(&admin, server.api(&format!("/sessions/{id}/raw"))).await;
        assert_eq!(status, 200, "session {id}");
        assert_eq!(body.as_ref(), &sent[n][..], "session {id} byte for byte");
        let encoding = headers.get("content-encoding").map(|v| v.to_str().unwrap());
        assert_eq!(encoding, (n == 5).then_some("gzip"), "session {id}");
    }
    let codecs = if database.starts_with("sqlite:") {
        let mut c = <sqlx::SqliteConnection as sqlx::Connection>::connect(&database)
            .await
            .unwrap();
        sqlx::query_scalar::<_, String>("SELECT raw_codec FROM sessions ORDER BY id")
            .fetch_all(&mut c)
            .await
            .unwrap()
    } else {
        let mut c = <sqlx::PgConnection as sqlx::Connection>::connect(&database)
            .await
            .unwrap();
        sqlx::query_scalar::<_, String>("SELECT raw_codec FROM sessions ORDER BY id")
            .fetch_all(&mut c)
            .await
            .unwrap()
    };
    assert_eq!(codecs, ["zstd", "zstd", "zstd", "zstd", "zstd", "gzip"]);

    // A row as every row from before the codec column holds it: the server's gzip, which the
    // migration labelled `gzip`. It still reads byte for byte, and refits; so do the zstd and
    // the client-gzip rows.
    execute(
        &database,
        &format!(
            "UPDATE sessions SET raw = {}, raw_codec = 'gzip', client_gzip = {} WHERE id = {}",
            bytes_literal(&database, &gzip(&sent[3])),
            if database.starts_with("sqlite:") {
                "0"
            } else {
                "false"
            },
            ids[3]
        ),
    )
    .await;
    let (status, headers, body) =
        get(&admin, server.api(&format!("/sessions/{}/raw", ids[3]))).await;
    assert_eq!((status, body.as_ref()), (200, &sent[3][..]));
    assert!(headers.get("content-encoding").is_none());
    for id in [ids[0], ids[3], ids[5]] {
        let r = admin
            .post(server.api(&format!("/sessions/{id}/fit")))
            .json(&serde_json::json!({}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), 201, "refit of session {id}");
    }

    // (what is damaged, the request that reads it, what the log must name)
    let cases = [
        (
            format!(
                "UPDATE sessions SET steps_json = '[{{\"axis\": \"x\", ' WHERE id = {}",
                ids[0]
            ),
            format!("/sessions/{}", ids[0]),
            format!("sessions.steps_json of the row with id {}", ids[0]),
        ),
        (
            format!(
                "UPDATE sessions SET sha256 = 'abc123' WHERE id = {}",
                ids[1]
            ),
            "/devices/C-1/sessions".to_string(),
            format!("sessions.sha256 of the row with id {}", ids[1]),
        ),
        (
            format!(
                "UPDATE sessions SET content_type = 'text/plain' WHERE id = {}",
                ids[2]
            ),
            format!("/sessions/{}/raw", ids[2]),
            format!("sessions.content_type of the row with id {}", ids[2]),
        ),
        (
            "UPDATE devices SET first_seen = '2026-99-99T::Z' WHERE serial = 'C-3'".to_string(),
            "/devices/C-3".to_string(),
            "devices.first_seen of the row with serial \"C-3\"".to_string(),
        ),
        (
            // A zstd frame's magic bytes, then nothing of the frame.
            format!(
                "UPDATE sessions SET raw = {} WHERE id = {}",
                bytes_literal(&database, &[0x28, 0xb5, 0x2f, 0xfd, 0x00]),
                ids[4]
            ),
            format!("/sessions/{}/raw", ids[4]),
            format!("sessions.raw of the row with id {}", ids[4]),
        ),
    ];
    for (sql, path, named) in cases {
        execute(&database, &sql).await;
        let (status, headers, body) = get(&admin, server.api(&path)).await;
        let problem: serde_json::Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(status, 500, "{path} after {sql}: {problem}");
        assert_problem(500, &headers, &problem);
        assert_eq!(
            problem["detail"], "an internal error occurred; it has been logged",
            "{path}"
        );
        let text = String::from_utf8_lossy(&body);
        for secret in [
            "sessions",
            "devices",
            "steps_json",
            "sha256",
            "corrupt",
            "C-3",
        ] {
            assert!(
                !text.contains(secret) || path.contains(secret),
                "{path}: the problem shows {secret:?}: {text}"
            );
        }
        let line = server
            .wait_for_log(|v| {
                v["level"] == "ERROR"
                    && v["error"]
                        .as_str()
                        .is_some_and(|e| e.contains("stored data is corrupt") && e.contains(&named))
            })
            .await;
        assert!(line["error"].is_string(), "{line}");
    }

    // What was not damaged still reads.
    let (status, _, body) = get(&admin, server.api(&format!("/sessions/{}/raw", ids[5]))).await;
    assert_eq!((status, body.as_ref()), (200, &sent[5][..]));
}
