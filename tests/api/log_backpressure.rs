//! A log reader that stops reading never stalls the server: log lines go through a bounded
//! non-blocking queue (`observability::init_logging`), so a full stdout pipe costs dropped lines,
//! not requests.

use crate::support::{BIN, HANG, database_in};
use std::io::BufRead;
use std::time::Duration;

/// Requests to send while nobody reads the server's stdout. Each logs a `response` line of
/// about 300 bytes, so these write ~1.2 MB, some 18 times a Linux pipe's 64 KiB buffer: with a
/// blocking writer the serving thread stops at its first write to the full pipe.
const REQUESTS: usize = 4_000;

#[tokio::test]
async fn requests_are_served_while_nobody_reads_the_log() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = std::process::Command::new(BIN)
        .args(["serve", "--listen", "127.0.0.1:0", "--log-format", "json"])
        .args(["--database", &database_in(dir.path())])
        .args(["--http-threads", "1"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::inherit())
        .spawn()
        .expect("gyrocal serve starts");
    // Read up to the "serving" line, then hold the pipe open and read no more.
    let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    let _server = KillOnDrop(child);
    let addr = loop {
        let mut line = String::new();
        assert!(
            stdout.read_line(&mut line).unwrap() > 0,
            "the log ended early"
        );
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line)
            && v["message"] == "gyrocal serving"
        {
            break v["addr"].as_str().unwrap().to_string();
        }
    };
    let client = reqwest::Client::builder()
        // Far above a served /healthz (well under a millisecond); a stalled server never
        // answers at all, which this bound turns into a failure instead of a hang.
        .timeout(Duration::from_secs(20))
        .build()
        .unwrap();
    let url = format!("http://{addr}/healthz");
    let all = async {
        for n in 0..REQUESTS {
            let r = client.get(&url).send().await;
            let r = r.unwrap_or_else(|e| panic!("request {n} with the log unread: {e}"));
            assert_eq!(r.status(), 200, "request {n}");
        }
    };
    tokio::time::timeout(HANG, all)
        .await
        .expect("the requests finish while the log is unread");
    drop(stdout);
}

/// Kills and reaps the server however the test ends.
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
