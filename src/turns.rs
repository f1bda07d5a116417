//! One at a time per key, in this process: [`Turns::turn`] waits until no other holder of the
//! same key is inside, with a time limit. Two users:
//!
//! - **Uploads of one device** ([`crate::store::postgres`]) wait their turn before they take a
//!   connection of the pool. On PostgreSQL the device's row lock is what serialises its
//!   writes, in every process; a write waiting for that lock holds a connection all the while.
//!   When several stations upload one device at once, those waiters could hold every
//!   connection of the pool and leave none for the other devices' uploads and the fetches,
//!   which then time out (a soak on a loaded machine: 92 answers of 503 in a minute). Waiting
//!   here first, one upload of a device per process holds a connection at a time; the row lock
//!   still decides between processes, so correctness never rests on this queue.
//! - **Loads of a device's active set** into the fetch cache ([`crate::service`]): when an
//!   upload replaces the set, every fetcher of the device misses the cache at once; one of
//!   them reads the database and the others then find its result in the cache, instead of
//!   each taking a connection for the same row.
//!
//! Bounded: a turn is waited for at most the time given (then the caller answers busy), and an
//! entry lives only while a turn of its key is held or waited for.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{Mutex as TurnLock, OwnedMutexGuard};

#[derive(Default)]
pub struct Turns {
    queues: Mutex<HashMap<String, Arc<TurnLock<()>>>>,
}

/// A turn: held until dropped.
pub struct Turn<'q> {
    queue: &'q Turns,
    serial: String,
    guard: Option<OwnedMutexGuard<()>>,
}

/// No turn came within the time given.
#[derive(Debug)]
pub struct TurnTimedOut;

impl Turns {
    /// Waits, at most `timeout`, until no other turn of `serial` in this process is held.
    pub async fn turn(&self, serial: &str, timeout: Duration) -> Result<Turn<'_>, TurnTimedOut> {
        let lock = {
            let mut queues = self.queues.lock().unwrap_or_else(|e| e.into_inner());
            queues.entry(serial.to_string()).or_default().clone()
        };
        // `.await` consumes the wait, and with it the waiter's reference, before the turn is
        // made: a turn that timed out then finds only the others' references when it drops.
        let guard = tokio::time::timeout(timeout, lock.lock_owned()).await.ok();
        let turn = Turn {
            queue: self,
            serial: serial.to_string(),
            guard,
        };
        if turn.guard.is_some() {
            Ok(turn)
        } else {
            Err(TurnTimedOut)
        }
    }

    /// Keys with a turn held or waited for now.
    pub fn len(&self) -> usize {
        self.queues.lock().unwrap_or_else(|e| e.into_inner()).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Drop for Turn<'_> {
    fn drop(&mut self) {
        let mut queues = self.queue.queues.lock().unwrap_or_else(|e| e.into_inner());
        // The map holds one reference and this turn's guard another; any more are turns
        // still waited for, which keep the entry. References are only taken under the map's
        // lock, held here, so the count cannot grow while it is read.
        let waiting = match queues.get(&self.serial) {
            Some(lock) => Arc::strong_count(lock) - 1 - usize::from(self.guard.is_some()),
            None => return,
        };
        if waiting == 0 {
            queues.remove(&self.serial);
        }
        drop(queues);
        self.guard.take();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[tokio::test]
    async fn one_turn_per_device_at_a_time_and_no_entry_left_behind() {
        let queue = Arc::new(Turns::default());
        let inside = Arc::new(AtomicUsize::new(0));
        let most = Arc::new(AtomicUsize::new(0));
        let mut tasks = Vec::new();
        for i in 0..16 {
            let (queue, inside, most) = (queue.clone(), inside.clone(), most.clone());
            tasks.push(tokio::spawn(async move {
                let serial = if i % 2 == 0 { "A" } else { "B" };
                let _turn = queue.turn(serial, Duration::from_secs(10)).await.unwrap();
                if serial == "A" {
                    let now = inside.fetch_add(1, Ordering::SeqCst) + 1;
                    most.fetch_max(now, Ordering::SeqCst);
                    tokio::time::sleep(Duration::from_millis(5)).await;
                    inside.fetch_sub(1, Ordering::SeqCst);
                }
            }));
        }
        for t in tasks {
            t.await.unwrap();
        }
        assert_eq!(
            most.load(Ordering::SeqCst),
            1,
            "two uploads of A wrote at once"
        );
        assert!(queue.is_empty(), "an entry outlived its uploads");
    }

    #[tokio::test]
    async fn a_wait_past_its_timeout_gives_up_and_leaves_the_queue_clean() {
        let queue = Turns::default();
        let first = queue.turn("A", Duration::from_secs(1)).await.unwrap();
        assert!(queue.turn("A", Duration::from_millis(20)).await.is_err());
        // Another device is not held up by A.
        drop(queue.turn("B", Duration::from_millis(20)).await.unwrap());
        assert_eq!(queue.len(), 1);
        drop(first);
        assert!(queue.is_empty());
        drop(queue.turn("A", Duration::from_millis(20)).await.unwrap());
        assert!(queue.is_empty());
    }
}
