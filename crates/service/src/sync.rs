//! Locking shared state.

use std::sync::{Mutex, MutexGuard};

/// Locks, recovering from a panicked holder (the data are counters and tables that stay valid).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}
