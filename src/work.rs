//! Cooperative bounds on CPU-heavy work: one deadline and one cancel flag per request.
//!
//! A [`WorkBudget`] is created where a request starts (the HTTP layer) or where a simulation
//! runs, and handed by reference to every phase that can take long (greedy selection, covariance
//! set-up, distance tables, the path search, fit iterations, predict blocks). Each phase calls
//! [`WorkBudget::check`] often enough to stop soon after the deadline passes or the budget is
//! cancelled (the client went away, the request timed out, the server is shutting down).
//! Cloning shares the flag: cancelling any clone cancels them all. This module does no I/O and
//! knows nothing of HTTP.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Why a bounded piece of work stopped before it finished.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Interrupted {
    /// The deadline passed.
    #[error("the deadline passed before the work finished")]
    DeadlineExceeded,
    /// The budget was cancelled (request answered, client gone, shutdown).
    #[error("the work was cancelled")]
    Cancelled,
}

/// A deadline plus a shared cancel flag.
#[derive(Clone, Debug)]
pub struct WorkBudget {
    deadline: Option<Instant>,
    cancelled: Arc<AtomicBool>,
}

impl Default for WorkBudget {
    fn default() -> Self {
        Self::unlimited()
    }
}

impl WorkBudget {
    /// No deadline; stops only when cancelled.
    pub fn unlimited() -> Self {
        Self {
            deadline: None,
            cancelled: Arc::new(AtomicBool::new(false)),
        }
    }

    /// Ends at `deadline`.
    pub fn until(deadline: Instant) -> Self {
        Self {
            deadline: Some(deadline),
            cancelled: Arc::new(AtomicBool::new(false)),
        }
    }

    /// Ends `timeout` from now.
    pub fn within(timeout: Duration) -> Self {
        Self::until(Instant::now() + timeout)
    }

    /// The same flag with a deadline no later than `deadline` (a phase's own, shorter limit).
    pub fn narrowed(&self, deadline: Instant) -> Self {
        Self {
            deadline: Some(self.deadline.map_or(deadline, |d| d.min(deadline))),
            cancelled: self.cancelled.clone(),
        }
    }

    /// The deadline, if any.
    pub fn deadline(&self) -> Option<Instant> {
        self.deadline
    }

    /// Time left before the deadline (`None`: no deadline).
    pub fn remaining(&self) -> Option<Duration> {
        self.deadline
            .map(|d| d.saturating_duration_since(Instant::now()))
    }

    /// Cancels this budget and every clone of it.
    pub fn cancel(&self) {
        self.cancelled.store(true, Ordering::Relaxed);
    }

    /// Whether [`cancel`](Self::cancel) was called.
    pub fn is_cancelled(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed)
    }

    /// `Err` once the budget is cancelled or its deadline has passed.
    pub fn check(&self) -> Result<(), Interrupted> {
        if self.is_cancelled() {
            return Err(Interrupted::Cancelled);
        }
        match self.deadline {
            Some(d) if Instant::now() >= d => Err(Interrupted::DeadlineExceeded),
            _ => Ok(()),
        }
    }

    /// A guard that cancels the budget when dropped (e.g. when a request's future is dropped).
    pub fn cancel_on_drop(&self) -> CancelOnDrop {
        CancelOnDrop(Some(self.clone()))
    }
}

/// Cancels its budget when dropped; [`disarm`](Self::disarm) it once the work has finished.
#[derive(Debug)]
pub struct CancelOnDrop(Option<WorkBudget>);

impl CancelOnDrop {
    /// Lets the guard go without cancelling.
    pub fn disarm(mut self) {
        self.0 = None;
    }
}

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        if let Some(budget) = self.0.take() {
            budget.cancel();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clones_share_the_flag_and_deadlines_narrow() {
        let budget = WorkBudget::unlimited();
        assert!(budget.check().is_ok());
        let clone = budget.clone();
        {
            let _guard = budget.cancel_on_drop();
        }
        assert_eq!(clone.check(), Err(Interrupted::Cancelled));
        let past = WorkBudget::until(Instant::now());
        assert_eq!(past.check(), Err(Interrupted::DeadlineExceeded));
        let later = WorkBudget::within(Duration::from_secs(60));
        let soon = Instant::now() + Duration::from_secs(1);
        assert_eq!(later.narrowed(soon).deadline(), Some(soon));
        later.cancel_on_drop().disarm();
        assert!(later.check().is_ok());
    }
}
