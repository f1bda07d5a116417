//! `gyrocal probe`, the container health check, against a real server and against peers that
//! do not answer as one.

use std::io::{Read, Write};
use std::net::TcpListener;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_gyrocal");

/// Runs `gyrocal probe ARGS` with `GYROCAL_LISTEN=listen`, off the test's runtime. The outer
/// bound only catches a hung probe; the probe's own deadline is far shorter.
async fn probe(listen: &str, args: &[&str]) -> Output {
    let mut command = Command::new(BIN);
    command
        .arg("probe")
        .args(args)
        .env("GYROCAL_LISTEN", listen)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    tokio::task::spawn_blocking(move || {
        let mut child = command.spawn().expect("gyrocal probe starts");
        let hang = Instant::now() + Duration::from_secs(120);
        while child.try_wait().expect("wait").is_none() {
            assert!(Instant::now() < hang, "gyrocal probe hung");
            std::thread::sleep(Duration::from_millis(20));
        }
        child.wait_with_output().expect("output")
    })
    .await
    .expect("probe task")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[tokio::test]
async fn a_ready_server_passes_on_the_address_from_gyrocal_listen() {
    let app = crate::support::spawn_app().await;
    let listen = app.addr.to_string();
    let o = probe(&listen, &[]).await;
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(
        String::from_utf8_lossy(&o.stdout).trim(),
        format!("http://{listen}/readyz: 200")
    );

    let o = probe(&listen, &["--check", "live"]).await;
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("/healthz: 200"));

    // A container's GYROCAL_LISTEN is usually 0.0.0.0:PORT: probed on loopback.
    let any = format!("0.0.0.0:{}", app.addr.port());
    let o = probe(&any, &[]).await;
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));

    // --listen wins over the environment, as for `serve`.
    let o = probe("127.0.0.1:1", &["--listen", &listen]).await;
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    app.stop().await;
}

#[tokio::test]
async fn a_stopped_server_fails_with_exit_code_1_naming_the_url() {
    let app = crate::support::spawn_app().await;
    let listen = app.addr.to_string();
    app.stop().await;
    // Nothing listens on the port any more: the connection is refused.
    let o = probe(&listen, &[]).await;
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains(&format!("http://{listen}/readyz")),
        "{}",
        stderr(&o)
    );
}

/// A listener on a thread that answers each connection with `reply` (or with nothing, keeping
/// the connection open, if `reply` is None), after reading the request.
fn peer(reply: Option<&'static [u8]>) -> (String, std::thread::JoinHandle<()>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let handle = std::thread::spawn(move || {
        let (mut conn, _) = listener.accept().unwrap();
        let mut request = [0u8; 1024];
        let _ = conn.read(&mut request);
        match reply {
            Some(bytes) => {
                let _ = conn.write_all(bytes);
            }
            // Hold the connection until the probe gives up and closes it.
            None => while conn.read(&mut request).is_ok_and(|n| n > 0) {},
        }
    });
    (addr, handle)
}

#[tokio::test]
async fn a_not_ready_or_non_http_peer_fails_with_exit_code_1() {
    for (reply, expected) in [
        (
            &b"HTTP/1.1 503 Service Unavailable\r\ncontent-length: 0\r\n\r\n"[..],
            "answered status 503",
        ),
        (b"SSH-2.0-OpenSSH_9.2\r\n", "not an HTTP/1.x status line"),
        (&[b'x'; 4096][..], "no status line in the first 1024 bytes"),
        (b"HTTP/1.1 200", "closed before a status line"),
    ] {
        let (addr, handle) = peer(Some(reply));
        let o = probe(&addr, &[]).await;
        assert_eq!(o.status.code(), Some(1), "{expected}");
        assert!(stderr(&o).contains(expected), "{}", stderr(&o));
        handle.join().unwrap();
    }
}

#[tokio::test]
async fn a_peer_that_never_answers_fails_within_the_probes_timeout() {
    let (addr, handle) = peer(None);
    let o = probe(&addr, &["--timeout-ms", "300"]).await;
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("timed out"), "{}", stderr(&o));
    handle.join().unwrap();
}

#[tokio::test]
async fn port_0_and_bad_options_are_usage_errors() {
    let o = probe("127.0.0.1:0", &[]).await;
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("port 0"), "{}", stderr(&o));
    let o = probe("127.0.0.1:8080", &["--timeout-ms", "0"]).await;
    assert_eq!(o.status.code(), Some(2));
    let o = probe("not-an-address", &[]).await;
    assert_eq!(o.status.code(), Some(2));
}
