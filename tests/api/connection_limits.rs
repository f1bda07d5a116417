//! Connection timeouts and limits of the real binary (docs/operations.md, "Connections and
//! timeouts"): silent, half-sent and idle connections are closed after their timeouts; a flood
//! of idle connections past the open-file limit does not keep `/healthz` waiting; past the
//! connection limit a new connection takes an idle one's place or is refused at once; heads over
//! the limits get problem documents. Raw TCP, where a client library would hide the socket.
#![cfg(unix)]

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

const BIN: &str = env!("CARGO_BIN_EXE_gyrocal");

/// Outer bound on anything that should happen: only catches a hang.
const HANG: Duration = Duration::from_secs(30);

/// The server rounds the instants its timeouts start from down to a millisecond.
const CLOCK_GRAIN: Duration = Duration::from_millis(5);

/// A `gyrocal serve` child process on a free port; dropped, it is killed and reaped.
struct Gyrocal {
    child: Child,
    addr: SocketAddr,
    log: Arc<Mutex<Vec<String>>>,
    _dir: tempfile::TempDir,
}

impl Gyrocal {
    fn start(args: &[&str]) -> Self {
        Self::start_in(tempfile::TempDir::new().unwrap(), args, None)
    }

    /// Starts the server on the database in `dir`, with its open-file limit (soft and hard) set
    /// to `nofile` if given.
    fn start_in(dir: tempfile::TempDir, args: &[&str], nofile: Option<u64>) -> Self {
        let mut command = Command::new(BIN);
        command
            .args(["serve", "--listen", "127.0.0.1:0", "--log-format", "json"])
            .args(["--database", &database(&dir)])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        if let Some(n) = nofile {
            // SAFETY: between fork and exec only setrlimit runs, which is async-signal-safe.
            unsafe {
                command.pre_exec(move || {
                    let limit = libc::rlimit {
                        rlim_cur: n,
                        rlim_max: n,
                    };
                    if libc::setrlimit(libc::RLIMIT_NOFILE, &limit) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    Ok(())
                });
            }
        }
        let mut child = command.spawn().expect("gyrocal serve starts");
        let stdout = child.stdout.take().unwrap();
        let log = Arc::new(Mutex::new(Vec::new()));
        let (tx, rx) = std::sync::mpsc::channel::<String>();
        let lines = log.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line)
                    && let Some(addr) = v["addr"].as_str()
                {
                    let _ = tx.send(addr.to_string());
                }
                lines.lock().unwrap().push(line);
            }
        });
        let addr = rx
            .recv_timeout(HANG)
            .expect("the server logs its address")
            .parse()
            .unwrap();
        Gyrocal {
            child,
            addr,
            log,
            _dir: dir,
        }
    }

    async fn connect(&self) -> TcpStream {
        tokio::time::timeout(HANG, TcpStream::connect(self.addr))
            .await
            .expect("connects")
            .expect("connects")
    }

    /// Sends `request` on a new connection and reads until the server closes it.
    async fn exchange(&self, request: &[u8]) -> Answer {
        let mut stream = self.connect().await;
        stream.write_all(request).await.unwrap();
        let (bytes, _) = until_closed(&mut stream).await;
        Answer::parse(&bytes)
    }

    async fn healthz(&self) -> Answer {
        self.exchange(b"GET /healthz HTTP/1.1\r\nhost: gyrocal\r\nconnection: close\r\n\r\n")
            .await
    }

    /// A metric's value in `/metrics` (`name` with its labels as rendered), 0 if absent.
    async fn metric(&self, name: &str) -> f64 {
        let answer = self
            .exchange(b"GET /metrics HTTP/1.1\r\nhost: gyrocal\r\nconnection: close\r\n\r\n")
            .await;
        assert_eq!(answer.status, 200, "{}", answer.body);
        answer
            .body
            .lines()
            .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
            .unwrap_or(0.0)
    }

    fn logged(&self, message: &str) -> bool {
        self.log.lock().unwrap().iter().any(|l| l.contains(message))
    }
}

impl Drop for Gyrocal {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn database(dir: &tempfile::TempDir) -> String {
    format!("sqlite://{}", dir.path().join("gyrocal.db").display())
}

/// An HTTP/1.1 response read whole.
#[derive(Debug)]
struct Answer {
    status: u16,
    head: String,
    body: String,
}

impl Answer {
    fn parse(bytes: &[u8]) -> Answer {
        let text = String::from_utf8_lossy(bytes).into_owned();
        let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
        let status = head
            .strip_prefix("HTTP/1.1 ")
            .and_then(|s| s.get(..3))
            .and_then(|s| s.parse().ok())
            .unwrap_or(0);
        Answer {
            status,
            head: head.to_ascii_lowercase(),
            body: body.to_string(),
        }
    }

    /// The problem document of this answer, checked to be one with `status`.
    fn problem(&self, status: u16) -> serde_json::Value {
        assert_eq!(self.status, status, "{self:?}");
        assert!(
            self.head.contains("content-type: application/problem+json"),
            "{self:?}"
        );
        let problem: serde_json::Value = serde_json::from_str(&self.body).expect("a JSON body");
        assert_eq!(problem["status"], status, "{problem}");
        for field in ["type", "title", "detail"] {
            assert!(problem[field].is_string(), "{field} in {problem}");
        }
        problem
    }
}

/// Reads until the server closes the connection (end of stream, or a reset), within [`HANG`]:
/// what it sent, and how long the close took.
async fn until_closed(stream: &mut TcpStream) -> (Vec<u8>, Duration) {
    let started = Instant::now();
    let mut out = Vec::new();
    let mut buf = [0u8; 16 * 1024];
    loop {
        match tokio::time::timeout(HANG, stream.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return (out, started.elapsed()),
            Ok(Ok(n)) => out.extend_from_slice(&buf[..n]),
            Err(_) => panic!(
                "the connection is still open after {HANG:?}: {}",
                String::from_utf8_lossy(&out)
            ),
        }
    }
}

/// Reads one response with a `content-length` from a connection kept open.
async fn read_response(stream: &mut TcpStream) -> Answer {
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        let n = tokio::time::timeout(HANG, stream.read(&mut buf))
            .await
            .expect("a response")
            .unwrap();
        assert!(n > 0, "closed before the response: {out:?}");
        out.extend_from_slice(&buf[..n]);
        let answer = Answer::parse(&out);
        let length = answer
            .head
            .lines()
            .find_map(|l| l.strip_prefix("content-length: ")?.parse::<usize>().ok());
        if let Some(length) = length
            && answer.body.len() >= length
        {
            return answer;
        }
    }
}

#[tokio::test]
async fn silent_half_sent_and_idle_connections_are_closed_after_their_timeouts() {
    let header_timeout = Duration::from_secs(1);
    let idle_timeout = Duration::from_secs(3);
    let server = Gyrocal::start(&["--header-timeout", "1", "--idle-timeout", "3"]);

    // Connected, never sends: idle, as a pooled connection not yet used is, so closed after
    // the idle timeout, counted from its accept, not after the head timeout, with nothing said.
    // (Every duration here is measured from before the event the server's clock starts from,
    // so it cannot be shorter than the timeout.)
    let started = Instant::now();
    let mut silent = server.connect().await;
    let (said, _) = until_closed(&mut silent).await;
    let took = started.elapsed();
    assert!(said.is_empty(), "{said:?}");
    assert!(took + CLOCK_GRAIN >= idle_timeout, "closed after {took:?}");

    // A head sent a byte every 100 ms (slowloris): new bytes do not restart the head's clock.
    let started = Instant::now();
    let mut slow = server.connect().await;
    let head =
        b"GET /healthz HTTP/1.1\r\nhost: gyrocal\r\nx-slow: aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa";
    let mut sent = 0;
    let mut buf = [0u8; 1024];
    let closed = loop {
        if sent < head.len() && slow.write_all(&head[sent..=sent]).await.is_err() {
            break started.elapsed();
        }
        sent += 1;
        match tokio::time::timeout(Duration::from_millis(100), slow.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => break started.elapsed(),
            Ok(Ok(n)) => panic!("answered a head never finished: {:?}", &buf[..n]),
            Err(_) if started.elapsed() > HANG => panic!("the slow head is still open"),
            Err(_) => {}
        }
    };
    assert!(sent > 1, "closed before the head was sent");
    assert!(
        closed + CLOCK_GRAIN >= header_timeout,
        "closed after {closed:?}"
    );

    // Kept alive after a response: the idle timeout (longer than the head timeout) applies.
    let mut kept = server.connect().await;
    let started = Instant::now();
    kept.write_all(b"GET /healthz HTTP/1.1\r\nhost: gyrocal\r\n\r\n")
        .await
        .unwrap();
    let answer = read_response(&mut kept).await;
    assert_eq!(answer.status, 200, "{answer:?}");
    let (said, _) = until_closed(&mut kept).await;
    let took = started.elapsed();
    assert!(said.is_empty(), "{said:?}");
    assert!(
        took + CLOCK_GRAIN >= idle_timeout,
        "idle closed after {took:?}"
    );

    assert!(
        server
            .metric("gyrocal_http_connections_closed_total{reason=\"head_timeout\"}")
            .await
            >= 1.0
    );
    assert!(
        server
            .metric("gyrocal_http_connections_closed_total{reason=\"idle_timeout\"}")
            .await
            >= 2.0
    );
}

/// The attack's case with the numbers of the issue: idle sockets past the server's open-file
/// limit (4096 here, set on the child), with the idle timeout out of the way (10 minutes) so
/// that all of them are still there. Before, `accept` failed for want of descriptors and the
/// probes were never answered; now each probe takes the place of the longest-idle connection.
#[tokio::test]
async fn five_thousand_idle_connections_do_not_keep_healthz_waiting() {
    const IDLE: usize = 5000;
    const NOFILE: u64 = 4096;
    raise_own_nofile(IDLE as u64 + 1000);
    let server = Gyrocal::start_in(
        tempfile::TempDir::new().unwrap(),
        &["--idle-timeout", "600"],
        Some(NOFILE),
    );
    assert!(
        server.logged("the connection limit is lowered"),
        "the default limit (10000) is lowered under the open-file limit"
    );
    let mut idle = Vec::with_capacity(IDLE);
    for _ in 0..IDLE {
        idle.push(server.connect().await);
    }
    // Wait until the server has taken every one of them off its listening sockets.
    let deadline = Instant::now() + Duration::from_secs(120);
    while server
        .metric("gyrocal_http_connections_accepted_total")
        .await
        < IDLE as f64
    {
        assert!(
            Instant::now() < deadline,
            "the idle connections were not all accepted"
        );
    }
    // Every scrape past the limit evicts an idle connection, which stays counted until its task,
    // maybe on the other serving thread, has closed it: right after the polls above a victim
    // may still be closing (3842 of 3840 seen once under CI's load). Once those have closed, the
    // count holds at the limit plus the scrape that reads it.
    let limit = (NOFILE - 256) as f64;
    let settle = Instant::now() + Duration::from_secs(5);
    let open = loop {
        let open = server.metric("gyrocal_http_connections_open").await;
        if open <= limit + 1.0 || Instant::now() >= settle {
            break open;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert!(
        open <= limit + 1.0,
        "{open} connections open, over the limit {limit} for 5 s"
    );
    assert!(
        open >= limit - 10.0,
        "{open} open: the idle ones are not being held"
    );

    // Each probe: a new connection, the request, the whole answer. The median of nine: one
    // probe costs the server well under a millisecond (an eviction scans the ~2000 connections
    // of its thread: microseconds), so even on a loaded 2-core machine, where a build can
    // delay a process by some tens of milliseconds now and then, most probes are far under
    // 100 ms; before, none was answered at all.
    let mut took = Vec::new();
    for _ in 0..9 {
        let started = Instant::now();
        let answer = server.healthz().await;
        took.push(started.elapsed());
        assert_eq!(answer.status, 200, "{answer:?}");
    }
    took.sort();
    assert!(took[4] < Duration::from_millis(100), "probes took {took:?}");
    assert!(
        server
            .metric("gyrocal_http_connections_closed_total{reason=\"evicted\"}")
            .await
            >= 9.0
    );
    drop(idle);
}

fn raise_own_nofile(wanted: u64) {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit and setrlimit read or write the struct they are given.
    unsafe {
        assert_eq!(libc::getrlimit(libc::RLIMIT_NOFILE, &mut limit), 0);
        if limit.rlim_cur < wanted {
            assert!(
                limit.rlim_max >= wanted,
                "this test needs an open-file limit of {wanted} (ulimit -Hn is {})",
                limit.rlim_max
            );
            limit.rlim_cur = wanted;
            assert_eq!(libc::setrlimit(libc::RLIMIT_NOFILE, &limit), 0);
        }
    }
}

#[tokio::test]
async fn at_the_limit_a_new_connection_takes_the_place_of_the_longest_idle_one() {
    let server = Gyrocal::start(&["--max-connections", "3"]);
    // Three kept-alive connections, idle since their answers, one after the other.
    let mut kept = Vec::new();
    for _ in 0..3 {
        let mut stream = server.connect().await;
        stream
            .write_all(b"GET /healthz HTTP/1.1\r\nhost: gyrocal\r\n\r\n")
            .await
            .unwrap();
        assert_eq!(read_response(&mut stream).await.status, 200);
        kept.push(stream);
        // Apart by more than the server's millisecond clock, so "longest idle" is one of them.
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // A fourth is answered: the first kept-alive connection made room.
    assert_eq!(server.healthz().await.status, 200);
    let (said, _) = until_closed(&mut kept[0]).await;
    assert!(said.is_empty(), "{said:?}");
    // The others are still served.
    for stream in &mut kept[1..] {
        stream
            .write_all(b"GET /healthz HTTP/1.1\r\nhost: gyrocal\r\n\r\n")
            .await
            .unwrap();
        assert_eq!(read_response(stream).await.status, 200);
    }
}

#[tokio::test]
async fn past_the_limit_with_every_connection_busy_a_new_one_is_refused_and_the_server_recovers() {
    let dir = tempfile::TempDir::new().unwrap();
    let token = station_token(&database(&dir));
    let server = Gyrocal::start_in(dir, &["--max-connections", "4"], None);
    // Four uploads in their handlers: `Expect: 100-continue` makes the server say `100 Continue`
    // when the handler starts reading the body, which is then never sent.
    let mut busy = Vec::new();
    for i in 0..4 {
        let mut stream = server.connect().await;
        let head = format!(
            "POST /api/v1/devices/LIMIT-{i}/sessions HTTP/1.1\r\nhost: gyrocal\r\n\
             content-type: text/csv\r\nauthorization: Bearer {token}\r\n\
             content-length: 100000\r\nexpect: 100-continue\r\n\r\n"
        );
        stream.write_all(head.as_bytes()).await.unwrap();
        let mut interim = [0u8; 25];
        tokio::time::timeout(HANG, stream.read_exact(&mut interim))
            .await
            .expect("100 Continue")
            .unwrap();
        assert!(interim.starts_with(b"HTTP/1.1 100 Continue"), "upload {i}");
        busy.push(stream);
    }
    // A fifth connection is closed at once, unanswered: none of the four may be closed for it.
    let mut refused = server.connect().await;
    refused
        .write_all(b"GET /healthz HTTP/1.1\r\nhost: gyrocal\r\nconnection: close\r\n\r\n")
        .await
        .ok();
    let (said, _) = until_closed(&mut refused).await;
    assert!(
        said.is_empty(),
        "a refused connection was answered: {said:?}"
    );
    // The uploads go away (their clients close): the server is healthy again.
    drop(busy);
    let deadline = Instant::now() + HANG;
    loop {
        let answer = server.healthz().await;
        if answer.status == 200 {
            break;
        }
        assert!(Instant::now() < deadline, "never healthy again: {answer:?}");
    }
    assert!(
        server
            .metric("gyrocal_http_connections_refused_total")
            .await
            >= 1.0
    );
}

fn station_token(database: &str) -> String {
    let out = Command::new(BIN)
        .args(["token", "create", "--role", "station", "--name", "limits"])
        .args(["--database", database])
        .output()
        .expect("gyrocal token create runs");
    assert!(out.status.success(), "{out:?}");
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .last()
        .unwrap()
        .to_string()
}

#[tokio::test]
async fn heads_over_the_limits_are_answered_with_problem_documents() {
    let server = Gyrocal::start(&["--max-header-bytes", "16384", "--max-headers", "20"]);

    // A request target over 8 KiB: 414 from the application, naming both lengths.
    let target = format!("/api/v1/devices/{}", "A".repeat(9000));
    let answer = server
        .exchange(format!("GET {target} HTTP/1.1\r\nhost: gyrocal\r\n\r\n").as_bytes())
        .await;
    let problem = answer.problem(414);
    assert_eq!(problem["type"], "urn:gyrocal:problem:uri-too-long");
    let detail = problem["detail"].as_str().unwrap();
    assert!(
        detail.contains("9016 bytes") && detail.contains("8192"),
        "{detail}"
    );

    // A head over the configured 16 KiB: 431 naming the limit.
    let big = format!(
        "GET /healthz HTTP/1.1\r\nhost: gyrocal\r\nx-big: {}\r\n\r\n",
        "b".repeat(20_000)
    );
    let problem = server.exchange(big.as_bytes()).await.problem(431);
    assert_eq!(
        problem["type"],
        "urn:gyrocal:problem:header-fields-too-large"
    );
    assert!(
        problem["detail"].as_str().unwrap().contains("16384 bytes"),
        "{problem}"
    );

    // A half-sent head that passes the size limit is answered as soon as it does, not held.
    let mut half = server.connect().await;
    half.write_all(big.as_bytes().split_at(17_000).0)
        .await
        .unwrap();
    let (said, _) = until_closed(&mut half).await;
    Answer::parse(&said).problem(431);

    // More header fields than the configured 20: 431 naming the count.
    let fields: String = (0..30).map(|i| format!("x-field-{i}: {i}\r\n")).collect();
    let many = format!("GET /healthz HTTP/1.1\r\nhost: gyrocal\r\n{fields}\r\n");
    let problem = server.exchange(many.as_bytes()).await.problem(431);
    assert!(
        problem["detail"]
            .as_str()
            .unwrap()
            .contains("header fields than the limit of 20"),
        "{problem}"
    );

    // A malformed head (a space in a field name): 400, a problem document too.
    let problem = server
        .exchange(b"GET /healthz HTTP/1.1\r\nhost: gyrocal\r\nbad name: x\r\n\r\n")
        .await
        .problem(400);
    assert_eq!(problem["type"], "urn:gyrocal:problem:bad-request");

    // On a kept-alive connection, after a response, and pipelined behind a request: still
    // problem documents (the server tells hyper's own answer from the responses it writes).
    let mut kept = server.connect().await;
    kept.write_all(b"GET /healthz HTTP/1.1\r\nhost: gyrocal\r\n\r\n")
        .await
        .unwrap();
    assert_eq!(read_response(&mut kept).await.status, 200);
    kept.write_all(big.as_bytes()).await.unwrap();
    let (said, _) = until_closed(&mut kept).await;
    Answer::parse(&said).problem(431);
    let pipelined = server
        .exchange(
            b"GET /healthz HTTP/1.1\r\nhost: gyrocal\r\n\r\n\
              GET /healthz HTTP/1.1\r\nbad name: x\r\n\r\n",
        )
        .await;
    assert_eq!(pipelined.status, 200, "{pipelined:?}");
    let second = pipelined
        .body
        .find("HTTP/1.1 400")
        .map(|at| &pipelined.body[at..]);
    Answer::parse(second.expect("a second answer").as_bytes()).problem(400);

    // After a refused upload whose body the server reads to its end in the background: the
    // body's bytes are not taken for the next head, whose refusal is a problem document too.
    let mut refused = server.connect().await;
    let mut upload = b"POST /api/v1/devices/HEAD-1/sessions HTTP/1.1\r\nhost: gyrocal\r\n\
        content-type: text/csv\r\ncontent-length: 300000\r\n\r\n"
        .to_vec();
    upload.extend_from_slice(&[b'a'; 300_000]);
    refused.write_all(&upload).await.unwrap();
    assert_eq!(read_response(&mut refused).await.status, 401);
    refused
        .write_all(b"GET /healthz HTTP/1.1\r\nbad name: x\r\n\r\n")
        .await
        .unwrap();
    let (said, _) = until_closed(&mut refused).await;
    Answer::parse(&said).problem(400);

    // Under the limits, served as before.
    assert_eq!(server.healthz().await.status, 200);
}
