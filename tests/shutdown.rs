//! Graceful shutdown of the real binary: SIGTERM during an upload lets it finish with 201,
//! refuses new connections, and the process exits 0.
#![cfg(unix)]

mod support;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

#[tokio::test]
async fn sigterm_lets_an_in_flight_upload_finish_and_the_process_exits_0() {
    let dir = tempfile::TempDir::new().unwrap();
    let database = support::test_database(dir.path()).await;
    let created = Command::new(env!("CARGO_BIN_EXE_gyrocal"))
        .args([
            "token",
            "create",
            "--role",
            "station",
            "--name",
            "shutdown-station",
        ])
        .args(["--database", &database])
        .output()
        .expect("gyrocal token create runs");
    assert!(created.status.success(), "{created:?}");
    let token = String::from_utf8(created.stdout)
        .unwrap()
        .lines()
        .last()
        .unwrap()
        .to_string();
    let mut child = Command::new(env!("CARGO_BIN_EXE_gyrocal"))
        .args(["serve", "--listen", "127.0.0.1:0", "--database", &database])
        .arg("--signing-key")
        .arg(dir.path().join("gyrocal-signing.key"))
        .args(["--log-format", "json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("gyrocal serve starts");
    // Read the bound address from the startup log line; keep draining the log afterwards.
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let log = std::thread::spawn(move || {
        let mut lines = Vec::new();
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line)
                && let Some(addr) = v["addr"].as_str()
            {
                let _ = tx.send(addr.to_string());
            }
            lines.push(line);
        }
        lines
    });
    let addr = rx
        .recv_timeout(Duration::from_secs(30))
        .expect("the server logs its address");

    // A request that matches no route: logged with route `unmatched`.
    let nope = reqwest::get(format!("http://{addr}/nope")).await.unwrap();
    assert_eq!(nope.status(), 404);

    // Start an upload: headers and half the body, so the request is in flight.
    let body = support::session_csv(1);
    let mut conn = tokio::net::TcpStream::connect(&addr).await.unwrap();
    let head = format!(
        "POST /api/v1/devices/SHUT-1/sessions HTTP/1.1\r\nHost: {addr}\r\nContent-Type: text/csv\r\n\
         Authorization: Bearer {token}\r\nX-Request-Id: shutdown-upload-1\r\n\
         Content-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    conn.write_all(head.as_bytes()).await.unwrap();
    let half = body.len() / 2;
    conn.write_all(&body[..half]).await.unwrap();
    conn.flush().await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;

    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    tokio::time::sleep(Duration::from_millis(300)).await;

    // New connections are refused once the listener is closed (allow it a moment).
    let mut refused = false;
    for _ in 0..20 {
        if tokio::net::TcpStream::connect(&addr).await.is_err() {
            refused = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(refused, "no new connections after SIGTERM");

    // The in-flight upload completes.
    conn.write_all(&body[half..]).await.unwrap();
    let mut response = Vec::new();
    tokio::time::timeout(Duration::from_secs(60), conn.read_to_end(&mut response))
        .await
        .expect("the response arrives")
        .unwrap();
    let response = String::from_utf8_lossy(&response);
    assert!(
        response.starts_with("HTTP/1.1 201"),
        "the upload finishes: {response}"
    );
    assert!(
        response.contains("x-request-id: shutdown-upload-1"),
        "{response}"
    );

    let exit = tokio::task::spawn_blocking(move || child.wait())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(exit.code(), Some(0), "exit status 0");
    let lines = log.join().unwrap();
    assert!(
        lines.iter().any(|l| l.contains("shutting down")),
        "{lines:?}"
    );
    // The upload's log line carries the caller's request id and the route template.
    let logged = lines
        .iter()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["message"] == "response" && v["span"]["request_id"] == "shutdown-upload-1")
        .unwrap_or_else(|| panic!("no response line for the upload: {lines:?}"));
    assert_eq!(logged["status"], 201, "{logged}");
    assert!(logged["latency_us"].is_u64(), "{logged}");
    assert_eq!(
        logged["span"]["route"], "/api/v1/devices/{serial}/sessions",
        "{logged}"
    );
    assert_eq!(logged["span"]["path"], "/api/v1/devices/SHUT-1/sessions");
    let unmatched = lines
        .iter()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["message"] == "response" && v["span"]["path"] == "/nope")
        .unwrap_or_else(|| panic!("no response line for /nope: {lines:?}"));
    assert_eq!(unmatched["span"]["route"], "unmatched", "{unmatched}");
    assert_eq!(unmatched["status"], 404);

    // The version is stored: a restarted server serves it.
    let app = support::spawn_app_in(dir, gyrocal::http::DEFAULT_BODY_LIMIT).await;
    let doc = app.json("/devices/SHUT-1/coefficients").await;
    assert_eq!(doc["version"], 1);
    app.stop().await;
}
