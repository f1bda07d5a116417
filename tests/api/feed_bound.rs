//! The change feed's bound (issue 18), against real `gyrocal serve` processes on one throwaway
//! PostgreSQL: a replica whose listening connection hangs (its backend SIGSTOPped, as a silent
//! network drop looks) or is cut (`pg_terminate_backend`) serves no stale set later than the
//! feed's bound after a change made through another replica, goes on answering meanwhile (from
//! the database), and listens again on a fresh connection without waiting for the old one.
//! Without GYROCAL_TEST_POSTGRES every test says so and passes.

use crate::replicas::{Pair, feed_listening, fetch, pair, upload};
use crate::support::{HANG, Served};
use gyrocal::store::changes::{BOUND, LISTENER_APPLICATION};
use std::time::{Duration, Instant};

/// The backends of `server`'s listening connections (one, unless one was given up and is not
/// gone yet).
async fn listeners(db: &sqlx::PgPool, server: &Served) -> Vec<i32> {
    sqlx::query_scalar(
        "SELECT pid FROM pg_stat_activity WHERE application_name = $1 ORDER BY backend_start",
    )
    .bind(format!("{LISTENER_APPLICATION} {}", server.child.id()))
    .fetch_all(db)
    .await
    .expect("pg_stat_activity")
}

/// How many times `server` has logged that its feed listens.
fn times_listening(server: &Served) -> usize {
    server.logs().iter().filter(|v| feed_listening(v)).count()
}

/// From `server`'s own log: how long after its `loss`-th loss of the feed (0 first) it logged
/// listening again (its `loss + 2`-th "listening": the first is at start).
fn relistened(server: &Served, loss: usize) -> Duration {
    let logs = server.logs();
    let at = |v: &serde_json::Value| {
        v["timestamp"]
            .as_str()
            .and_then(|t| t.parse::<jiff::Timestamp>().ok())
            .expect("a timestamp")
    };
    let lost = logs
        .iter()
        .filter(|v| {
            v["message"]
                .as_str()
                .is_some_and(|m| m.starts_with("change feed lost"))
        })
        .nth(loss)
        .expect("the loss logged");
    let listening = logs
        .iter()
        .filter(|v| feed_listening(v))
        .nth(loss + 1)
        .expect("listening again logged");
    let took = at(listening).duration_since(at(lost));
    Duration::try_from(took).expect("listening after the loss")
}

/// Polls until `done`, up to [`HANG`] (the outer bound of a wait on a child's event).
async fn eventually(what: &str, mut done: impl AsyncFnMut() -> bool) -> Duration {
    let started = Instant::now();
    while !done().await {
        assert!(started.elapsed() < HANG, "not within {HANG:?}: {what}");
        // Paces the polling only.
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    started.elapsed()
}

fn signal(pid: i32, signal: libc::c_int) {
    // SAFETY: kill(2) with a PostgreSQL backend's pid and a valid signal number; the tests run
    // as the cluster's owner or as root (scripts/with-postgres.sh).
    let done = unsafe { libc::kill(pid, signal) };
    assert_eq!(
        done,
        0,
        "kill({pid}, {signal}): {}",
        std::io::Error::last_os_error()
    );
}

/// SIGCONTs a stopped backend when dropped: on every path out of the test, a failing assert
/// included, so the cluster is never left with a stopped process.
struct Resume(i32);

impl Drop for Resume {
    fn drop(&mut self) {
        // SAFETY: as in `signal`.
        unsafe { libc::kill(self.0, libc::SIGCONT) };
    }
}

/// Fetches `serial` from `server` back to back until `until`, each fetch with the ETag of
/// version `old`: (when it began, relative to `since`; whether it was answered the old set),
/// and every answer is 200 or 304.
async fn fetches_until(
    client: &reqwest::Client,
    server: &Served,
    serial: &str,
    old_etag: &str,
    new: i64,
    since: Instant,
    until: Instant,
) -> Vec<(Duration, bool)> {
    let mut seen = Vec::new();
    while Instant::now() < until {
        let began = Instant::now();
        let (status, _, version) = fetch(client, server, serial, Some(old_etag)).await;
        let stale = match status {
            304 => true,
            200 => {
                assert_eq!(
                    version,
                    Some(new),
                    "a fetch answered a version never active"
                );
                false
            }
            other => panic!("fetch answered {other}"),
        };
        seen.push((began.duration_since(since), stale));
        // Paces the fetches so they do not take both cores from the servers.
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    seen
}

/// The stale window: the latest start of a fetch answered the old set, relative to the 201.
fn latest_stale(seen: &[(Duration, bool)]) -> Option<Duration> {
    seen.iter()
        .filter(|(_, stale)| *stale)
        .map(|(at, _)| *at)
        .max()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_whose_listening_backend_is_stopped_serves_nothing_stale_past_the_bound() {
    let Some(Pair {
        dir: _dir,
        database,
        station,
        admin,
        a,
        b,
    }) = pair().await
    else {
        return;
    };
    let db = sqlx::PgPool::connect(&database).await.unwrap();
    assert_eq!(upload(&station, &a, "HUNG-1", 1).await, 1);
    let (status, etag1, version) = fetch(&admin, &b, "HUNG-1", None).await;
    assert_eq!((status, version), (200, Some(1)));
    assert_eq!(
        fetch(&admin, &b, "HUNG-1", Some(&etag1)).await.0,
        304,
        "cached"
    );

    let hung = listeners(&db, &b).await;
    assert_eq!(hung.len(), 1, "B listens on one connection: {hung:?}");
    let hung = hung[0];
    signal(hung, libc::SIGSTOP);
    let resume = Resume(hung);

    // A change through A, which B's stopped backend never hands on.
    assert_eq!(upload(&station, &a, "HUNG-1", 2).await, 2);
    let acknowledged = Instant::now();
    let seen = fetches_until(
        &admin,
        &b,
        "HUNG-1",
        &etag1,
        2,
        acknowledged,
        acknowledged + BOUND + Duration::from_secs(3),
    )
    .await;
    let stale = latest_stale(&seen);
    eprintln!(
        "backend stopped: {} fetches, {} stale, the last begun {:?} after the 201 (bound {:?})",
        seen.len(),
        seen.iter().filter(|(_, s)| *s).count(),
        stale,
        BOUND
    );
    // The bound is a correctness bound, and needs no margin: B answers from its cache only
    // until BOUND after the last ping of its own it heard back, which was sent before the
    // backend stopped and so before the 201; each fetch reaches B after the instant it is
    // counted from here.
    assert!(
        stale.is_none_or(|at| at < BOUND),
        "B served the old set {stale:?} after the 201 (bound {BOUND:?})"
    );
    assert!(
        seen.iter().any(|(at, stale)| *at >= BOUND && !*stale),
        "B went on answering past the bound"
    );

    // B gave the hung connection up and listens on a new one, the old backend still stopped.
    eventually("B listens again", async || times_listening(&b) >= 2).await;
    eprintln!(
        "B listened again {:?} after giving the hung connection up",
        relistened(&b, 0)
    );
    let now = listeners(&db, &b).await;
    assert!(
        now.iter().any(|pid| *pid != hung),
        "a new listening backend: {now:?}"
    );
    // ... and hears changes again: a new version through A is served by B within the bound.
    let (status, etag2, version) = fetch(&admin, &b, "HUNG-1", None).await;
    assert_eq!((status, version), (200, Some(2)));
    assert_eq!(upload(&station, &a, "HUNG-1", 3).await, 3);
    let acknowledged = Instant::now();
    let seen = fetches_until(
        &admin,
        &b,
        "HUNG-1",
        &etag2,
        3,
        acknowledged,
        acknowledged + BOUND + Duration::from_secs(1),
    )
    .await;
    assert!(
        latest_stale(&seen).is_none_or(|at| at < BOUND),
        "after listening again, B served version 2 {:?} after the 201 of 3",
        latest_stale(&seen)
    );

    // Resumed, the abandoned backend finds its connection closed and ends: B holds one
    // listening connection again, none left waiting on an answer.
    drop(resume);
    eventually("the abandoned backend ends", async || {
        !listeners(&db, &b).await.contains(&hung)
    })
    .await;
    assert_eq!(listeners(&db, &b).await.len(), 1);
    drop((a, b));
    db.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_whose_listening_connection_is_cut_serves_nothing_stale_past_the_bound() {
    let Some(Pair {
        dir: _dir,
        database,
        station,
        admin,
        a,
        b,
    }) = pair().await
    else {
        return;
    };
    let db = sqlx::PgPool::connect(&database).await.unwrap();
    assert_eq!(upload(&station, &a, "CUT-1", 1).await, 1);
    let mut version = 1;
    // Cut five times in a row: each time B stops answering stale sets within the bound, and
    // listens again by itself (the backoff starts over after every connection that listened).
    let mut reconnections = Vec::new();
    for round in 0..5 {
        let (status, old_etag, held) = fetch(&admin, &b, "CUT-1", None).await;
        assert_eq!((status, held), (200, Some(version)));
        let listening_before = times_listening(&b);
        let pids = listeners(&db, &b).await;
        assert_eq!(pids.len(), 1, "B listens on one connection: {pids:?}");
        let cut = Instant::now();
        let (terminated,): (bool,) = sqlx::query_as("SELECT pg_terminate_backend($1)")
            .bind(pids[0])
            .fetch_one(&db)
            .await
            .unwrap();
        assert!(terminated);
        // At once, a change through A whose notice B's cut connection cannot hear.
        version = upload(&station, &a, "CUT-1", 100 + round).await;
        let acknowledged = Instant::now();
        let seen = fetches_until(
            &admin,
            &b,
            "CUT-1",
            &old_etag,
            version,
            acknowledged,
            acknowledged + BOUND + Duration::from_secs(1),
        )
        .await;
        let stale = latest_stale(&seen);
        // No margin, as above: B's last ping heard back was sent before the cut.
        assert!(
            stale.is_none_or(|at| at < BOUND),
            "round {round}: B served the old set {stale:?} after the 201 (bound {BOUND:?})"
        );
        eventually("B listens again", async || {
            times_listening(&b) > listening_before
        })
        .await;
        let took = relistened(&b, round as usize);
        reconnections.push(took);
        eprintln!(
            "round {round}: {} fetches, {} stale (the last begun {stale:?} after the 201); \
             listening again {took:?} after the loss ({:?} after the cut here)",
            seen.len(),
            seen.iter().filter(|(_, s)| *s).count(),
            cut.elapsed()
        );
    }
    eprintln!("listening again after each cut within: {reconnections:?}");
    drop((a, b));
    db.close().await;
}

/// The feed's lag, measured: a set uploaded through A, how long until B serves it (the first
/// fetch begun after the 201 that gets it). Each must be within the bound (the guarantee); the
/// figures are printed for docs/operations.md and BENCHMARKS.md.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn another_replica_serves_a_new_set_within_the_bound_and_the_lag_is_measured() {
    let Some(Pair {
        dir: _dir,
        database: _,
        station,
        admin,
        a,
        b,
    }) = pair().await
    else {
        return;
    };
    let mut lags = Vec::new();
    let mut at_once = 0;
    for n in 1..=20u64 {
        let version = upload(&station, &a, "LAG-1", n).await;
        let acknowledged = Instant::now();
        for attempt in 0.. {
            let began = Instant::now();
            let (status, _, got) = fetch(&admin, &b, "LAG-1", None).await;
            assert_eq!(status, 200);
            if got == Some(version) {
                lags.push(began.duration_since(acknowledged));
                at_once += usize::from(attempt == 0);
                break;
            }
            assert!(
                began.duration_since(acknowledged) < BOUND,
                "B served v{got:?} {:?} after the 201 of v{version}",
                began.duration_since(acknowledged)
            );
        }
    }
    lags.sort();
    eprintln!(
        "B served A's new set to the first fetch begun after the 201 in {at_once} of 20 \
         uploads; fetches begun after the 201 until B had it: min {:?}, median {:?}, max {:?}",
        lags[0], lags[10], lags[19]
    );
    drop((a, b));
}
