//! How often this machine takes the CPU away from a running thread, and for how long.
//!
//! A thread spins on the monotonic clock for DURATION_S seconds (default 10) and counts the gaps
//! between two consecutive readings longer than 1, 5 and 20 ms. On an idle machine a gap is time
//! the thread was not running: preempted by another process or, on a virtual machine, by the
//! host. Every request in flight on that core waits at least that long, so these gaps bound the
//! latency percentiles any server can reach here (BENCHMARKS.md, "Server").
//!
//! `cargo run --release --example cpu_gaps -- [DURATION_S]`

use std::time::{Duration, Instant};

fn main() {
    let seconds: f64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(10.0);
    let duration = Duration::from_secs_f64(seconds);
    let thresholds = [1u64, 5, 20].map(Duration::from_millis);
    let mut counts = [0u64; 3];
    let mut stalled = Duration::ZERO;
    let mut longest = Duration::ZERO;
    let start = Instant::now();
    let mut last = start;
    loop {
        let now = Instant::now();
        let gap = now - last;
        last = now;
        for (count, threshold) in counts.iter_mut().zip(thresholds) {
            if gap > threshold {
                *count += 1;
            }
        }
        if gap > thresholds[1] {
            stalled += gap;
        }
        longest = longest.max(gap);
        if now - start > duration {
            break;
        }
    }
    println!(
        "{seconds:.0} s: gaps > 1 ms: {}, > 5 ms: {}, > 20 ms: {}; longest {:.1} ms; \
         time in gaps > 5 ms: {:.2}%",
        counts[0],
        counts[1],
        counts[2],
        longest.as_secs_f64() * 1e3,
        100.0 * stalled.as_secs_f64() / seconds
    );
}
