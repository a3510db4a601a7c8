//! Which view `auto` shows, from the vehicle signals over time. Pure and time-driven: every
//! function takes the time it is asked about (an `Instant` the caller supplies — the capture
//! instant of a frame, or a test's own clock); nothing here reads a clock.
//!
//! Rules, in order: reverse on → the reverse view; a manual override in force → its view; hazard
//! on (or both turn lamps on) → the default view (both lamps blink: not a turn); one turn signal
//! on → that side's blind-spot view; optionally, the vehicle's own blind-spot warning for a side
//! → that side; else the default view — with the reason `signal_timeout` when a mapped turn,
//! hazard or reverse signal is unknown. A lamp signal counts as on through its blinker's off
//! phase: for `blink_hold` after it was last seen on. A signal not heard for `timeout` is unknown
//! (never on). A signal the mapping does not have is `NotMapped`: never on, never unknown, so it
//! never causes `signal_timeout` (a vehicle without a hazard switch on this bus: both lamps on
//! count as hazard).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::mapping::Observation;

/// A vehicle signal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Signal {
    /// Left turn signal.
    TurnLeft,
    /// Right turn signal.
    TurnRight,
    /// Hazard lights.
    Hazard,
    /// Reverse gear.
    Reverse,
    /// The vehicle's own blind-spot warning, left.
    BlindSpotLeft,
    /// The vehicle's own blind-spot warning, right.
    BlindSpotRight,
    /// Vehicle speed (a number, not a flag).
    Speed,
}

const FLAGS: [Signal; 6] = [
    Signal::TurnLeft,
    Signal::TurnRight,
    Signal::Hazard,
    Signal::Reverse,
    Signal::BlindSpotLeft,
    Signal::BlindSpotRight,
];

impl Signal {
    /// Config keys, in order.
    pub const KEYS: [&'static str; 7] =
        ["turn_left", "turn_right", "hazard", "reverse", "blind_spot_left", "blind_spot_right", "speed"];

    /// The config key.
    pub fn key(self) -> &'static str {
        Self::KEYS[self as usize]
    }

    /// The signal of a config key.
    pub fn from_key(k: &str) -> Option<Self> {
        FLAGS.into_iter().chain([Signal::Speed]).find(|s| s.key() == k)
    }
}

/// On, off, unknown (never heard, or not heard for the time-out), or not mapped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tri {
    /// Not heard (recently enough).
    Unknown,
    /// The mapping has no such signal: nothing will ever say (not the same as unknown).
    NotMapped,
    /// Off.
    Off,
    /// On (for a lamp: or within the blink hold of the last "on").
    On,
}

/// Timing and options.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyConfig {
    /// How long a lamp signal stays on after it was last seen on.
    pub blink_hold: Duration,
    /// A signal not heard for this long is unknown (`None`: never; a scripted input).
    pub timeout: Option<Duration>,
    /// The signals that are blinking lamps (held through the off phase).
    pub lamp: Vec<Signal>,
    /// Show a side while the vehicle's blind-spot warning for it is on.
    pub blind_spot_switch: bool,
    /// Show a side while the camera's own blind-spot monitor warns for it (`[monitor]
    /// switch_view`), after the vehicle's (radar) warning.
    pub camera_switch: bool,
    /// The flags the vehicle provides (the `[can]` mapping's); the others are `NotMapped`.
    pub mapped: Vec<Signal>,
}

/// The flags whose being unknown means the view may be wrong (`signal_timeout`), when mapped.
pub const VIEW_SIGNALS: [Signal; 4] = [Signal::TurnLeft, Signal::TurnRight, Signal::Hazard, Signal::Reverse];

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig {
            blink_hold: Duration::from_millis(800),
            timeout: None,
            lamp: vec![Signal::TurnLeft, Signal::TurnRight],
            blind_spot_switch: false,
            camera_switch: false,
            mapped: FLAGS.to_vec(),
        }
    }
}

#[derive(Clone, Copy, Debug, Default)]
struct Track {
    on: bool,
    last_on: Option<Instant>,
    heard: Option<Instant>,
}

/// The signals' states at one instant.
#[derive(Clone, Debug, PartialEq)]
pub struct States {
    /// Each flag, in `Signal` order (turn left, turn right, hazard, reverse, blind spot left/right).
    pub flags: [Tri; 6],
    /// Last speed heard within the time-out.
    pub speed: Option<f64>,
    /// The camera's own blind-spot monitor warns for the left, the right side (set by the
    /// service from its monitor, not from CAN; false otherwise).
    pub camera_warns: [bool; 2],
}

impl States {
    /// One flag's state.
    pub fn get(&self, s: Signal) -> Tri {
        FLAGS.iter().position(|&f| f == s).map_or(Tri::NotMapped, |i| self.flags[i])
    }
}

/// Queued observations beyond which the oldest are applied without being asked.
const MAX_PENDING: usize = 4096;

/// Observations in, states out. Observations are queued with their arrival instant and applied
/// when a later instant is asked about, so a decision at `t` uses exactly what arrived by `t`
/// (a frame captured at `t` shows what the bus said before `t`, nothing after).
#[derive(Clone, Debug)]
pub struct Tracker {
    cfg: PolicyConfig,
    tracks: [Track; 6],
    speed: Option<(f64, Instant)>,
    pending: VecDeque<(Instant, Observation)>,
    applied_to: Option<Instant>,
}

impl Tracker {
    /// Nothing heard yet.
    pub fn new(cfg: PolicyConfig) -> Self {
        Tracker {
            cfg,
            tracks: [Track::default(); 6],
            speed: None,
            pending: VecDeque::new(),
            applied_to: None,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &PolicyConfig {
        &self.cfg
    }

    /// Queues an observation that arrived at `at` (arrival order; an earlier `at` than the last
    /// queued one is inserted in order).
    pub fn push(&mut self, at: Instant, obs: Observation) {
        // Nobody asking (no capture) must not grow the queue without bound: apply the oldest.
        if self.pending.len() >= MAX_PENDING {
            if let Some(&(t, _)) = self.pending.get(MAX_PENDING / 2) {
                self.advance(t);
            }
        }
        let pos = self.pending.iter().rposition(|(t, _)| *t <= at).map_or(0, |p| p + 1);
        self.pending.insert(pos, (at, obs));
    }

    /// Applies what arrived by `t`.
    pub fn advance(&mut self, t: Instant) {
        while self.pending.front().is_some_and(|(at, _)| *at <= t) {
            let Some((at, obs)) = self.pending.pop_front() else { break };
            match obs {
                Observation::Speed(v) => self.speed = Some((v, at)),
                Observation::Flag(s, on) => {
                    if let Some(i) = FLAGS.iter().position(|&f| f == s) {
                        let tr = &mut self.tracks[i];
                        tr.on = on;
                        tr.heard = Some(at);
                        if on {
                            tr.last_on = Some(at);
                        }
                    }
                }
            }
        }
        self.applied_to = Some(self.applied_to.map_or(t, |a| a.max(t)));
    }

    fn fresh(&self, heard: Option<Instant>, t: Instant) -> bool {
        match (heard, self.cfg.timeout) {
            (None, _) => false,
            (Some(_), None) => true,
            (Some(h), Some(to)) => t.saturating_duration_since(h) <= to,
        }
    }

    /// The states at `t` from what has been applied (call `advance(t)` first).
    pub fn states(&self, t: Instant) -> States {
        let mut flags = [Tri::Unknown; 6];
        for (i, tr) in self.tracks.iter().enumerate() {
            if !self.cfg.mapped.contains(&FLAGS[i]) {
                flags[i] = Tri::NotMapped;
                continue;
            }
            if !self.fresh(tr.heard, t) {
                continue;
            }
            let held = self.cfg.lamp.contains(&FLAGS[i])
                && tr.last_on.is_some_and(|l| t.saturating_duration_since(l) <= self.cfg.blink_hold);
            flags[i] = if tr.on || held { Tri::On } else { Tri::Off };
        }
        let speed = self.speed.filter(|(_, at)| self.fresh(Some(*at), t)).map(|(v, _)| v);
        States { flags, speed, camera_warns: [false; 2] }
    }

    /// The first instant after `after` and by `t` at which the states may have changed: the
    /// arrival of an applied observation, or a time-out or blink hold running out (`None` if
    /// there is none). A state that changes without a frame (a hold's or time-out's expiry) is
    /// noticed at the next instant asked about; with `after` = the previous instant asked about,
    /// this is when the change became due. (A signal is still fresh or held at the expiry instant
    /// itself and changes just after it, so an expiry at `after` counts; an arrival at `after`
    /// was already applied then.)
    pub fn first_event_in(&self, after: Option<Instant>, t: Instant) -> Option<Instant> {
        let mut first: Option<Instant> = None;
        let mut add = |e: Instant, expiry: bool| {
            let since = after.is_none_or(|a| e > a || (expiry && e == a));
            if e <= t && since && first.is_none_or(|f| e < f) {
                first = Some(e);
            }
        };
        for (i, tr) in self.tracks.iter().enumerate() {
            if !self.cfg.mapped.contains(&FLAGS[i]) {
                continue;
            }
            if let Some(h) = tr.heard {
                add(h, false);
                if let Some(to) = self.cfg.timeout {
                    add(h + to, true);
                }
            }
            if let Some(l) = tr.last_on.filter(|_| self.cfg.lamp.contains(&FLAGS[i]) && !tr.on) {
                add(l + self.cfg.blink_hold, true);
            }
        }
        if let Some((_, at)) = self.speed {
            add(at, false);
            if let Some(to) = self.cfg.timeout {
                add(at + to, true);
            }
        }
        first
    }

    /// `advance(t)` then `states(t)`.
    pub fn at(&mut self, t: Instant) -> States {
        self.advance(t);
        self.states(t)
    }

    /// The mapped turn, hazard and reverse signals that are unknown at `t` (never heard, or not
    /// heard for the time-out).
    pub fn unknown(&self, t: Instant) -> Vec<Signal> {
        let s = self.states(t);
        VIEW_SIGNALS.into_iter().filter(|&f| s.get(f) == Tri::Unknown).collect()
    }
}

/// The views the policy chooses between.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Views {
    /// Nothing selected.
    pub default: String,
    /// Left turn / left blind-spot warning.
    pub left: String,
    /// Right turn / right blind-spot warning.
    pub right: String,
    /// Reverse gear.
    pub reverse: String,
}

/// A manual selection until an instant.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Override {
    /// The view.
    pub view: String,
    /// When it ends (monotonic).
    pub until: Instant,
    /// The same on the wall clock (for clients).
    pub until_unix_ns: u64,
}

/// Why a view is shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reason {
    /// Reverse gear.
    Reverse,
    /// A manual override.
    Override,
    /// Hazard lights (or both lamps): the default view.
    Hazard,
    /// Left turn signal.
    TurnLeft,
    /// Right turn signal.
    TurnRight,
    /// The vehicle's left blind-spot warning.
    BlindSpotLeft,
    /// The vehicle's right blind-spot warning.
    BlindSpotRight,
    /// The camera's own monitor warns for the left side.
    CameraBlindSpotLeft,
    /// The camera's own monitor warns for the right side.
    CameraBlindSpotRight,
    /// A mapped turn, hazard or reverse signal is unknown: the default view.
    SignalTimeout,
    /// Nothing selected.
    Default,
}

impl Reason {
    /// As frames and vehicle states report it.
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::Reverse => "reverse",
            Reason::Override => "override",
            Reason::Hazard => "hazard",
            Reason::TurnLeft => "turn_left",
            Reason::TurnRight => "turn_right",
            Reason::BlindSpotLeft => "blind_spot_left",
            Reason::BlindSpotRight => "blind_spot_right",
            Reason::CameraBlindSpotLeft => "camera_blind_spot_left",
            Reason::CameraBlindSpotRight => "camera_blind_spot_right",
            Reason::SignalTimeout => "signal_timeout",
            Reason::Default => "default",
        }
    }
}

/// The view and its reason, from the states, an override and the time.
pub fn decide(
    s: &States,
    ovr: Option<&Override>,
    views: &Views,
    cfg: &PolicyConfig,
    t: Instant,
) -> (String, Reason) {
    let on = |f: Signal| s.get(f) == Tri::On;
    if on(Signal::Reverse) {
        return (views.reverse.clone(), Reason::Reverse);
    }
    if let Some(o) = ovr.filter(|o| o.until > t) {
        return (o.view.clone(), Reason::Override);
    }
    if on(Signal::Hazard) || (on(Signal::TurnLeft) && on(Signal::TurnRight)) {
        return (views.default.clone(), Reason::Hazard);
    }
    if on(Signal::TurnLeft) {
        return (views.left.clone(), Reason::TurnLeft);
    }
    if on(Signal::TurnRight) {
        return (views.right.clone(), Reason::TurnRight);
    }
    if cfg.blind_spot_switch {
        match (on(Signal::BlindSpotLeft), on(Signal::BlindSpotRight)) {
            (true, false) => return (views.left.clone(), Reason::BlindSpotLeft),
            (false, true) => return (views.right.clone(), Reason::BlindSpotRight),
            _ => {}
        }
    }
    if cfg.camera_switch {
        match s.camera_warns {
            [true, false] => return (views.left.clone(), Reason::CameraBlindSpotLeft),
            [false, true] => return (views.right.clone(), Reason::CameraBlindSpotRight),
            _ => {}
        }
    }
    // `NotMapped` is not `Unknown`: a signal the vehicle does not have never times out.
    if cfg.timeout.is_some() && VIEW_SIGNALS.iter().any(|&f| s.get(f) == Tri::Unknown) {
        return (views.default.clone(), Reason::SignalTimeout);
    }
    (views.default.clone(), Reason::Default)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn views() -> Views {
        Views { default: "pano".into(), left: "left".into(), right: "right".into(), reverse: "rev".into() }
    }

    fn cfg() -> PolicyConfig {
        PolicyConfig { timeout: Some(Duration::from_millis(1000)), ..PolicyConfig::default() }
    }

    fn ms(t0: Instant, m: u64) -> Instant {
        t0 + Duration::from_millis(m)
    }

    fn all_off(tr: &mut Tracker, at: Instant) {
        for f in [Signal::TurnLeft, Signal::TurnRight, Signal::Hazard, Signal::Reverse] {
            tr.push(at, Observation::Flag(f, false));
        }
    }

    #[test]
    fn the_cameras_warning_switches_only_when_asked_and_after_the_turn_signals() {
        let t0 = Instant::now();
        let mut tr = Tracker::new(cfg());
        all_off(&mut tr, t0);
        let mut s = tr.at(t0);
        s.camera_warns = [true, false];
        let v = views();
        assert_eq!(decide(&s, None, &v, &cfg(), t0).1, Reason::Default, "switch_view off");
        let on = PolicyConfig { camera_switch: true, ..cfg() };
        assert_eq!(decide(&s, None, &v, &on, t0), ("left".into(), Reason::CameraBlindSpotLeft));
        s.camera_warns = [false, true];
        assert_eq!(decide(&s, None, &v, &on, t0), ("right".into(), Reason::CameraBlindSpotRight));
        // Both sides: neither is chosen.
        s.camera_warns = [true, true];
        assert_eq!(decide(&s, None, &v, &on, t0).1, Reason::Default);
        // A turn signal comes first.
        tr.push(t0, Observation::Flag(Signal::TurnRight, true));
        let mut s = tr.at(t0);
        s.camera_warns = [true, false];
        assert_eq!(decide(&s, None, &v, &on, t0).1, Reason::TurnRight);
    }

    #[test]
    fn a_blinking_lamp_holds_through_its_off_phase_then_lets_go() {
        let t0 = Instant::now();
        let mut tr = Tracker::new(cfg());
        all_off(&mut tr, t0);
        // 1.5 Hz blinker: on 333 ms, off 333 ms, frames every 100 ms; three cycles.
        for k in 0..20u64 {
            let t = k * 100;
            let lamp = (t % 666) < 333 && t < 2000;
            tr.push(ms(t0, 100 + t), Observation::Flag(Signal::TurnLeft, lamp));
            for f in [Signal::TurnRight, Signal::Hazard, Signal::Reverse] {
                tr.push(ms(t0, 100 + t), Observation::Flag(f, false));
            }
        }
        let v = views();
        let mut tr2 = tr.clone();
        let mut seen = Vec::new();
        for m in (0..2000).step_by(10) {
            let t = ms(t0, m);
            let (view, r) = decide(&tr.at(t), None, &v, &cfg(), t);
            if seen.last() != Some(&(view.clone(), r)) {
                seen.push((view, r));
            }
        }
        assert_eq!(
            seen,
            [("pano".to_string(), Reason::Default), ("left".to_string(), Reason::TurnLeft)],
            "no flicker back to default in the off phases"
        );
        // Last "on" frame at 100 + 1600 ms... off from 1700 ms: held until 1600+100+800.
        let t = ms(t0, 2450);
        assert_eq!(decide(&tr.at(t), None, &v, &cfg(), t).1, Reason::TurnLeft);
        let t = ms(t0, 2600);
        assert_eq!(decide(&tr.at(t), None, &v, &cfg(), t).1, Reason::Default);
        // When each change became due, asked at irregular instants (a late capture): the first
        // "on" frame's arrival (100 ms), the hold's end (2500 ms) — never the instant asked.
        let mut prev: Option<Instant> = None;
        let mut last = ("pano".to_string(), Reason::Default);
        let mut due = Vec::new();
        for m in [0, 50, 130, 700, 1333, 1690, 2460, 2500, 2577, 3000] {
            let t = ms(t0, m);
            let d = decide(&tr2.at(t), None, &v, &cfg(), t);
            if d != last {
                due.push((d.1, tr2.first_event_in(prev, t).map(|e| (e - t0).as_millis())));
                last = d;
            }
            prev = Some(t);
        }
        assert_eq!(
            due,
            [(Reason::TurnLeft, Some(100)), (Reason::Default, Some(2500))],
            "the first decision saw the 0 ms frames; the hold ran out at 1700 + 800 ms"
        );
        // The time-out: nothing heard since 100 + 1900 ms, so unknown just after 3000 ms.
        let t = ms(t0, 3180);
        assert_eq!(decide(&tr2.at(t), None, &v, &cfg(), t).1, Reason::SignalTimeout);
        assert_eq!(tr2.first_event_in(prev, t).map(|e| (e - t0).as_millis()), Some(3000));
    }

    #[test]
    fn silence_makes_signals_unknown_and_reports_it() {
        let t0 = Instant::now();
        let mut tr = Tracker::new(PolicyConfig { lamp: vec![], ..cfg() });
        all_off(&mut tr, t0);
        tr.push(ms(t0, 10), Observation::Flag(Signal::TurnLeft, true));
        let t = ms(t0, 900);
        assert_eq!(decide(&tr.at(t), None, &views(), tr.config(), t).1, Reason::TurnLeft);
        let t = ms(t0, 1011);
        let s = tr.at(t);
        assert_eq!(s.get(Signal::TurnLeft), Tri::Unknown);
        assert_eq!(decide(&s, None, &views(), tr.config(), t), ("pano".into(), Reason::SignalTimeout));
        assert_eq!(tr.unknown(t), [Signal::TurnLeft, Signal::TurnRight, Signal::Hazard, Signal::Reverse]);
    }

    #[test]
    fn priorities_reverse_override_hazard_turn() {
        let t0 = Instant::now();
        let c = cfg();
        let mut tr = Tracker::new(c.clone());
        all_off(&mut tr, t0);
        tr.push(ms(t0, 1), Observation::Flag(Signal::TurnLeft, true));
        tr.push(ms(t0, 1), Observation::Flag(Signal::TurnRight, true));
        let t = ms(t0, 5);
        assert_eq!(decide(&tr.at(t), None, &views(), &c, t).1, Reason::Hazard, "both lamps: hazard");
        let o = Override { view: "right".into(), until: ms(t0, 100), until_unix_ns: 0 };
        assert_eq!(decide(&tr.at(t), Some(&o), &views(), &c, t), ("right".into(), Reason::Override));
        let late = ms(t0, 100);
        assert_eq!(decide(&tr.at(late), Some(&o), &views(), &c, late).1, Reason::Hazard, "expired");
        tr.push(ms(t0, 6), Observation::Flag(Signal::Reverse, true));
        let t = ms(t0, 7);
        assert_eq!(decide(&tr.at(t), Some(&o), &views(), &c, t), ("rev".into(), Reason::Reverse));
    }

    #[test]
    fn a_decision_at_t_ignores_what_arrived_after_t() {
        let t0 = Instant::now();
        let mut tr = Tracker::new(cfg());
        all_off(&mut tr, t0);
        tr.push(ms(t0, 50), Observation::Flag(Signal::Reverse, true));
        let t = ms(t0, 49);
        assert_eq!(decide(&tr.at(t), None, &views(), &cfg(), t).1, Reason::Default);
        let t = ms(t0, 50);
        assert_eq!(decide(&tr.at(t), None, &views(), &cfg(), t).1, Reason::Reverse, "applies at its arrival");
    }
}
