//! Bounds on uploads in flight: the global budget of body bytes being received or fitted at
//! once, the limit on the inflated size of a gzip session, and how slowly a body may arrive.
//!
//! A body reserves its size from the [`BodyBudget`] before it is read (its `Content-Length`, or
//! step by step as a body without one grows) and keeps the reservation until the upload or
//! refit has been answered and its fit job has ended. Past the budget an upload waits up to
//! `--inflight-wait`, then gets 503 with `Retry-After`; its body stays unread in the socket
//! meanwhile (the kernel's buffers, not the server's memory).

use super::error::ServiceError;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

/// The default budget of body bytes in flight: 256 MiB, four bodies at the default body limit.
pub const DEFAULT_INFLIGHT_BYTES: u64 = 256 * 1024 * 1024;
/// How long an upload waits for room in the budget before a 503.
pub const DEFAULT_INFLIGHT_WAIT: Duration = Duration::from_secs(10);
/// The default inflated-size limit of a gzip session is this many times the body limit: a gzip
/// session may be twice as large as a plain one, and a gzip bomb costs at most the time to read
/// that much (about a second at the default body limit, docs/operations.md).
pub const INFLATE_FACTOR: u64 = 2;
/// The longest pause between two pieces of a request body.
pub const DEFAULT_BODY_IDLE_TIMEOUT: Duration = Duration::from_secs(30);
/// After [`DEFAULT_BODY_RATE_GRACE`], a body must have arrived at this average rate, bytes/s.
pub const DEFAULT_BODY_MIN_RATE: u64 = 4096;
/// The time a body has before the minimum rate applies.
pub const DEFAULT_BODY_RATE_GRACE: Duration = Duration::from_secs(10);

/// The budget is counted in units of this many bytes (a semaphore's permits are `u32` a call).
const UNIT: u64 = 1024;
/// A body without `Content-Length` reserves in steps of at least this much.
pub const GROWTH_STEP: u64 = 1024 * 1024;

/// What bounds an upload in flight (`gyrocal serve` flags of the same names).
#[derive(Clone, Debug)]
pub struct UploadLimits {
    /// The largest inflated session of a gzip body; `None`: [`INFLATE_FACTOR`] x the body limit.
    pub inflated_limit: Option<u64>,
    pub inflight_bytes: u64,
    pub inflight_wait: Duration,
    pub body_idle_timeout: Duration,
    pub body_min_rate: u64,
    pub body_rate_grace: Duration,
    pub fit_deadline: Duration,
}

impl Default for UploadLimits {
    fn default() -> Self {
        UploadLimits {
            inflated_limit: None,
            inflight_bytes: DEFAULT_INFLIGHT_BYTES,
            inflight_wait: DEFAULT_INFLIGHT_WAIT,
            body_idle_timeout: DEFAULT_BODY_IDLE_TIMEOUT,
            body_min_rate: DEFAULT_BODY_MIN_RATE,
            body_rate_grace: DEFAULT_BODY_RATE_GRACE,
            fit_deadline: super::fit_pool::DEFAULT_FIT_DEADLINE,
        }
    }
}

impl UploadLimits {
    /// The inflated-size limit in force for `body_limit`.
    pub fn inflated_limit(&self, body_limit: usize) -> u64 {
        self.inflated_limit
            .unwrap_or_else(|| (body_limit as u64).saturating_mul(INFLATE_FACTOR))
    }
}

/// The global budget of body bytes in flight.
pub struct BodyBudget {
    units: Arc<Semaphore>,
    total_units: u64,
    wait: Duration,
}

/// Bytes reserved from the [`BodyBudget`], given back when dropped. Share it with a job as an
/// `Arc<Reservation>`: the bytes are given back when the last holder is done.
#[derive(Default)]
pub struct Reservation(Option<OwnedSemaphorePermit>);

impl BodyBudget {
    pub fn new(bytes: u64, wait: Duration) -> Self {
        let total_units = bytes.div_ceil(UNIT).clamp(1, Semaphore::MAX_PERMITS as u64);
        BodyBudget {
            units: Arc::new(Semaphore::new(total_units as usize)),
            total_units,
            wait,
        }
    }

    /// Reserves `bytes` more, waiting for room up to the configured wait. A body larger than
    /// the whole budget reserves all of it, and so runs alone.
    pub async fn reserve(&self, held: &mut Reservation, bytes: u64) -> Result<(), ServiceError> {
        let held_units = held.units();
        let wanted = bytes
            .div_ceil(UNIT)
            .min(self.total_units.saturating_sub(held_units));
        if wanted == 0 {
            return Ok(());
        }
        let wanted = u32::try_from(wanted).unwrap_or(u32::MAX);
        let acquired =
            tokio::time::timeout(self.wait, self.units.clone().acquire_many_owned(wanted)).await;
        let mut permit = match acquired {
            Ok(Ok(permit)) => permit,
            Ok(Err(_closed)) => {
                return Err(ServiceError::internal("the body budget", "it is closed"));
            }
            Err(_elapsed) => {
                return Err(ServiceError::Busy {
                    detail: format!(
                        "the server is receiving or fitting its budget of {} bytes of upload \
                         bodies (--inflight-bytes) and had no room for {bytes} more within {} ms; \
                         retry later",
                        self.total_units * UNIT,
                        self.wait.as_millis()
                    ),
                    retry_after_s: self.wait.as_secs().max(1),
                });
            }
        };
        if let Some(old) = held.0.take() {
            permit.merge(old);
        }
        held.0 = Some(permit);
        Ok(())
    }
}

impl Reservation {
    fn units(&self) -> u64 {
        self.0.as_ref().map_or(0, |p| p.num_permits() as u64)
    }

    /// Bytes reserved.
    pub fn bytes(&self) -> u64 {
        self.units() * UNIT
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_full_budget_answers_503_with_retry_after_and_frees_on_drop() {
        let budget = BodyBudget::new(10 * UNIT, Duration::from_millis(50));
        let mut first = Reservation::default();
        budget.reserve(&mut first, 6 * UNIT).await.unwrap();
        budget.reserve(&mut first, 2 * UNIT).await.unwrap();
        assert_eq!(first.bytes(), 8 * UNIT);
        let mut second = Reservation::default();
        let err = budget.reserve(&mut second, 4 * UNIT).await.unwrap_err();
        assert!(
            matches!(err, ServiceError::Busy { retry_after_s: 1, ref detail } if detail.contains("10240 bytes")),
            "{err:?}"
        );
        let job = Arc::new(first);
        let handler = job.clone();
        drop(handler);
        // Still held by the job's clone.
        assert!(budget.reserve(&mut second, 4 * UNIT).await.is_err());
        drop(job);
        budget.reserve(&mut second, 4 * UNIT).await.unwrap();
    }

    #[tokio::test]
    async fn a_body_larger_than_the_budget_takes_all_of_it() {
        let budget = BodyBudget::new(10 * UNIT, Duration::from_millis(50));
        let mut big = Reservation::default();
        budget.reserve(&mut big, 100 * UNIT).await.unwrap();
        assert_eq!(big.bytes(), 10 * UNIT);
        budget.reserve(&mut big, 100 * UNIT).await.unwrap();
        assert_eq!(big.bytes(), 10 * UNIT);
    }
}
