//! The cache against a sequential model of the database and of the change feed, under random
//! interleavings of what the service and the feed do to it: tickets, loads, puts, writes and
//! their commits and publishes, another replica's writes, notices delivered in commit order,
//! heartbeats, the feed's loss, reconnection and resync, invalidations, and time passing.
//!
//! The property, checked at every `get` and every fetch's answer: no fetch is answered a
//! generation older than (a) the newest whose write this process acknowledged before the fetch
//! began, (b) the newest the feed announced before it began, or (c) for an answer from the
//! cache, the newest committed anywhere more than the feed's bound before it.
//!
//! Before issue 18's fix this failed within a few hundred cases: (a) by the interleaving of
//! the issue, (c) by a lost feed, after which the old cache went on answering.

use super::tests::entry;
use super::*;
use proptest::prelude::*;
use std::collections::VecDeque;
use std::time::Duration;

/// More devices than the cache counts floors for, so that their bound is passed too.
const DEVICES: usize = 4;
const COUNTED: usize = 2;
/// The feed's bound: a heartbeat sent at `t` lets the cache answer until `t + BOUND_MS`.
const BOUND_MS: u64 = 5_000;

#[derive(Clone, Debug)]
enum Op {
    /// A write of this process takes its ticket (before its transaction).
    BeginWrite(usize),
    /// The n-th uncommitted write commits (its notice is queued if the feed listens).
    Commit(usize),
    /// The n-th committed write publishes (rendered, or not: it only announces) and is
    /// acknowledged.
    Acknowledge(usize, bool),
    /// Another replica's write of a device commits.
    RemoteWrite(usize),
    /// A fetch begins: from the cache, or else it takes a ticket to load.
    BeginFetch(usize),
    /// The n-th loading fetch reads the database.
    Read(usize),
    /// The n-th fetch that has read puts what it read and answers.
    Put(usize),
    /// The feed hands the next notice, heartbeat or resync to the cache.
    Deliver,
    /// The feed sends a heartbeat (it is delivered after every notice committed before it).
    Heartbeat,
    /// The listening connection is lost: what was not delivered is lost with it.
    Lose,
    /// The feed listens again...
    Reconnect,
    /// ... and reads every device's active generation (delivered before any notice after).
    ResyncRead,
    Invalidate(usize),
    InvalidateAll,
    /// Time passes, in milliseconds.
    Tick(u64),
}

fn op() -> impl Strategy<Value = Op> {
    let device = 0..DEVICES;
    let pick = 0..8usize;
    prop_oneof![
        3 => device.clone().prop_map(Op::BeginWrite),
        3 => pick.clone().prop_map(Op::Commit),
        3 => (pick.clone(), prop::bool::weighted(0.9)).prop_map(|(n, ok)| Op::Acknowledge(n, ok)),
        2 => device.clone().prop_map(Op::RemoteWrite),
        5 => device.clone().prop_map(Op::BeginFetch),
        3 => pick.clone().prop_map(Op::Read),
        3 => pick.prop_map(Op::Put),
        6 => Just(Op::Deliver),
        2 => Just(Op::Heartbeat),
        1 => Just(Op::Lose),
        1 => Just(Op::Reconnect),
        1 => Just(Op::ResyncRead),
        1 => device.prop_map(Op::Invalidate),
        1 => Just(Op::InvalidateAll),
        2 => (0..3_000u64).prop_map(Op::Tick),
    ]
}

enum Message {
    Notice(usize, i64),
    Heartbeat(u64),
    Resync(Vec<(String, i64)>, u64),
}

struct Write {
    device: usize,
    ticket: Ticket,
    generation: Option<i64>,
}

struct Fetch {
    device: usize,
    ticket: Ticket,
    /// What it must be answered at least: (a) and (b) when it began.
    floor: i64,
    read: Option<i64>,
}

struct Model {
    cache: ActiveCache,
    base: Instant,
    clock: u64,
    /// The database: each device's active generation (0: none), and the next to allocate.
    active: [i64; DEVICES],
    next: i64,
    /// Every commit: device, generation, time.
    commits: Vec<(usize, i64, u64)>,
    acknowledged: [i64; DEVICES],
    announced: [i64; DEVICES],
    listening: bool,
    resynced: bool,
    queue: VecDeque<Message>,
    writes: Vec<Write>,
    fetches: Vec<Fetch>,
}

fn serial(device: usize) -> String {
    format!("D{device}")
}

impl Model {
    fn new() -> Model {
        Model {
            // Following a feed that has not listened yet, as a PostgreSQL server starts.
            cache: ActiveCache::with_trust(Trust::Lost, COUNTED),
            base: Instant::now(),
            clock: 0,
            active: [0; DEVICES],
            next: 1,
            commits: Vec::new(),
            acknowledged: [0; DEVICES],
            announced: [0; DEVICES],
            listening: false,
            resynced: false,
            queue: VecDeque::new(),
            writes: Vec::new(),
            fetches: Vec::new(),
        }
    }

    fn now(&self) -> Instant {
        self.base + Duration::from_millis(self.clock)
    }

    fn at(&self, ms: u64) -> Instant {
        self.base + Duration::from_millis(ms)
    }

    fn commit(&mut self, device: usize) -> i64 {
        let generation = self.next;
        self.next += 1;
        self.active[device] = generation;
        self.commits.push((device, generation, self.clock));
        if self.listening {
            self.queue.push_back(Message::Notice(device, generation));
        }
        generation
    }

    /// (a) and (b): what a fetch beginning now must be answered at least.
    fn floor(&self, device: usize) -> i64 {
        self.acknowledged[device].max(self.announced[device])
    }

    /// (a), (b) and (c): what an answer from the cache now must be at least.
    fn cached_floor(&self, device: usize) -> i64 {
        let settled = self
            .commits
            .iter()
            .filter(|(d, _, at)| *d == device && at + BOUND_MS <= self.clock)
            .map(|(_, g, _)| *g)
            .max()
            .unwrap_or(0);
        self.floor(device).max(settled)
    }

    fn apply(&mut self, op: Op) -> Result<(), String> {
        let now = self.now();
        match op {
            Op::BeginWrite(device) => self.writes.push(Write {
                device,
                ticket: self.cache.ticket(),
                generation: None,
            }),
            Op::Commit(n) => {
                let pending: Vec<usize> = (0..self.writes.len())
                    .filter(|&i| self.writes[i].generation.is_none())
                    .collect();
                if let Some(&i) = pending.get(n % pending.len().max(1)) {
                    let generation = self.commit(self.writes[i].device);
                    self.writes[i].generation = Some(generation);
                }
            }
            Op::Acknowledge(n, rendered) => {
                let committed: Vec<usize> = (0..self.writes.len())
                    .filter(|&i| self.writes[i].generation.is_some())
                    .collect();
                if let Some(&i) = committed.get(n % committed.len().max(1)) {
                    let write = self.writes.remove(i);
                    let generation = write.generation.unwrap_or_default();
                    let name = serial(write.device);
                    if rendered {
                        self.cache.publish_at(
                            &name,
                            Arc::new(entry(generation)),
                            write.ticket,
                            now,
                        );
                    } else {
                        self.cache.announce(&name, generation);
                    }
                    let acked = &mut self.acknowledged[write.device];
                    *acked = (*acked).max(generation);
                }
            }
            Op::RemoteWrite(device) => {
                self.commit(device);
            }
            Op::BeginFetch(device) => {
                if let Some(hit) = self.cache.get_at(&serial(device), now) {
                    let floor = self.cached_floor(device);
                    if hit.generation < floor {
                        return Err(format!(
                            "get of D{device} at {} ms answered {}, at least {floor} due",
                            self.clock, hit.generation
                        ));
                    }
                } else {
                    self.fetches.push(Fetch {
                        device,
                        ticket: self.cache.ticket(),
                        floor: self.floor(device),
                        read: None,
                    });
                }
            }
            Op::Read(n) => {
                let unread: Vec<usize> = (0..self.fetches.len())
                    .filter(|&i| self.fetches[i].read.is_none())
                    .collect();
                if let Some(&i) = unread.get(n % unread.len().max(1)) {
                    self.fetches[i].read = Some(self.active[self.fetches[i].device]);
                }
            }
            Op::Put(n) => {
                let read: Vec<usize> = (0..self.fetches.len())
                    .filter(|&i| self.fetches[i].read.is_some_and(|g| g > 0))
                    .collect();
                if let Some(&i) = read.get(n % read.len().max(1)) {
                    let fetch = self.fetches.remove(i);
                    let generation = fetch.read.unwrap_or_default();
                    let answered = self.cache.put_at(
                        &serial(fetch.device),
                        Arc::new(entry(generation)),
                        fetch.ticket,
                        now,
                    );
                    if answered.generation < fetch.floor {
                        return Err(format!(
                            "fetch of D{} answered {}, at least {} due when it began",
                            fetch.device, answered.generation, fetch.floor
                        ));
                    }
                }
            }
            Op::Deliver => match self.queue.pop_front() {
                Some(Message::Notice(device, generation)) => {
                    self.cache.announce(&serial(device), generation);
                    let announced = &mut self.announced[device];
                    *announced = (*announced).max(generation);
                }
                Some(Message::Heartbeat(sent)) => {
                    self.cache.trust_until(self.at(sent + BOUND_MS));
                }
                Some(Message::Resync(generations, read_at)) => {
                    self.cache.resync(&generations, self.at(read_at + BOUND_MS));
                    for (name, generation) in &generations {
                        let device: usize = name[1..].parse().unwrap_or_default();
                        let announced = &mut self.announced[device];
                        *announced = (*announced).max(*generation);
                    }
                }
                None => {}
            },
            Op::Heartbeat => {
                if self.listening && self.resynced {
                    self.queue.push_back(Message::Heartbeat(self.clock));
                }
            }
            Op::Lose => {
                if self.listening {
                    self.listening = false;
                    self.resynced = false;
                    self.queue.clear();
                    self.cache.lost();
                }
            }
            Op::Reconnect => {
                if !self.listening {
                    self.listening = true;
                }
            }
            Op::ResyncRead => {
                if self.listening && !self.resynced {
                    self.resynced = true;
                    let generations = (0..DEVICES)
                        .filter(|&d| self.active[d] > 0)
                        .map(|d| (serial(d), self.active[d]))
                        .collect();
                    // Sent to the cache before anything heard since listening.
                    self.queue
                        .push_front(Message::Resync(generations, self.clock));
                }
            }
            Op::Invalidate(device) => self.cache.invalidate(&serial(device)),
            Op::InvalidateAll => self.cache.invalidate_all(),
            Op::Tick(ms) => self.clock += ms,
        }
        Ok(())
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2_000))]

    #[test]
    fn no_fetch_is_answered_older_than_what_was_acknowledged_announced_or_settled(
        ops in prop::collection::vec(op(), 1..160)
    ) {
        let mut model = Model::new();
        for (step, op) in ops.into_iter().enumerate() {
            let what = format!("{op:?}");
            if let Err(e) = model.apply(op) {
                return Err(TestCaseError::fail(format!("step {step} ({what}): {e}")));
            }
        }
    }
}

/// The model itself: the cache answers (the property is not met by never answering).
#[test]
fn a_listening_feed_with_heartbeats_lets_the_cache_answer() {
    let mut model = Model::new();
    for op in [
        Op::Reconnect,
        Op::ResyncRead,
        Op::Deliver,
        Op::RemoteWrite(0),
        Op::Deliver,
        Op::BeginFetch(0),
        Op::Read(0),
        Op::Put(0),
        Op::Tick(1_000),
        Op::Heartbeat,
        Op::Deliver,
    ] {
        model.apply(op).unwrap();
    }
    assert_eq!(
        model.cache.get_at("D0", model.now()).map(|e| e.generation),
        Some(1)
    );
}
