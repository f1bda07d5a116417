//! Memory does not grow with the number of rows: a million-row session, generated on the fly
//! so the input itself takes no memory, is read with a peak RSS far below 64 MiB.
//!
//! One test in its own binary, as the peak RSS is per process.

use gyrocal::ingest::{IngestOptions, read_csv, read_json};
use std::io::{self, Read};

const ROWS: u64 = 1_000_000;

/// Produces a session a few rows at a time.
struct Generated {
    rows: u64,
    next: u64,
    json: bool,
    pending: Vec<u8>,
    pos: usize,
}

impl Generated {
    fn new(rows: u64, json: bool) -> Self {
        let head: &[u8] = if json {
            b"{\"steps\": ["
        } else {
            b"axis,rate_dps,gx,gy,gz,t_s,temp_c\n"
        };
        Generated {
            rows,
            next: 0,
            json,
            pending: head.to_vec(),
            pos: 0,
        }
    }

    fn refill(&mut self) {
        use std::io::Write;
        self.pending.clear();
        self.pos = 0;
        let per_step = self.rows / 9;
        let end = (self.next + 1000).min(self.rows);
        for i in self.next..end {
            let step = (i / per_step).min(8);
            let axis = ["x", "y", "z"][(step / 3) as usize];
            let rate = -100.0 + 100.0 * (step % 3) as f64;
            let noise = ((i * 7919) % 1000) as f64 * 1e-5;
            if self.json {
                let start_of_step = i % per_step == 0 && step * per_step == i;
                if start_of_step {
                    if i > 0 {
                        self.pending.extend_from_slice(b"]},\n");
                    }
                    let _ = write!(
                        self.pending,
                        "{{\"axis\": \"{axis}\", \"rate_dps\": {rate}, \"samples\": ["
                    );
                } else {
                    self.pending.push(b',');
                }
                let _ = write!(
                    self.pending,
                    "[{:.5},{noise:.5},{:.5}]",
                    rate + noise,
                    -noise
                );
            } else {
                let _ = writeln!(
                    self.pending,
                    "{axis},{rate},{:.5},{noise:.5},{:.5},{:.2},24.5",
                    rate + noise,
                    -noise,
                    i as f64 * 0.01
                );
            }
        }
        self.next = end;
        if self.next == self.rows && self.json {
            self.pending.extend_from_slice(b"]}]}\n");
        }
    }
}

impl Read for Generated {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.pos == self.pending.len() {
            if self.next == self.rows {
                return Ok(0);
            }
            self.refill();
        }
        let n = buf.len().min(self.pending.len() - self.pos);
        buf[..n].copy_from_slice(&self.pending[self.pos..self.pos + n]);
        self.pos += n;
        Ok(n)
    }
}

/// Peak resident set size of this process so far, in KiB.
fn peak_rss_kib() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").expect("Linux /proc");
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmHWM in /proc/self/status")
}

#[test]
fn a_million_rows_in_bounded_memory() {
    let before = peak_rss_kib();
    let options = IngestOptions::default();
    let csv = read_csv(Generated::new(ROWS, false), &options).unwrap();
    assert_eq!(csv.rows, ROWS);
    assert_eq!(csv.steps.len(), 9);
    let json = read_json(Generated::new(ROWS, true), &options).unwrap();
    assert_eq!(json.rows, ROWS);
    assert_eq!(json.steps.len(), 9);
    let after = peak_rss_kib();
    eprintln!("peak RSS: {before} KiB before, {after} KiB after reading 2 x {ROWS} rows");
    // The readers' buffers are a few hundred KiB; the rest is the test binary itself.
    assert!(after < 16 * 1024, "peak RSS {after} KiB");
    assert!(after - before < 2 * 1024, "grew by {} KiB", after - before);
}
