//! What `auto` shows: the vehicle signals (from CAN, or the programmatic input channel the demo
//! script and tests use) through `mirrorview-can`'s time-driven policy, and a manual override with
//! expiry. Priority: reverse, an override in force, hazard (the default view), one turn signal,
//! the vehicle's blind-spot warning (if enabled), the default view.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use mirrorview_can::{Observation, Signal};

/// Gear positions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Gear {
    /// Not known.
    #[default]
    Unknown,
    /// Park.
    Park,
    /// Reverse.
    Reverse,
    /// Neutral.
    Neutral,
    /// Drive.
    Drive,
}

/// The vehicle's state set directly (the demo script, tests, an integration without CAN): each
/// value is taken as is — no blink hold, no time-out.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VehicleInput {
    /// Left turn signal on.
    pub turn_left: bool,
    /// Right turn signal on.
    pub turn_right: bool,
    /// Hazard lights on.
    pub hazard: bool,
    /// Gear.
    pub gear: Gear,
    /// Where it comes from (`scripted`, ...).
    pub source: String,
}

impl VehicleInput {
    /// As policy observations.
    pub(crate) fn observations(&self) -> [Observation; 4] {
        [
            Observation::Flag(Signal::TurnLeft, self.turn_left),
            Observation::Flag(Signal::TurnRight, self.turn_right),
            Observation::Flag(Signal::Hazard, self.hazard),
            Observation::Flag(Signal::Reverse, self.gear == Gear::Reverse),
        ]
    }
}

/// Nanoseconds since the Unix epoch, now.
pub fn unix_ns_now() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// A monotonic instant on the wall clock, ns since the epoch (as far from now as `at` is).
pub fn unix_ns_at(at: Instant) -> u64 {
    let now = Instant::now();
    let ns = unix_ns_now();
    if at <= now {
        ns.saturating_sub((now - at).as_nanos() as u64)
    } else {
        ns.saturating_add((at - now).as_nanos() as u64)
    }
}

/// The wall-clock time `d` from now, ns since the epoch.
pub fn unix_ns_in(d: Duration) -> u64 {
    unix_ns_now().saturating_add(d.as_nanos() as u64)
}

/// `Instant` `d` from now (for overrides).
pub(crate) fn instant_in(d: Duration) -> Instant {
    Instant::now() + d
}
