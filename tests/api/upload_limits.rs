//! Uploads in flight and the fit deadline, against the real binary (`gyrocal serve` as a child
//! process on a free port, tokens from `gyrocal token create`):
//!
//! - an upload whose fit would run past `--fit-deadline` gets 422 and its fit thread ends;
//! - uploads whose clients disconnect never run more fits than `--fit-workers`;
//! - SIGTERM with fits in flight exits (after at most the deadline), not hangs;
//! - a gzip bomb gets 413 naming both sizes, without the server inflating past the limit;
//! - eight 64 MB uploads at once stay under the RSS bound of docs/operations.md;
//! - the budget of bytes in flight answers 503 with `Retry-After`;
//! - a body that trickles or stalls is cut off with 408.
//!
//! How busy fit threads are counted ([`busy_threads`]): a thread doing a fit is CPU-bound, so it
//! is always running or runnable, state `R` in `/proc/PID/task/TID/stat`, even when the (shared,
//! 2-core) machine gives it no CPU; an idle serving or blocking-pool thread sleeps (`S`). A thread
//! that is `R` in at least 80% of 25 samples over about a second is counted as busy: a serving
//! thread that handles a request now and then is not, a fit thread always is. The count does not
//! depend on thread names, so it counts the same on a server that runs its fits elsewhere.
#![cfg(target_os = "linux")]

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

const BIN: &str = env!("CARGO_BIN_EXE_gyrocal");

/// Outer bounds that only catch hangs.
const HANG: Duration = Duration::from_secs(180);

/// A `gyrocal serve` child process with a station token; dropped, it is killed and reaped.
struct Served {
    child: Child,
    addr: String,
    token: String,
    _dir: tempfile::TempDir,
    log: Option<std::thread::JoinHandle<Vec<String>>>,
}

impl Served {
    fn start(args: &[&str]) -> Served {
        let dir = tempfile::TempDir::new().unwrap();
        let database = format!("sqlite://{}", dir.path().join("gyrocal.db").display());
        let created = Command::new(BIN)
            .args(["token", "create", "--role", "station", "--name", "limits"])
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
        let mut child = Command::new(BIN)
            .args(["serve", "--listen", "127.0.0.1:0", "--database", &database])
            .args(["--log-format", "json", "--http-threads", "1"])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("gyrocal serve starts");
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
            .recv_timeout(Duration::from_secs(60))
            .expect("the server logs its address");
        Served {
            child,
            addr,
            token,
            _dir: dir,
            log: Some(log),
        }
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn client(&self) -> reqwest::Client {
        crate::support::client_with(&self.token)
    }

    fn upload_url(&self, serial: &str, query: &str) -> String {
        format!(
            "http://{}/api/v1/devices/{serial}/sessions{query}",
            self.addr
        )
    }

    /// Sends an upload over a connection of its own, the whole body, and keeps the connection
    /// (dropping it aborts the upload).
    async fn send_upload(&self, serial: &str, query: &str, body: &[u8]) -> TcpStream {
        let mut conn = TcpStream::connect(&self.addr).await.unwrap();
        conn.write_all(self.head(serial, query, body.len()).as_bytes())
            .await
            .unwrap();
        conn.write_all(body).await.unwrap();
        conn.flush().await.unwrap();
        conn
    }

    fn head(&self, serial: &str, query: &str, length: usize) -> String {
        format!(
            "POST /api/v1/devices/{serial}/sessions{query} HTTP/1.1\r\nHost: {}\r\n\
             Content-Type: text/csv\r\nAuthorization: Bearer {}\r\nContent-Length: {length}\r\n\
             Connection: close\r\n\r\n",
            self.addr, self.token
        )
    }

    fn sigterm(&self) {
        let status = Command::new("kill")
            .args(["-TERM", &self.pid().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
    }

    /// Waits for the process to exit, at most `bound`.
    fn wait_exit(&mut self, bound: Duration) -> std::process::ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(
                start.elapsed() < bound,
                "the server did not exit within {bound:?} of SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn log_lines(&mut self) -> Vec<String> {
        self.log
            .take()
            .map(|h| h.join().unwrap())
            .unwrap_or_default()
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The response of a raw connection that sent `Connection: close`: status and body.
async fn response_of(mut conn: TcpStream) -> (u16, String, String) {
    let mut bytes = Vec::new();
    tokio::time::timeout(HANG, conn.read_to_end(&mut bytes))
        .await
        .expect("the response arrives")
        .unwrap();
    split_response(&bytes)
}

fn split_response(bytes: &[u8]) -> (u16, String, String) {
    let text = String::from_utf8_lossy(bytes).to_string();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status = head
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no status line in {text:?}"));
    (status, head.to_ascii_lowercase(), body.to_string())
}

/// The threads of `pid`: (tid, name, state).
fn threads(pid: u32) -> Vec<(u32, String, char)> {
    let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return Vec::new();
    };
    dir.filter_map(|entry| {
        let entry = entry.ok()?;
        let tid: u32 = entry.file_name().to_str()?.parse().ok()?;
        let stat = std::fs::read_to_string(entry.path().join("stat")).ok()?;
        // `tid (comm) state ...`; the name may hold spaces and parentheses.
        let open = stat.find('(')?;
        let close = stat.rfind(')')?;
        let name = stat[open + 1..close].to_string();
        let state = stat[close + 1..].trim_start().chars().next()?;
        Some((tid, name, state))
    })
    .collect()
}

/// The threads of `pid` that are runnable in at least 80% of 25 samples over about a second
/// (see the module documentation).
fn busy_threads(pid: u32) -> usize {
    const SAMPLES: usize = 25;
    let mut runnable = std::collections::HashMap::<u32, usize>::new();
    for _ in 0..SAMPLES {
        for (tid, _, state) in threads(pid) {
            if state == 'R' {
                *runnable.entry(tid).or_default() += 1;
            }
        }
        std::thread::sleep(Duration::from_millis(40));
    }
    runnable
        .values()
        .filter(|&&n| n * 10 >= SAMPLES * 8)
        .count()
}

/// Waits until `done(busy_threads)` holds, at most [`HANG`]; returns the last count.
fn wait_busy(pid: u32, what: &str, done: impl Fn(usize) -> bool) -> usize {
    let start = Instant::now();
    loop {
        let busy = busy_threads(pid);
        if done(busy) {
            return busy;
        }
        assert!(
            start.elapsed() < HANG,
            "{what}: still {busy} busy threads after {HANG:?}"
        );
    }
}

/// Waits until `done()` holds, at most [`HANG`].
fn wait_until(what: &str, done: impl Fn() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < HANG, "{what}: not within {HANG:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// CPU time of the whole process (user + system), in clock ticks.
fn cpu_ticks(pid: u32) -> u64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let after = &stat[stat.rfind(')').unwrap() + 2..];
    let fields: Vec<&str> = after.split(' ').collect();
    // Fields 14 and 15 of stat (utime, stime) are 12 and 13 after the state (field 3).
    fields[11].parse::<u64>().unwrap() + fields[12].parse::<u64>().unwrap()
}

/// A kernel value of `/proc/PID/status` in KiB (e.g. `VmHWM`).
fn status_kib(pid: u32, key: &str) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix(':'))
        .and_then(|v| v.trim().trim_end_matches(" kB").parse().ok())
        .unwrap_or_else(|| panic!("no {key} in {status}"))
}

/// A session whose fit is slow: 20,000 rates per axis with two samples each (4.3 MB), to be
/// uploaded with `min_samples=2`, whose steps alternate between two noise levels a hundred
/// times apart. The moderated variances (`calib::moderated`) then keep each step's own
/// estimate, a chi-square of one degree of freedom, and the criterion buys hundreds of
/// segments an axis: 7.7 s on this machine (with one noise level the same fit takes 0.03 s).
/// Reading it takes a fraction of a second.
fn heavy_session() -> Vec<u8> {
    let mut out = b"axis,rate_dps,gx,gy,gz\n".to_vec();
    let mut noise = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = || {
        noise ^= noise << 13;
        noise ^= noise >> 7;
        noise ^= noise << 17;
        (noise % 2001) as f64 / 10_000.0 - 0.1
    };
    for (a, axis) in ["x", "y", "z"].into_iter().enumerate() {
        for i in 0..20_000 {
            let rate = -300.0 + f64::from(i) * 0.1;
            let scale = if i % 2 == 1 { 1.0 } else { 0.01 };
            for _ in 0..2 {
                let mut g = [next() * scale, next() * scale, next() * scale];
                g[a] += rate * 1.001 + 1e-6 * rate * rate;
                writeln!(out, "{axis},{rate:.1},{:.5},{:.5},{:.5}", g[0], g[1], g[2]).unwrap();
            }
        }
    }
    out
}

const HEAVY: &str = "?min_samples=2";

fn fit_threads(pid: u32) -> usize {
    threads(pid)
        .iter()
        .filter(|(_, name, _)| name == "gyrocal-fit")
        .count()
}

#[tokio::test]
async fn a_fit_past_the_deadline_is_a_422_and_its_thread_ends() {
    let server = Served::start(&["--fit-deadline", "2s", "--fit-workers", "2"]);
    let pid = server.pid();
    let client = server.client();
    let upload = |serial: &str, body: Vec<u8>| {
        client
            .post(server.upload_url(serial, ""))
            .header("content-type", "text/csv")
            .body(body)
            .send()
    };
    // A first upload opens the database connections and the threads that serving one needs.
    assert_eq!(
        upload("SLOW-0", crate::support::session_csv(1))
            .await
            .unwrap()
            .status(),
        201
    );
    let before = threads(pid).len();
    let body = heavy_session();
    let conn = server.send_upload("SLOW-1", HEAVY, &body).await;
    let (status, head, text) = response_of(conn).await;
    assert_eq!(status, 422, "{head}\n{text}");
    assert!(
        head.contains("content-type: application/problem+json"),
        "{head}"
    );
    let problem: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(problem["type"], "urn:gyrocal:problem:unfittable-session");
    let detail = problem["detail"].as_str().unwrap();
    assert!(detail.contains("fit deadline of 2000 ms"), "{detail}");
    // The fit's thread is gone: none is busy, and the process is back to its threads of before
    // (the runtime's blocking pool lets an idle thread go after 10 s).
    wait_busy(pid, "the timed-out fit stops", |busy| busy == 0);
    wait_until("the fit thread ends", || fit_threads(pid) == 0);
    wait_until("the thread count is back where it was", || {
        threads(pid).len() <= before
    });
    // The pool is free again: a session that fits is stored.
    assert_eq!(
        upload("SLOW-2", crate::support::session_csv(2))
            .await
            .unwrap()
            .status(),
        201
    );
}

#[tokio::test]
async fn aborted_uploads_never_run_more_fits_than_the_workers() {
    let server = Served::start(&["--fit-deadline", "10m", "--fit-workers", "2"]);
    let pid = server.pid();
    let body = heavy_session();
    let a = server.send_upload("ABORT-A", HEAVY, &body).await;
    let b = server.send_upload("ABORT-B", HEAVY, &body).await;
    wait_busy(pid, "two fits start", |busy| busy >= 2);
    // The clients give up. Their fits must stop before others start in their slots.
    drop((a, b));
    let mut waiting = Vec::new();
    for serial in ["ABORT-C", "ABORT-D", "ABORT-E"] {
        waiting.push(server.send_upload(serial, HEAVY, &body).await);
    }
    wait_busy(pid, "the next two fits start", |busy| busy >= 2);
    for _ in 0..5 {
        let busy = busy_threads(pid);
        assert!(
            busy <= 2,
            "{busy} busy threads with --fit-workers 2: {:?}",
            threads(pid)
        );
    }
    // All clients gone: every fit stops, long before its ten-minute deadline.
    drop(waiting);
    wait_busy(pid, "the cancelled fits stop", |busy| busy == 0);
    wait_until("the fit threads end", || fit_threads(pid) == 0);
    let r = server
        .client()
        .post(server.upload_url("ABORT-F", ""))
        .header("content-type", "text/csv")
        .body(crate::support::session_csv(2))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201, "the freed slots admit new uploads");
}

#[tokio::test]
async fn sigterm_with_fits_in_flight_exits_after_at_most_the_deadline() {
    let mut server = Served::start(&["--fit-deadline", "5s", "--fit-workers", "2"]);
    let pid = server.pid();
    let body = heavy_session();
    let waiting = server.send_upload("TERM-A", HEAVY, &body).await;
    let aborted = server.send_upload("TERM-B", HEAVY, &body).await;
    wait_busy(pid, "two fits start", |busy| busy >= 2);
    drop(aborted);
    server.sigterm();
    // The client still waiting gets its answer: the fit ran into the deadline.
    let (status, head, text) = response_of(waiting).await;
    assert_eq!(status, 422, "{head}\n{text}");
    let exit = server.wait_exit(HANG);
    assert_eq!(exit.code(), Some(0), "exit status 0");
    let lines = server.log_lines();
    assert!(
        lines.iter().any(|l| l.contains("shutting down")),
        "{lines:?}"
    );
}

/// A gzip body of `members` gzip members, each 1 MiB of CSV rows of one step: it inflates to
/// `members` MiB (plus a header line) from about 2 KiB a member.
fn gzip_bomb(members: usize) -> Vec<u8> {
    use flate2::{Compression, write::GzEncoder};
    let gzip = |data: &[u8]| {
        let mut e = GzEncoder::new(Vec::new(), Compression::best());
        e.write_all(data).unwrap();
        e.finish().unwrap()
    };
    let rows: Vec<u8> = b"x,1,1.0,0.0,0.0\n".repeat((1 << 20) / 16);
    let mut bomb = gzip(b"axis,rate_dps,gx,gy,gz\n");
    let member = gzip(&rows);
    for _ in 0..members {
        bomb.extend_from_slice(&member);
    }
    bomb
}

#[tokio::test]
async fn a_gzip_bomb_is_a_413_naming_both_sizes_without_inflating_past_the_limit() {
    // Body limit 4 MiB: the inflated limit is 2 x that, 8 MiB.
    let server = Served::start(&["--body-limit", "4194304"]);
    let pid = server.pid();
    let client = server.client();
    let mut cpu = Vec::new();
    for (serial, members) in [("BOMB-1", 256), ("BOMB-2", 1024)] {
        let bomb = gzip_bomb(members);
        assert!(bomb.len() < 4 << 20, "{} bytes", bomb.len());
        let start = cpu_ticks(pid);
        let r = client
            .post(server.upload_url(serial, ""))
            .header("content-type", "text/csv")
            .header("content-encoding", "gzip")
            .body(bomb.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 413);
        let problem: serde_json::Value = r.json().await.unwrap();
        let detail = problem["detail"].as_str().unwrap();
        assert!(
            detail.contains(&format!("gzip body of {} bytes", bomb.len()))
                && detail.contains("more than 8388608 bytes"),
            "{detail}"
        );
        cpu.push(cpu_ticks(pid) - start);
    }
    // 256 MiB and 1 GiB of rows: had the server inflated them, the second would have cost four
    // times the CPU of the first. Cut at the limit, both cost the same 8 MiB; twice the first
    // plus 50 ticks (0.5 s) leaves room for the noise of a loaded machine.
    assert!(cpu[1] <= 2 * cpu[0] + 50, "CPU ticks per bomb: {cpu:?}");
}

/// A 64 MB session (the paper's device, 61 rates x 3 axes, 5,200 samples a step).
fn session_64mb() -> Vec<u8> {
    let body = crate::support::session_csv_with(7, 5_200);
    assert!(
        (60_000_000..67_108_864).contains(&body.len()),
        "{} bytes",
        body.len()
    );
    body
}

/// The bound of docs/operations.md, "Uploads in flight and fit deadline".
const RSS_BOUND_MIB: u64 = 512;

#[tokio::test]
async fn eight_64mb_uploads_at_once_stay_under_the_rss_bound() {
    let server = Served::start(&[
        "--fit-deadline",
        "10m",
        "--inflight-wait",
        "10m",
        "--fit-workers",
        "2",
    ]);
    let pid = server.pid();
    let body = bytes::Bytes::from(session_64mb());
    // Uploads past the budget wait with their bodies unread, longer than reqwest's default TCP
    // user timeout (30 s) on this slow debug build.
    let client = crate::support::client_builder_with(&server.token)
        .tcp_user_timeout(None)
        .build()
        .unwrap();
    let uploads = (0..8).map(|n| {
        let request = client
            .post(server.upload_url(&format!("BIG-{n}"), ""))
            .header("content-type", "text/csv")
            .body(body.clone());
        async move { request.send().await.unwrap().status() }
    });
    let statuses = tokio::time::timeout(
        Duration::from_secs(1200),
        futures_join_all(uploads.collect()),
    )
    .await
    .expect("the uploads finish");
    assert!(statuses.iter().all(|s| *s == 201), "{statuses:?}");
    let peak_mib = status_kib(pid, "VmHWM") / 1024;
    assert!(
        peak_mib < RSS_BOUND_MIB,
        "peak RSS {peak_mib} MiB, bound {RSS_BOUND_MIB} MiB"
    );
    println!("peak RSS of eight 64 MB uploads at once: {peak_mib} MiB");
}

/// Runs the futures at once (tokio has no join_all; each is spawned).
async fn futures_join_all<F, T>(futures: Vec<F>) -> Vec<T>
where
    F: std::future::Future<Output = T> + Send + 'static,
    T: Send + 'static,
{
    let handles: Vec<_> = futures.into_iter().map(tokio::spawn).collect();
    let mut out = Vec::new();
    for h in handles {
        out.push(h.await.unwrap());
    }
    out
}

#[tokio::test]
async fn past_the_inflight_budget_an_upload_gets_503_with_retry_after() {
    let server = Served::start(&["--inflight-bytes", "1048576", "--inflight-wait", "200ms"]);
    // A body of 900 KB, announced with `Expect: 100-continue`: the server invites it once it
    // has reserved its bytes, and they stay reserved while it arrives.
    let mut first = TcpStream::connect(&server.addr).await.unwrap();
    let head = server.head("BUDGET-1", "", 900_000);
    let head = head.replace("\r\n\r\n", "\r\nExpect: 100-continue\r\n\r\n");
    first.write_all(head.as_bytes()).await.unwrap();
    let mut continued = vec![0u8; 64];
    let n = tokio::time::timeout(HANG, first.read(&mut continued))
        .await
        .expect("100 Continue")
        .unwrap();
    assert!(
        continued[..n].starts_with(b"HTTP/1.1 100"),
        "{:?}",
        String::from_utf8_lossy(&continued[..n])
    );
    first.write_all(&[b'x'; 1000]).await.unwrap();
    let second = server.send_upload("BUDGET-2", "", &[b'y'; 500_000]).await;
    let (status, head, text) = response_of(second).await;
    assert_eq!(status, 503, "{head}\n{text}");
    assert!(head.contains("retry-after: 1"), "{head}");
    assert!(text.contains("--inflight-bytes"), "{text}");
    drop(first);
}

#[tokio::test]
async fn a_trickling_or_stalled_body_is_cut_off_with_408() {
    let server = Served::start(&[
        "--body-idle-timeout",
        "1s",
        "--body-min-rate",
        "100",
        "--body-rate-grace",
        "1s",
    ]);
    // Five bytes a second, under the minimum of 100 once the first second has passed.
    let mut trickle = TcpStream::connect(&server.addr).await.unwrap();
    trickle
        .write_all(server.head("SLOW-BODY", "", 10_000).as_bytes())
        .await
        .unwrap();
    let start = Instant::now();
    let mut answer = Vec::new();
    loop {
        assert!(start.elapsed() < HANG, "the trickle was never cut off");
        if trickle.write_all(b"x").await.is_err() {
            break;
        }
        let mut buf = [0u8; 4096];
        match tokio::time::timeout(Duration::from_millis(200), trickle.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => break,
            Ok(Ok(n)) => answer.extend_from_slice(&buf[..n]),
            Err(_) => continue,
        }
        if answer.windows(4).any(|w| w == b"\r\n\r\n") {
            break;
        }
    }
    let (status, head, text) = split_response(&answer);
    assert_eq!(status, 408, "{head}\n{text}");
    assert!(head.contains("connection: close"), "{head}");
    assert!(text.contains("too slowly"), "{text}");

    // Half a body, then nothing: cut after the idle timeout.
    let mut stalled = TcpStream::connect(&server.addr).await.unwrap();
    stalled
        .write_all(server.head("STALLED", "", 10_000).as_bytes())
        .await
        .unwrap();
    stalled.write_all(&[b'x'; 5_000]).await.unwrap();
    let mut answer = vec![0u8; 4096];
    let n = tokio::time::timeout(HANG, stalled.read(&mut answer))
        .await
        .expect("an answer to a stalled body")
        .unwrap();
    let (status, head, text) = split_response(&answer[..n]);
    assert_eq!(status, 408, "{head}\n{text}");
    assert!(text.contains("stalled"), "{text}");
}
