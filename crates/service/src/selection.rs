//! What `auto` shows: the vehicle's state (one input channel) and a manual override with expiry.
//! Priority: reverse gear, then an override in force, then a single turn signal (hazard — both —
//! means the default), then the default view.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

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

/// The vehicle's state as the input channel reports it.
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
    /// Where it comes from (`scripted`, `can:vcan0`, ...).
    pub source: String,
}

/// A manual override.
#[derive(Clone, Debug, PartialEq)]
pub struct Override {
    /// The view.
    pub view: String,
    /// Monotonic expiry.
    pub until: Instant,
    /// Wall-clock expiry (ns since the epoch), for clients.
    pub until_unix_ns: u64,
}

/// View names the policy chooses among.
#[derive(Clone, Debug, PartialEq)]
pub struct Policy {
    /// When nothing is selected.
    pub default_view: String,
    /// Left turn.
    pub left_view: String,
    /// Right turn.
    pub right_view: String,
    /// Reverse gear.
    pub reverse_view: String,
}

impl Policy {
    /// The active view and why, at `now`.
    pub fn select(
        &self,
        input: &VehicleInput,
        ovr: Option<&Override>,
        now: Instant,
    ) -> (String, &'static str) {
        if input.gear == Gear::Reverse {
            return (self.reverse_view.clone(), "reverse");
        }
        if let Some(o) = ovr.filter(|o| o.until > now) {
            return (o.view.clone(), "override");
        }
        if input.hazard || (input.turn_left && input.turn_right) {
            return (self.default_view.clone(), "hazard");
        }
        if input.turn_left {
            return (self.left_view.clone(), "turn_left");
        }
        if input.turn_right {
            return (self.right_view.clone(), "turn_right");
        }
        (self.default_view.clone(), "default")
    }
}

/// Nanoseconds since the Unix epoch, now.
pub fn unix_ns_now() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// The wall-clock time `d` from now, ns since the epoch.
pub fn unix_ns_in(d: Duration) -> u64 {
    unix_ns_now().saturating_add(d.as_nanos() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy() -> Policy {
        Policy {
            default_view: "p".into(),
            left_view: "l".into(),
            right_view: "r".into(),
            reverse_view: "g".into(),
        }
    }

    #[test]
    fn priorities() {
        let p = policy();
        let now = Instant::now();
        let i = |l, r, h, g| VehicleInput {
            turn_left: l,
            turn_right: r,
            hazard: h,
            gear: g,
            source: String::new(),
        };
        assert_eq!(p.select(&i(false, false, false, Gear::Drive), None, now), ("p".into(), "default"));
        assert_eq!(p.select(&i(true, false, false, Gear::Drive), None, now), ("l".into(), "turn_left"));
        assert_eq!(p.select(&i(false, true, false, Gear::Drive), None, now), ("r".into(), "turn_right"));
        assert_eq!(p.select(&i(true, true, false, Gear::Drive), None, now), ("p".into(), "hazard"));
        assert_eq!(p.select(&i(true, false, true, Gear::Drive), None, now), ("p".into(), "hazard"));
        assert_eq!(p.select(&i(true, false, false, Gear::Reverse), None, now), ("g".into(), "reverse"));
        let o = Override { view: "x".into(), until: now + Duration::from_secs(5), until_unix_ns: 0 };
        assert_eq!(p.select(&i(true, false, false, Gear::Drive), Some(&o), now), ("x".into(), "override"));
        assert_eq!(p.select(&i(false, false, false, Gear::Reverse), Some(&o), now), ("g".into(), "reverse"));
        // Expired.
        assert_eq!(
            p.select(&i(false, false, false, Gear::Drive), Some(&o), now + Duration::from_secs(6)),
            ("p".into(), "default")
        );
    }
}
