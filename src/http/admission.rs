//! Admission of CPU-heavy work, and cancelling it at shutdown.
//!
//! [`HeavyQueue`] lets at most `--max-concurrent-heavy` heavy operations (fit, plan, large
//! predict or map, a session rebuild) run at once; the others wait in FIFO order at most
//! `--heavy-queue-timeout-ms`, then get a 503 `overloaded` with `Retry-After`. Cheap requests
//! never come here, so they never queue behind heavy work. [`WorkRegistry`] knows the
//! [`WorkBudget`] of every request doing session work, so shutdown can cancel them all; once the
//! server is stopping the queue is closed and new work is refused with 503 `shutting-down`.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use super::error::ApiError;
use crate::work::WorkBudget;

/// The bounded queue for CPU-heavy work.
#[derive(Debug)]
pub struct HeavyQueue {
    permits: Arc<Semaphore>,
    capacity: usize,
    timeout: Duration,
    waiting: AtomicUsize,
    rejected: AtomicU64,
}

/// A turn to run heavy work; the next waiter goes when it is dropped.
#[derive(Debug)]
pub struct HeavyPermit(#[allow(dead_code)] OwnedSemaphorePermit);

impl HeavyQueue {
    pub fn new(capacity: usize, timeout: Duration) -> Self {
        let capacity = capacity.max(1);
        Self {
            permits: Arc::new(Semaphore::new(capacity)),
            capacity,
            timeout,
            waiting: AtomicUsize::new(0),
            rejected: AtomicU64::new(0),
        }
    }

    /// Waits for a turn, at most the queue timeout; 503 `overloaded` (or `shutting-down`) else.
    pub async fn admit(&self) -> Result<HeavyPermit, ApiError> {
        if let Ok(permit) = self.permits.clone().try_acquire_owned() {
            return Ok(HeavyPermit(permit));
        }
        self.waiting.fetch_add(1, Ordering::Relaxed);
        let waited = tokio::time::timeout(self.timeout, self.permits.clone().acquire_owned()).await;
        self.waiting.fetch_sub(1, Ordering::Relaxed);
        match waited {
            Ok(Ok(permit)) => Ok(HeavyPermit(permit)),
            Ok(Err(_closed)) => Err(ApiError::shutting_down()),
            Err(_elapsed) => {
                self.rejected.fetch_add(1, Ordering::Relaxed);
                let retry = self.timeout.as_secs().clamp(1, 60) as u32;
                Err(ApiError::overloaded(
                    format!(
                        "{} CPU-heavy requests are running and this one waited {} ms for a turn \
                         (see --max-concurrent-heavy, --heavy-queue-timeout-ms); retry later",
                        self.capacity,
                        self.timeout.as_millis()
                    ),
                    retry,
                ))
            }
        }
    }

    /// Refuses every waiting and future request (shutdown).
    pub fn close(&self) {
        self.permits.close();
    }

    /// Heavy operations running now.
    pub fn running(&self) -> usize {
        self.capacity
            .saturating_sub(self.permits.available_permits())
    }

    /// Heavy operations waiting for a turn now.
    pub fn waiting(&self) -> usize {
        self.waiting.load(Ordering::Relaxed)
    }

    /// Heavy operations refused with 503 so far.
    pub fn rejected(&self) -> u64 {
        self.rejected.load(Ordering::Relaxed)
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }
}

/// The budgets of the requests doing session work now, cancelled all at once at shutdown.
#[derive(Debug, Default)]
pub struct WorkRegistry {
    next: AtomicU64,
    stopping: AtomicBool,
    budgets: Mutex<HashMap<u64, WorkBudget>>,
}

/// Unregisters its budget when dropped.
#[derive(Debug)]
pub struct Registered<'a> {
    registry: &'a WorkRegistry,
    key: u64,
}

impl WorkRegistry {
    fn budgets(&self) -> std::sync::MutexGuard<'_, HashMap<u64, WorkBudget>> {
        self.budgets
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Tracks `budget` until the guard is dropped; 503 `shutting-down` once stopping.
    pub fn register(&self, budget: &WorkBudget) -> Result<Registered<'_>, ApiError> {
        let key = self.next.fetch_add(1, Ordering::Relaxed);
        let mut budgets = self.budgets();
        // Checked under the lock, so `cancel_all` cannot miss a budget registered meanwhile.
        if self.stopping.load(Ordering::SeqCst) {
            return Err(ApiError::shutting_down());
        }
        budgets.insert(key, budget.clone());
        Ok(Registered {
            registry: self,
            key,
        })
    }

    /// Marks the server as stopping (new work is refused).
    pub fn stop_accepting(&self) {
        let _budgets = self.budgets();
        self.stopping.store(true, Ordering::SeqCst);
    }

    /// Cancels every registered budget; returns how many there were.
    pub fn cancel_all(&self) -> usize {
        let budgets = self.budgets();
        self.stopping.store(true, Ordering::SeqCst);
        for budget in budgets.values() {
            budget.cancel();
        }
        budgets.len()
    }

    pub fn is_stopping(&self) -> bool {
        self.stopping.load(Ordering::SeqCst)
    }

    /// Requests doing session work now.
    #[cfg(test)]
    pub fn active(&self) -> usize {
        self.budgets().len()
    }
}

impl Drop for Registered<'_> {
    fn drop(&mut self) {
        self.registry.budgets().remove(&self.key);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_full_queue_answers_503_with_retry_after_and_close_refuses() {
        let queue = HeavyQueue::new(1, Duration::from_millis(20));
        let first = queue.admit().await.expect("a free turn");
        assert_eq!(queue.running(), 1);
        let refused = queue.admit().await.expect_err("no turn within 20 ms");
        assert_eq!(refused.status.as_u16(), 503);
        assert_eq!(refused.slug, "overloaded");
        assert_eq!(refused.retry_after, Some(1));
        assert_eq!(queue.rejected(), 1);
        drop(first);
        let second = queue.admit().await.expect("the turn came back");
        drop(second);
        queue.close();
        assert_eq!(queue.admit().await.unwrap_err().slug, "shutting-down");
    }

    #[test]
    fn cancel_all_reaches_registered_budgets_and_refuses_new_ones() {
        let registry = WorkRegistry::default();
        let budget = WorkBudget::unlimited();
        let guard = registry.register(&budget).expect("registered");
        let done = WorkBudget::unlimited();
        drop(registry.register(&done).expect("registered"));
        assert_eq!(registry.active(), 1);
        assert_eq!(registry.cancel_all(), 1);
        assert!(budget.is_cancelled());
        assert!(!done.is_cancelled());
        drop(guard);
        assert_eq!(registry.active(), 0);
        assert_eq!(
            registry
                .register(&WorkBudget::unlimited())
                .unwrap_err()
                .slug,
            "shutting-down"
        );
    }
}
