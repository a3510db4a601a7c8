//! Rate-limited warnings: a flood of bad frames or drops says so now and then, not per frame.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Lets one call through per `every`, counting the ones it held back.
#[derive(Debug)]
pub struct Throttle {
    every: Duration,
    last: Mutex<Option<Instant>>,
    held: AtomicU64,
}

impl Throttle {
    /// At most one call per `every`.
    pub fn new(every: Duration) -> Self {
        Throttle { every, last: Mutex::new(None), held: AtomicU64::new(0) }
    }

    /// Calls `log(held back since the last call)` if `every` has passed since the last call
    /// (or this is the first); otherwise counts it as held back. Returns whether it called.
    pub fn warn(&self, log: impl FnOnce(u64)) -> bool {
        let now = Instant::now();
        let mut last = self.last.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if last.is_some_and(|l| now.duration_since(l) < self.every) {
            self.held.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        *last = Some(now);
        drop(last);
        log(self.held.swap(0, Ordering::Relaxed));
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_call_per_period_and_the_rest_counted() {
        let t = Throttle::new(Duration::from_secs(3600));
        let mut calls = Vec::new();
        for _ in 0..5 {
            t.warn(|held| calls.push(held));
        }
        assert_eq!(calls, [0], "only the first within the period");
        let t = Throttle::new(Duration::ZERO);
        t.warn(|_| {});
        assert!(t.warn(|held| assert_eq!(held, 0)), "a zero period lets every call through");
    }
}
