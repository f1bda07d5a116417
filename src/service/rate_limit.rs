//! A keyed rate limit in bounded memory (GCRA, the token bucket kept as one instant per key):
//! `burst` events at once, then one per `interval`. At most `max_keys` keys are tracked; a key
//! whose bucket has refilled is forgotten first (it is the same as a new one), and when every
//! tracked key is still limited a new key is refused too (fails closed: an attacker who fills
//! the table with addresses delays other new addresses by at most `burst * interval`, and holds
//! no memory past `max_keys`).

use std::collections::HashMap;
use std::hash::Hash;
use std::sync::Mutex;
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RateLimit {
    /// Events allowed at once.
    pub burst: u32,
    /// One more event allowed per interval.
    pub interval: Duration,
    /// Keys tracked at most.
    pub max_keys: usize,
}

/// Refused: try again after this long.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limited {
    pub retry_after: Duration,
}

impl Limited {
    /// Whole seconds to send in `Retry-After`, at least 1.
    pub fn retry_after_s(&self) -> u64 {
        self.retry_after.as_secs_f64().ceil().max(1.0) as u64
    }
}

pub struct Limiter<K> {
    limit: RateLimit,
    /// Per key, the theoretical arrival time of the next event (GCRA).
    next: Mutex<HashMap<K, Instant>>,
}

impl<K: Hash + Eq + Clone> Limiter<K> {
    pub fn new(limit: RateLimit) -> Self {
        Limiter {
            limit,
            next: Mutex::new(HashMap::new()),
        }
    }

    pub fn limit(&self) -> RateLimit {
        self.limit
    }

    /// Counts one event of `key` at `now`, or refuses it.
    pub fn check(&self, key: &K, now: Instant) -> Result<(), Limited> {
        let interval = self.limit.interval;
        let tolerance = interval.saturating_mul(self.limit.burst.saturating_sub(1));
        let Ok(mut next) = self.next.lock() else {
            return Err(Limited {
                retry_after: interval,
            });
        };
        if !next.contains_key(key) && next.len() >= self.limit.max_keys {
            next.retain(|_, at| *at > now);
            if next.len() >= self.limit.max_keys {
                return Err(Limited {
                    retry_after: interval,
                });
            }
        }
        let at = next.get(key).copied().unwrap_or(now).max(now);
        let ahead = at.saturating_duration_since(now);
        if ahead > tolerance {
            return Err(Limited {
                retry_after: ahead - tolerance,
            });
        }
        next.insert(key.clone(), at + interval);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limiter(burst: u32, max_keys: usize) -> Limiter<u32> {
        Limiter::new(RateLimit {
            burst,
            interval: Duration::from_secs(2),
            max_keys,
        })
    }

    #[test]
    fn a_burst_then_one_per_interval_with_the_wait_named() {
        let l = limiter(3, 10);
        let t0 = Instant::now();
        for _ in 0..3 {
            assert_eq!(l.check(&1, t0), Ok(()));
        }
        let refused = l.check(&1, t0).unwrap_err();
        assert_eq!(refused.retry_after, Duration::from_secs(2));
        assert_eq!(refused.retry_after_s(), 2);
        // Another key is not affected.
        assert_eq!(l.check(&2, t0), Ok(()));
        // One more after an interval, not two.
        let t1 = t0 + Duration::from_secs(2);
        assert_eq!(l.check(&1, t1), Ok(()));
        assert!(l.check(&1, t1).is_err());
        // A full refill after burst intervals of quiet.
        let t2 = t1 + Duration::from_secs(6);
        for _ in 0..3 {
            assert_eq!(l.check(&1, t2), Ok(()));
        }
        assert!(l.check(&1, t2).is_err());
    }

    #[test]
    fn memory_is_bounded_refilled_keys_go_first_and_a_full_table_refuses_new_keys() {
        let l = limiter(2, 3);
        let t0 = Instant::now();
        for k in 0..3 {
            assert_eq!(l.check(&k, t0), Ok(()));
        }
        // Every tracked key is still limited: a new key is refused, for one interval.
        assert_eq!(
            l.check(&99, t0),
            Err(Limited {
                retry_after: Duration::from_secs(2)
            })
        );
        assert_eq!(l.next.lock().unwrap().len(), 3);
        // Once they have refilled, they are forgotten and the new key is let in.
        let t1 = t0 + Duration::from_secs(2);
        assert_eq!(l.check(&99, t1), Ok(()));
        assert!(l.next.lock().unwrap().len() <= 3);
    }
}
