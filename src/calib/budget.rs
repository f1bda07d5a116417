//! A cooperative bound on the work of one fit.
//!
//! The fit is pure computation on a blocking thread: nothing can stop it from outside. It checks
//! its [`Budget`] between units of work (a row of the breakpoint table, a round of the jump search)
//! and stops with [`OutOfBudget`] once the deadline has passed or the owner has cancelled it, so
//! the thread really ends and its fit-pool slot is free again. A check reads the clock, some
//! 20-30 ns; the units it separates cost microseconds or more.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// When a fit must stop: a deadline, a cancellation flag, both or neither.
#[derive(Clone, Debug, Default)]
pub struct Budget {
    deadline: Option<Instant>,
    /// The time allowed, for the message (the deadline is `start + limit`).
    limit: Option<Duration>,
    cancelled: Option<Arc<AtomicBool>>,
}

/// The budget ran out before the fit finished.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum OutOfBudget {
    #[error("the fit did not finish within its time limit of {} ms", limit.as_millis())]
    Deadline { limit: Duration },
    #[error("the fit was cancelled")]
    Cancelled,
}

impl Budget {
    /// No bound: the fit runs to the end (the CLI, tests).
    pub const UNLIMITED: Budget = Budget {
        deadline: None,
        limit: None,
        cancelled: None,
    };

    /// [`Budget::UNLIMITED`].
    pub fn unlimited() -> Self {
        Budget::UNLIMITED
    }

    /// Stops the fit `limit` from now.
    pub fn within(limit: Duration) -> Self {
        Budget {
            deadline: Instant::now().checked_add(limit),
            limit: Some(limit),
            cancelled: None,
        }
    }

    /// Also stops the fit once `flag` is set (by whoever owns the flag).
    pub fn cancelled_by(mut self, flag: Arc<AtomicBool>) -> Self {
        self.cancelled = Some(flag);
        self
    }

    /// `Err` once the fit must stop.
    pub fn check(&self) -> Result<(), OutOfBudget> {
        if let Some(flag) = &self.cancelled
            && flag.load(Ordering::Relaxed)
        {
            return Err(OutOfBudget::Cancelled);
        }
        match (self.deadline, self.limit) {
            (Some(deadline), Some(limit)) if Instant::now() >= deadline => {
                Err(OutOfBudget::Deadline { limit })
            }
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unlimited_budget_never_runs_out() {
        assert_eq!(Budget::unlimited().check(), Ok(()));
    }

    #[test]
    fn a_passed_deadline_and_a_set_flag_stop_the_fit() {
        let limit = Duration::ZERO;
        assert_eq!(
            Budget::within(limit).check(),
            Err(OutOfBudget::Deadline { limit })
        );
        let flag = Arc::new(AtomicBool::new(false));
        let budget = Budget::within(Duration::from_secs(3600)).cancelled_by(flag.clone());
        assert_eq!(budget.check(), Ok(()));
        flag.store(true, Ordering::Relaxed);
        assert_eq!(budget.check(), Err(OutOfBudget::Cancelled));
    }
}
