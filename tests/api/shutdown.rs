//! Graceful shutdown of the real binary: SIGTERM during an upload lets it finish with 201,
//! refuses new connections, and the process exits 0.
#![cfg(unix)]

use crate::support::Served;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

#[tokio::test]
async fn sigterm_lets_an_in_flight_upload_finish_and_the_process_exits_0() {
    let dir = tempfile::TempDir::new().unwrap();
    let database = crate::support::test_database(dir.path()).await;
    let token = crate::support::create_token_cli(&database, "station", "shutdown-station");
    let mut server = Served::start_in(dir.path(), &database, &[]).await;
    let addr = server.addr;

    // A request that matches no route: logged with route `unmatched`.
    let nope = reqwest::get(server.url("/nope")).await.unwrap();
    assert_eq!(nope.status(), 404);

    // Start an upload and make sure its handler is running before the signal: with
    // `Expect: 100-continue` the server says `100 Continue` when the handler starts reading the
    // body. Then half the body, so the request is in flight.
    let body = crate::support::session_csv(1);
    let mut conn = tokio::net::TcpStream::connect(addr).await.unwrap();
    let head = format!(
        "POST /api/v1/devices/SHUT-1/sessions HTTP/1.1\r\nHost: {addr}\r\nContent-Type: text/csv\r\n\
         Authorization: Bearer {token}\r\nX-Request-Id: shutdown-upload-1\r\n\
         Content-Length: {}\r\nExpect: 100-continue\r\nConnection: close\r\n\r\n",
        body.len()
    );
    conn.write_all(head.as_bytes()).await.unwrap();
    let mut interim = [0u8; 25];
    tokio::time::timeout(crate::support::HANG, conn.read_exact(&mut interim))
        .await
        .expect("100 Continue")
        .unwrap();
    assert!(
        interim.starts_with(b"HTTP/1.1 100 Continue"),
        "{}",
        String::from_utf8_lossy(&interim)
    );
    let half = body.len() / 2;
    conn.write_all(&body[..half]).await.unwrap();
    conn.flush().await.unwrap();

    server.sigterm();
    server
        .wait_for_log(|v| v["message"] == "shutting down")
        .await;
    // New connections are refused once every listening socket is closed.
    crate::support::wait_until_refused(addr).await;

    // The in-flight upload completes.
    conn.write_all(&body[half..]).await.unwrap();
    let mut response = Vec::new();
    tokio::time::timeout(crate::support::HANG, conn.read_to_end(&mut response))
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

    let exit = server.wait_exit().await;
    assert_eq!(exit.code(), Some(0), "exit status 0");
    // The upload's log line carries the caller's request id and the route template.
    let logged = server
        .wait_for_log(|v| {
            v["message"] == "response" && v["span"]["request_id"] == "shutdown-upload-1"
        })
        .await;
    assert_eq!(logged["status"], 201, "{logged}");
    assert!(logged["latency_us"].is_u64(), "{logged}");
    assert_eq!(
        logged["span"]["route"], "/api/v1/devices/{serial}/sessions",
        "{logged}"
    );
    assert_eq!(logged["span"]["path"], "/api/v1/devices/SHUT-1/sessions");
    let unmatched = server
        .wait_for_log(|v| v["message"] == "response" && v["span"]["path"] == "/nope")
        .await;
    assert_eq!(unmatched["span"]["route"], "unmatched", "{unmatched}");
    assert_eq!(unmatched["status"], 404);

    // The version is stored: a restarted server serves it.
    let app = crate::support::spawn_app_in(dir, gyrocal::http::DEFAULT_BODY_LIMIT).await;
    let doc = app.json("/devices/SHUT-1/coefficients").await;
    assert_eq!(doc["version"], 1);
    app.stop().await;
}
