//! The per-side warning state with hysteresis — the sans-IO state machine: it is fed what one
//! frame showed (or that no frame came) with the frame's time, and answers with the state. No
//! clock, no I/O: the same inputs give the same states, so tests drive it frame by frame.
//!
//! ```text
//!                  sees ≥ RECOVER_FRAMES frames in a row
//!   unavailable ───────────────────────────────────────▶ clear ◀──▶ occupied / closing
//!        ▲  cannot see (no signal, frozen, dark, …)          │          │ turn signal on
//!        └───────────────────────────── any state ◀──────────┘          ▼
//!                                                                     alert
//! ```
//! `occupied` holds [`RELEASE_S`] after the last frame that showed a vehicle in the zone,
//! `closing` [`CLOSING_RELEASE_S`]; `alert` is `occupied` or `closing` while that side's turn
//! signal is on. A blind monitor never says `clear`: every frame the detector could not run on
//! is `unavailable`, and leaving it needs [`RECOVER_FRAMES`] good frames in a row.

/// Hold of `occupied` after the vehicle was last seen in the zone (s).
pub const RELEASE_S: f64 = 0.2;
/// Hold of `closing` (s).
pub const CLOSING_RELEASE_S: f64 = 0.5;
/// Good frames in a row before an unavailable side says anything else.
pub const RECOVER_FRAMES: u32 = 3;

/// A side's state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum State {
    /// Seen, nothing in the zones.
    Clear,
    /// A vehicle in the blind-spot zone.
    Occupied,
    /// A vehicle in the closing zone within the time-to-contact limit.
    Closing,
    /// Occupied or closing while this side's turn signal is on.
    Alert,
    /// The monitor cannot see this side: it says nothing about it.
    Unavailable,
}

impl State {
    /// `"clear"`, `"occupied"`, …
    pub fn name(self) -> &'static str {
        match self {
            State::Clear => "clear",
            State::Occupied => "occupied",
            State::Closing => "closing",
            State::Alert => "alert",
            State::Unavailable => "unavailable",
        }
    }

    /// Whether the driver should be warned (occupied, closing or alert).
    pub fn warns(self) -> bool {
        matches!(self, State::Occupied | State::Closing | State::Alert)
    }
}

/// What one frame showed on one side.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Seen {
    /// The detector ran: whether a confirmed vehicle is in the blind-spot zone, whether one is
    /// closing.
    Ran {
        /// A vehicle in the blind-spot zone.
        occupied: bool,
        /// A vehicle closing within the limit.
        closing: bool,
    },
    /// It could not.
    Blind,
}

/// The state machine of one side.
#[derive(Clone, Debug, Default)]
pub struct SideState {
    last_occupied_s: Option<f64>,
    last_closing_s: Option<f64>,
    good_frames: u32,
}

impl SideState {
    /// Feeds one frame at `t_s`; `turn_on` is this side's turn signal. Returns the new state.
    pub fn step(&mut self, t_s: f64, seen: Seen, turn_on: bool) -> State {
        match seen {
            Seen::Blind => {
                *self = SideState::default();
                State::Unavailable
            }
            Seen::Ran { occupied, closing } => {
                self.good_frames = self.good_frames.saturating_add(1);
                if occupied {
                    self.last_occupied_s = Some(t_s);
                }
                if closing {
                    self.last_closing_s = Some(t_s);
                }
                if self.good_frames < RECOVER_FRAMES {
                    return State::Unavailable;
                }
                let held = |last: Option<f64>, hold: f64| last.is_some_and(|l| t_s - l <= hold);
                let occ = held(self.last_occupied_s, RELEASE_S);
                let clo = held(self.last_closing_s, CLOSING_RELEASE_S);
                match (occ, clo, turn_on) {
                    (true, _, true) | (_, true, true) => State::Alert,
                    (true, _, false) => State::Occupied,
                    (false, true, false) => State::Closing,
                    (false, false, _) => State::Clear,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RAN: Seen = Seen::Ran { occupied: false, closing: false };
    const OCC: Seen = Seen::Ran { occupied: true, closing: false };

    #[test]
    fn never_clear_before_it_has_seen() {
        let mut s = SideState::default();
        assert_eq!(s.step(0.0, RAN, false), State::Unavailable);
        assert_eq!(s.step(0.033, RAN, false), State::Unavailable);
        assert_eq!(s.step(0.067, RAN, false), State::Clear);
        // One blind frame, and it starts over.
        assert_eq!(s.step(0.1, Seen::Blind, false), State::Unavailable);
        assert_eq!(s.step(0.133, RAN, false), State::Unavailable);
    }

    #[test]
    fn occupied_holds_then_releases_and_alerts_with_the_turn_signal() {
        let mut s = SideState::default();
        for k in 0..3 {
            s.step(f64::from(k) * 0.1, RAN, false);
        }
        assert_eq!(s.step(0.3, OCC, false), State::Occupied);
        assert_eq!(s.step(0.4, RAN, false), State::Occupied);
        assert_eq!(s.step(0.5, RAN, true), State::Alert);
        // 0.3 + RELEASE_S = 0.5: released after.
        assert_eq!(s.step(0.51, RAN, true), State::Clear);
        assert_eq!(s.step(0.6, Seen::Ran { occupied: false, closing: true }, false), State::Closing);
        assert_eq!(s.step(0.7, OCC, false), State::Occupied);
        // Closing holds CLOSING_RELEASE_S after 0.6 once occupied has released (0.7 + 0.2).
        assert_eq!(s.step(1.0, RAN, false), State::Closing);
        assert_eq!(s.step(1.11, RAN, false), State::Clear);
    }
}
