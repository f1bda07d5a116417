//! The fit pool: at most `--fit-workers` CPU-bound jobs (reading a session, the fit, compressing
//! the raw bytes) at once, each on a short-lived thread of its own named [`FIT_THREAD_NAME`], each
//! bounded by the fit deadline.
//!
//! The permit that admits a job moves into the job's thread and is released when the job ends,
//! not when the request that asked for it ends: a client that disconnects never frees a slot
//! while its job still runs. Dropping the request's future sets the job's cancellation flag,
//! which the fit and the session reader check between units of work ([`Budget`]), so an abandoned
//! job stops within milliseconds and then frees its slot.
//!
//! Statuses: waiting longer than the deadline for a free worker is 503 with `Retry-After` (the
//! server is busy, a retry may succeed); a job that runs past the deadline is 422 (the session
//! cannot be fitted within this server's limit: the same session takes as long again, so a retry
//! would only burn another deadline of CPU).

use super::error::ServiceError;
use crate::calib::budget::{Budget, OutOfBudget};
use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use tokio::sync::{Semaphore, oneshot, watch};

/// The default fit deadline.
pub const DEFAULT_FIT_DEADLINE: Duration = Duration::from_secs(30);

/// The name of every fit thread (as `/proc/PID/task/*/comm` shows it).
pub const FIT_THREAD_NAME: &str = "gyrocal-fit";

pub struct FitPool {
    permits: Arc<Semaphore>,
    workers: usize,
    deadline: Duration,
    /// Jobs whose thread holds a permit; drained at shutdown.
    running: Arc<watch::Sender<usize>>,
}

impl FitPool {
    pub fn new(workers: usize, deadline: Duration) -> Self {
        let workers = workers.max(1);
        FitPool {
            permits: Arc::new(Semaphore::new(workers)),
            workers,
            deadline,
            running: Arc::new(watch::Sender::new(0)),
        }
    }

    pub fn deadline(&self) -> Duration {
        self.deadline
    }

    /// Runs `job` on a fit thread once a worker is free, handing it the budget (the deadline,
    /// counted from the start of the job, and the cancellation flag) that it must check.
    pub async fn run<T: Send + 'static>(
        &self,
        job: impl FnOnce(&Budget) -> Result<T, ServiceError> + Send + 'static,
    ) -> Result<T, ServiceError> {
        let retry_after_s = self.deadline.as_secs().max(1);
        let permit = match tokio::time::timeout(self.deadline, self.permits.clone().acquire_owned())
            .await
        {
            Ok(Ok(permit)) => permit,
            Ok(Err(_closed)) => {
                return Err(ServiceError::Busy {
                    detail: "the server is shutting down; retry on another instance or later"
                        .into(),
                    retry_after_s,
                });
            }
            Err(_elapsed) => {
                return Err(ServiceError::Busy {
                    detail: format!(
                        "all {} fit workers stayed busy for the fit deadline of {} ms; retry later",
                        self.workers,
                        self.deadline.as_millis()
                    ),
                    retry_after_s,
                });
            }
        };
        let cancel = Arc::new(AtomicBool::new(false));
        // Set when this future ends, finished or dropped: a finished job no longer looks.
        let _cancel_on_drop = CancelOnDrop(cancel.clone());
        let budget = Budget::within(self.deadline).cancelled_by(cancel);
        let running = Running::start(self.running.clone());
        let (tx, rx) = oneshot::channel();
        std::thread::Builder::new()
            .name(FIT_THREAD_NAME.into())
            .spawn(move || {
                let result = std::panic::catch_unwind(AssertUnwindSafe(|| job(&budget)))
                    .unwrap_or_else(|_| Err(ServiceError::internal("a fit job", "it panicked")));
                let _ = tx.send(result);
                // The slot is free only now, with the job's work done.
                drop(running);
                drop(permit);
            })
            .map_err(|e| ServiceError::internal("starting a fit thread", e))?;
        rx.await
            .map_err(|_| ServiceError::internal("a fit thread", "it ended without a result"))?
    }

    /// Admits no new job, then waits until the running ones have ended, at most `within`.
    /// `false` if some still run (their threads end with the process).
    pub async fn drain(&self, within: Duration) -> bool {
        self.permits.close();
        let mut running = self.running.subscribe();
        let ended = tokio::time::timeout(within, running.wait_for(|n| *n == 0)).await;
        matches!(ended, Ok(Ok(_)))
    }
}

/// The error of a job whose budget ran out.
pub fn out_of_budget(out: OutOfBudget) -> ServiceError {
    match out {
        OutOfBudget::Deadline { limit } => ServiceError::Unfittable(format!(
            "the session could not be read and fitted within the server's fit deadline of {} ms \
             (--fit-deadline); fewer rates per axis, a larger min_samples or manual segmentation \
             make the fit cheaper",
            limit.as_millis()
        )),
        // Only a request that is gone cancels its job: nobody reads this answer.
        OutOfBudget::Cancelled => ServiceError::Cancelled("the request was cancelled".into()),
    }
}

struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// Counts a job as running from its admission to the end of its thread.
struct Running(Arc<watch::Sender<usize>>);

impl Running {
    fn start(count: Arc<watch::Sender<usize>>) -> Self {
        count.send_modify(|n| *n += 1);
        metrics::gauge!("gyrocal_fits_running").increment(1.0);
        Running(count)
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        self.0.send_modify(|n| *n -= 1);
        metrics::gauge!("gyrocal_fits_running").decrement(1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A job that spins until its budget runs out, as a long fit does.
    fn spin(budget: &Budget) -> Result<(), ServiceError> {
        loop {
            budget.check().map_err(out_of_budget)?;
            std::thread::yield_now();
        }
    }

    #[tokio::test]
    async fn a_job_past_its_deadline_is_a_422() {
        let pool = FitPool::new(1, Duration::from_millis(50));
        let err = pool.run(spin).await.unwrap_err();
        assert!(
            matches!(err, ServiceError::Unfittable(ref m) if m.contains("50 ms")),
            "{err:?}"
        );
        assert!(pool.drain(Duration::from_secs(30)).await);
    }

    #[tokio::test]
    async fn a_dropped_request_cancels_its_job_which_keeps_the_slot_until_it_ends() {
        let pool = Arc::new(FitPool::new(1, Duration::from_secs(3600)));
        let (started_tx, started_rx) = std::sync::mpsc::channel();
        let task = tokio::spawn({
            let pool = pool.clone();
            async move {
                pool.run(move |budget| {
                    let _ = started_tx.send(());
                    spin(budget)
                })
                .await
            }
        });
        tokio::task::spawn_blocking(move || started_rx.recv())
            .await
            .unwrap()
            .unwrap();
        task.abort();
        let _ = task.await;
        // The cancelled job ends by itself; the hour-long deadline is not what stops it.
        assert!(pool.drain(Duration::from_secs(60)).await);
        // Drained: no new job is admitted.
        let refused = pool.run(|_| Ok(())).await.unwrap_err();
        assert!(matches!(refused, ServiceError::Busy { .. }), "{refused:?}");
    }

    #[tokio::test]
    async fn a_wait_for_a_worker_longer_than_the_deadline_is_a_503() {
        let pool = Arc::new(FitPool::new(1, Duration::from_millis(200)));
        let (started_tx, started_rx) = std::sync::mpsc::channel();
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        let busy = tokio::spawn({
            let pool = pool.clone();
            async move {
                pool.run(move |_| {
                    let _ = started_tx.send(());
                    let _ = release_rx.recv();
                    Ok(())
                })
                .await
            }
        });
        tokio::task::spawn_blocking(move || started_rx.recv())
            .await
            .unwrap()
            .unwrap();
        let err = pool.run(|_| Ok(())).await.unwrap_err();
        assert!(
            matches!(
                err,
                ServiceError::Busy {
                    retry_after_s: 1,
                    ..
                }
            ),
            "{err:?}"
        );
        release_tx.send(()).unwrap();
        busy.await.unwrap().unwrap();
    }
}
