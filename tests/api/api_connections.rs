//! What happens on the connection around a request: `Expect: 100-continue`, refused bodies,
//! graceful shutdown across serving threads. Raw TCP where the client library would hide it.
use crate::support::{TestApp, session_csv_with, spawn_app, spawn_app_in};
use gyrocal::auth::Role;
use gyrocal::server::{Server, ServerConfig};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// Everything the server sends within `wait`, and whether it closed the connection (and when).
async fn read_for(stream: &mut TcpStream, wait: Duration) -> (String, Option<Duration>) {
    let started = Instant::now();
    let deadline = tokio::time::Instant::now() + wait;
    let mut out = Vec::new();
    let mut buf = [0u8; 16 * 1024];
    loop {
        match tokio::time::timeout_at(deadline, stream.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return (text(out), Some(started.elapsed())),
            Ok(Ok(n)) => out.extend_from_slice(&buf[..n]),
            Err(_) => return (text(out), None),
        }
    }
}

fn text(bytes: Vec<u8>) -> String {
    String::from_utf8_lossy(&bytes).into_owned()
}

/// Sends a request head announcing a body of `length` bytes with `Expect: 100-continue`, sends
/// no body, and returns what came back within 5 s.
async fn expecting(app: &TestApp, head: &str, length: usize) -> (String, Option<Duration>) {
    let mut stream = TcpStream::connect(app.addr).await.unwrap();
    let request = format!(
        "{head}\r\nhost: gyrocal\r\ncontent-length: {length}\r\nexpect: 100-continue\r\n\r\n"
    );
    stream.write_all(request.as_bytes()).await.unwrap();
    read_for(&mut stream, Duration::from_secs(5)).await
}

#[tokio::test]
async fn a_request_refused_before_its_body_never_invites_the_body_and_is_closed_promptly() {
    let app = spawn_app_in(tempfile::TempDir::new().unwrap(), 1000).await;
    let admin = app.token(Role::Admin, "conn-admin", None).await;
    let cases = [
        // No token: 401.
        (
            "POST /api/v1/devices/C1/sessions HTTP/1.1\r\ncontent-type: text/csv".to_string(),
            100_000,
            "401",
        ),
        // Declared over the body limit (1000 bytes here): 413 before a byte is read.
        (
            format!(
                "POST /api/v1/devices/C1/sessions HTTP/1.1\r\ncontent-type: text/csv\r\n\
                 authorization: Bearer {admin}"
            ),
            50_000_000,
            "413",
        ),
        // A handler that takes no body at all.
        (
            format!("GET /api/v1/devices HTTP/1.1\r\nauthorization: Bearer {admin}"),
            100_000,
            "200",
        ),
    ];
    for (head, length, status) in cases {
        let (got, closed) = expecting(&app, &head, length).await;
        let first = got.lines().next().unwrap_or("");
        assert!(
            !got.contains("100 Continue"),
            "invited a body nobody reads: {got}"
        );
        assert!(first.starts_with(&format!("HTTP/1.1 {status}")), "{got}");
        // The client never sends the body it was not asked for: the server must not wait for it.
        assert!(closed.is_some(), "still open after 5 s: {got}");
    }
    app.stop().await;
}

#[tokio::test]
async fn an_unread_body_is_drained_and_the_next_request_on_the_connection_is_answered() {
    let app = spawn_app().await;
    let mut stream = TcpStream::connect(app.addr).await.unwrap();
    let mut request = b"POST /api/v1/devices/C2/sessions HTTP/1.1\r\nhost: gyrocal\r\n\
        content-type: text/csv\r\ncontent-length: 300000\r\n\r\n"
        .to_vec();
    request.extend_from_slice(&[b'a'; 300_000]);
    request
        .extend_from_slice(b"GET /healthz HTTP/1.1\r\nhost: gyrocal\r\nconnection: close\r\n\r\n");
    stream.write_all(&request).await.unwrap();
    let (got, closed) = read_for(&mut stream, Duration::from_secs(10)).await;
    assert!(got.starts_with("HTTP/1.1 401"), "{got}");
    let second = got.find("HTTP/1.1 200").map(|at| &got[at..]);
    assert!(
        second.is_some_and(|s| s.contains("\"status\"")),
        "no answer to the second request: {got}"
    );
    assert!(closed.is_some());
    app.stop().await;
}

/// Graceful shutdown with four serving threads: every upload in flight, whichever thread
/// accepted its connection, finishes with 201 and the server stops cleanly.
#[tokio::test]
async fn shutdown_finishes_the_uploads_in_flight_on_every_serving_thread() {
    let dir = tempfile::TempDir::new().unwrap();
    let database = crate::support::test_database(dir.path()).await;
    let mut config = ServerConfig::new("127.0.0.1:0".parse().unwrap(), database.clone());
    config.http_threads = 4;
    config.signing_key = Some(dir.path().join("gyrocal-signing.key"));
    let server = Server::bind(&config).await.unwrap();
    let addr = server.local_addr().unwrap();
    let repo = gyrocal::store::connect(&database).await.unwrap();
    let (token, _) = gyrocal::service::tokens::Tokens::new(&*repo)
        .create_for(Role::Station, "conn-st", None)
        .await
        .unwrap();
    repo.close().await;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let running = tokio::spawn(server.run(async {
        let _ = stopped.await;
    }));
    // Twelve connections (spread over the threads by the kernel), each upload in its handler
    // when the signal comes: `Expect: 100-continue` makes the server say `100 Continue` when the
    // handler starts reading the body, and only then is the body sent.
    let body = session_csv_with(1, 100);
    let mut streams = Vec::new();
    for i in 0..12 {
        let mut stream = TcpStream::connect(addr).await.unwrap();
        let head = format!(
            "POST /api/v1/devices/C3-{i}/sessions HTTP/1.1\r\nhost: gyrocal\r\n\
             content-type: text/csv\r\nauthorization: Bearer {token}\r\n\
             content-length: {}\r\nexpect: 100-continue\r\nconnection: close\r\n\r\n",
            body.len()
        );
        stream.write_all(head.as_bytes()).await.unwrap();
        let mut interim = [0u8; 25];
        tokio::time::timeout(Duration::from_secs(30), stream.read_exact(&mut interim))
            .await
            .expect("100 Continue within 30 s")
            .unwrap();
        assert!(interim.starts_with(b"HTTP/1.1 100 Continue"), "upload {i}");
        streams.push(stream);
    }
    let _ = stop.send(());
    // Shutdown has begun on every serving thread once a new connection is refused: each thread
    // closes its listening socket when it gets the signal. Only then is any body sent, so every
    // upload below really runs through the graceful shutdown.
    crate::support::wait_until_refused(addr).await;
    for (i, mut stream) in streams.into_iter().enumerate() {
        stream.write_all(&body).await.unwrap();
        let (got, closed) = read_for(&mut stream, Duration::from_secs(60)).await;
        assert!(got.contains("HTTP/1.1 201"), "upload {i}: {got}");
        assert!(closed.is_some(), "upload {i}: connection left open");
    }
    let result = tokio::time::timeout(Duration::from_secs(60), running)
        .await
        .expect("the server stops")
        .unwrap();
    assert!(result.is_ok(), "{result:?}");
}

/// Writes `body_len` bytes as 64 KiB chunks of a chunked body after `head`, until the server
/// closes the connection (a write fails) or all is sent; returns the body bytes written, and
/// everything the server sent until it closed (read concurrently, up to an outer bound).
async fn send_chunked_until_closed(
    addr: std::net::SocketAddr,
    head: &str,
    body_len: usize,
) -> (usize, String) {
    let stream = TcpStream::connect(addr).await.unwrap();
    let (mut read, mut write) = stream.into_split();
    let reader = tokio::spawn(async move {
        let mut out = Vec::new();
        let _ = tokio::time::timeout(crate::support::HANG, read.read_to_end(&mut out)).await;
        text(out)
    });
    write.write_all(head.as_bytes()).await.unwrap();
    let chunk = vec![b'a'; 64 * 1024];
    let framed = [
        format!("{:x}\r\n", chunk.len()).into_bytes(),
        chunk,
        b"\r\n".to_vec(),
    ]
    .concat();
    let mut written = 0;
    while written < body_len {
        let sent = tokio::time::timeout(crate::support::HANG, write.write_all(&framed))
            .await
            .expect("the server neither reads nor closes");
        if sent.is_err() {
            break;
        }
        written += 64 * 1024;
    }
    if written >= body_len {
        let _ = write.write_all(b"0\r\n\r\n").await;
    }
    let got = reader.await.unwrap();
    drop(write);
    (written, got)
}

/// A refused request's body is drained up to `DRAIN_LIMIT` (16 MiB), no further: a chunked
/// body (no declared length) longer than that gets its answer, and then the connection is
/// closed once the server has read past the cap, not after the client has sent all of it.
/// Within the cap the connection stays usable (the next request on it is answered).
#[tokio::test]
async fn a_refused_body_past_the_drain_limit_closes_the_connection() {
    use gyrocal::http::drain::DRAIN_LIMIT;
    let app = spawn_app().await;
    let limit = usize::try_from(DRAIN_LIMIT).unwrap();
    let head = "POST /api/v1/devices/C4/sessions HTTP/1.1\r\nhost: gyrocal\r\n\
        content-type: text/csv\r\ntransfer-encoding: chunked\r\n\r\n";

    // 64 MiB offered: the server stops reading a little past 16 MiB and closes. What the client
    // could still write after that is what the socket buffers (and the server's read buffer)
    // hold on loopback: 4-6 MiB measured (21-23 MB written in all); 16 MiB is the allowance,
    // far short of 64 MiB.
    let (written, got) = send_chunked_until_closed(app.addr, head, 4 * limit).await;
    eprintln!("closed after {written} bytes of a chunked body (cap {limit})");
    assert!(got.starts_with("HTTP/1.1 401"), "{got}");
    assert!(
        written > limit,
        "closed after {written} bytes, within the cap"
    );
    assert!(
        written < 2 * limit,
        "{written} bytes accepted: the drain did not stop at {limit}"
    );

    // Within the cap: drained, and the next request on the connection is answered.
    let mut stream = TcpStream::connect(app.addr).await.unwrap();
    stream.write_all(head.as_bytes()).await.unwrap();
    let chunk = vec![b'a'; 64 * 1024];
    for _ in 0..(limit / chunk.len() - 16) {
        stream
            .write_all(format!("{:x}\r\n", chunk.len()).as_bytes())
            .await
            .unwrap();
        stream.write_all(&chunk).await.unwrap();
        stream.write_all(b"\r\n").await.unwrap();
    }
    stream
        .write_all(b"0\r\n\r\nGET /healthz HTTP/1.1\r\nhost: gyrocal\r\nconnection: close\r\n\r\n")
        .await
        .unwrap();
    let (got, closed) = read_for(&mut stream, crate::support::HANG).await;
    assert!(got.starts_with("HTTP/1.1 401"), "{got}");
    assert!(
        got.matches("HTTP/1.1 200").count() == 1,
        "no answer to the request after a 15 MiB drained body: {got}"
    );
    assert!(closed.is_some());
    app.stop().await;
}

/// A refused request whose body stalls is not drained forever: after `DRAIN_TIME` (10 s, a
/// constant in src/http/drain.rs) the drain gives up and the connection is closed. The bound
/// here is DRAIN_TIME plus a generous margin against a hang, not a measurement; a body timeout
/// of the connection that closes it sooner satisfies the claim as well.
#[tokio::test]
async fn a_stalled_drain_gives_up_and_closes_the_connection() {
    use gyrocal::http::drain::DRAIN_TIME;
    let app = spawn_app().await;
    let mut stream = TcpStream::connect(app.addr).await.unwrap();
    // Declared 1 MiB (within the drain limit, so it is drained), 64 KiB sent, then nothing.
    stream
        .write_all(
            b"POST /api/v1/devices/C5/sessions HTTP/1.1\r\nhost: gyrocal\r\n\
              content-type: text/csv\r\ncontent-length: 1048576\r\n\r\n",
        )
        .await
        .unwrap();
    stream.write_all(&[b'a'; 64 * 1024]).await.unwrap();
    let started = Instant::now();
    let (got, closed) = read_for(&mut stream, DRAIN_TIME + crate::support::HANG).await;
    assert!(got.starts_with("HTTP/1.1 401"), "{got}");
    let closed = closed.expect("the stalled drain never gave up");
    eprintln!(
        "closed {closed:?} after the body stalled ({:?} in all)",
        started.elapsed()
    );
    app.stop().await;
}
