//! The vehicle side of `auto`: the signals (CAN observations, or the programmatic input channel)
//! in one tracker per unit, the manual override, the decision for each captured frame, and the
//! published `VehicleState`. Lock order: `vehicle` → `override_` → the CAN bus's → the watch's
//! own (docs/ARCHITECTURE.md).

use std::sync::atomic::Ordering;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use mirrorview_can::{
    decide, Observation, Override, PolicyConfig, Reason, Signal, States, Tracker, Tri, Views,
};
use tokio::sync::watch;

use crate::proto;
use crate::selection::{unix_ns_at, unix_ns_now, Gear, VehicleInput};
use crate::stats::{reason_code, CanCounters};
use crate::sync::lock;

/// The vehicle signals and what decided the view.
struct Vehicle {
    /// One tracker per unit, each fed every observation and advanced only to its own unit's
    /// capture instants: the two cameras' captures interleave, and a unit deciding for a frame
    /// captured at `t` must not see CAN frames that arrived after `t` because the other unit
    /// captured later. (The RPC paths and the per-frame "as of this CAN frame" decision use
    /// `latest`.)
    trackers: Vec<Tracker>,
    /// Every observation applied as it arrives: the decision "as of the newest CAN frame" and
    /// the RPC paths' "now", in O(1) per frame (cloning a unit's tracker with its queue per
    /// frame made a flood outrun the decoder).
    latest: Tracker,
    /// "none", "scripted", "can:socketcan:vcan0".
    source: String,
    /// Gear from the input channel (CAN only says whether reverse is on).
    gear: Gear,
    /// The unit of the speed (the DBC signal's), empty when no speed is mapped.
    speed_unit: String,
    /// The decision as of the last CAN frame, to see which frame changed it.
    decided: Option<(String, Reason)>,
    decided_unix_ns: u64,
    decided_by: String,
    /// The instant the published vehicle state was decided for: a decision for an earlier
    /// instant (the other unit's older capture) is not published over a newer one.
    published_for: Option<Instant>,
}

/// Signals, override and decisions, shared by the capture threads, the CAN task and the RPCs.
pub(crate) struct VehicleHub {
    vehicle: Mutex<Vehicle>,
    override_: Mutex<Option<Override>>,
    views: Views,
    default_override: Duration,
    tx: watch::Sender<proto::VehicleState>,
    can: CanCounters,
    /// The camera monitor's states (left, right), innermost lock (after `vehicle`).
    camera: Mutex<[proto::MonitorState; 2]>,
}

fn tri(t: Tri) -> i32 {
    (match t {
        Tri::Unknown => proto::SignalState::Unknown,
        Tri::Off => proto::SignalState::Off,
        Tri::On => proto::SignalState::On,
        Tri::NotMapped => proto::SignalState::NotMapped,
    }) as i32
}

/// `Gear` → wire enum.
pub(crate) fn proto_from_gear(g: Gear) -> proto::Gear {
    match g {
        Gear::Unknown => proto::Gear::Unknown,
        Gear::Park => proto::Gear::Park,
        Gear::Reverse => proto::Gear::Reverse,
        Gear::Neutral => proto::Gear::Neutral,
        Gear::Drive => proto::Gear::Drive,
    }
}

impl VehicleHub {
    /// `units` trackers under `policy`, `auto` choosing among `views`; an override without a
    /// duration lasts `default_override`.
    pub fn new(units: usize, views: Views, policy: PolicyConfig, default_override: Duration) -> Self {
        let initial = proto::VehicleState {
            active_view: views.default.clone(),
            reason: "default".into(),
            source: "none".into(),
            unix_ns: unix_ns_now(),
            changed_unix_ns: unix_ns_now(),
            ..Default::default()
        };
        VehicleHub {
            vehicle: Mutex::new(Vehicle {
                trackers: vec![Tracker::new(policy.clone()); units.max(1)],
                latest: Tracker::new(policy),
                source: "none".into(),
                gear: Gear::Unknown,
                speed_unit: String::new(),
                decided: None,
                decided_unix_ns: 0,
                decided_by: String::new(),
                published_for: None,
            }),
            override_: Mutex::new(None),
            views,
            default_override,
            tx: watch::channel(initial).0,
            can: CanCounters::default(),
            camera: Mutex::new([proto::MonitorState::Unavailable; 2]),
        }
    }

    /// The views `auto` chooses among.
    pub fn views(&self) -> &Views {
        &self.views
    }

    /// How long an override without a duration lasts.
    pub fn default_override(&self) -> Duration {
        self.default_override
    }

    /// The CAN link's counters.
    pub fn can(&self) -> &CanCounters {
        &self.can
    }

    /// The published vehicle state, now.
    pub fn state(&self) -> proto::VehicleState {
        self.tx.borrow().clone()
    }

    /// Follows the published vehicle state.
    pub fn watch(&self) -> watch::Receiver<proto::VehicleState> {
        self.tx.subscribe()
    }

    /// The camera monitor's states changed: decide again (its warnings may switch `auto`) and
    /// publish them.
    pub fn set_camera(&self, states: [proto::MonitorState; 2]) {
        let changed = {
            let mut c = lock(&self.camera);
            let changed = *c != states;
            *c = states;
            changed
        };
        if changed {
            self.active_now();
        }
    }

    /// What the monitor of `unit` needs from the vehicle for a frame captured at `t`: the turn
    /// signals (on = held on; hazard counts as both) and the speed in m/s (the speed signal in
    /// its DBC unit, converted; none when the unit is not km/h, m/s or mph).
    pub fn monitor_input(&self, unit: usize, t: Instant) -> mirrorview_monitor::Vehicle {
        let v = lock(&self.vehicle);
        let Some(tr) = v.trackers.get(unit) else { return Default::default() };
        let s = tr.states(t);
        let on = |f: Signal| s.get(f) == Tri::On;
        // A speed signal is a magnitude: backward in reverse gear.
        let sign = if on(Signal::Reverse) { -1.0 } else { 1.0 };
        mirrorview_monitor::Vehicle {
            speed_mps: s.speed.and_then(|x| crate::monitoring::mps_from(x, &v.speed_unit)).map(|x| sign * x),
            turn_left: on(Signal::TurnLeft) || on(Signal::Hazard),
            turn_right: on(Signal::TurnRight) || on(Signal::Hazard),
        }
    }

    /// The active view and why for a frame captured at `t`: applies the vehicle signals that
    /// arrived by `t` (the capture thread's call; `t` non-decreasing) and publishes the vehicle
    /// state when it changed.
    pub fn active_at(&self, unit: usize, t: Instant) -> (String, &'static str) {
        // CAN frames read before `t` may still be on their way to the decoder: wait for them (at
        // most 5 ms; they take microseconds unless the machine is overloaded).
        // Frames dropped from a full queue (a flood) never reach the decoder: not waited for.
        let deadline = Instant::now() + Duration::from_millis(5);
        while self.can.done.load(Ordering::Acquire) < self.can.handed() && Instant::now() < deadline {
            std::thread::yield_now();
        }
        let mut v = lock(&self.vehicle);
        let after = v.published_for;
        let tracker = &mut v.trackers[unit];
        tracker.advance(t);
        let states = tracker.states(t);
        let due = tracker.first_event_in(after, t).map(|e| (e, unix_ns_at(e)));
        self.decide_and_publish(&mut v, &states, t, due)
    }

    /// The active view and why, now, without consuming queued signals (RPC paths: the capture
    /// thread decides what arrived when).
    pub fn active_now(&self) -> (String, &'static str) {
        let t = Instant::now();
        let mut v = lock(&self.vehicle);
        let states = v.latest.at(t);
        let due = v.latest.first_event_in(v.published_for, t).map(|e| (e, unix_ns_at(e)));
        self.decide_and_publish(&mut v, &states, t, due)
    }

    /// Decides for `t` from `states` and publishes the vehicle state if it changed. `due` is the
    /// first instant since the previous decision at which the signals may have changed (the
    /// tracker's `first_event_in`, with its wall-clock time): a changed view or reason is stamped
    /// with it (`changed_unix_ns`), or with an override's end, or with `t` for an override set
    /// now.
    fn decide_and_publish(
        &self,
        v: &mut Vehicle,
        states: &States,
        t: Instant,
        due: Option<(Instant, u64)>,
    ) -> (String, &'static str) {
        let ovr = lock(&self.override_).clone();
        let cfg = v.trackers[0].config();
        let camera = *lock(&self.camera);
        let warns = |s: proto::MonitorState| {
            matches!(
                s,
                proto::MonitorState::Occupied | proto::MonitorState::Closing | proto::MonitorState::Alert
            )
        };
        let mut with_camera = states.clone();
        with_camera.camera_warns = camera.map(warns);
        let states = &with_camera;
        let (view, reason) = decide(states, ovr.as_ref(), &self.views, cfg, t);
        let live_ovr = ovr.as_ref().filter(|o| o.until > t);
        let on = |s: Signal| states.get(s) == Tri::On;
        let gear = if on(Signal::Reverse) {
            Gear::Reverse
        } else if v.source == "scripted" {
            v.gear
        } else {
            Gear::Unknown
        };
        let detail = if reason == Reason::SignalTimeout {
            let names: Vec<&str> = [Signal::TurnLeft, Signal::TurnRight, Signal::Hazard, Signal::Reverse]
                .into_iter()
                .filter(|&s| states.get(s) == Tri::Unknown)
                .map(Signal::key)
                .collect();
            format!("{} not heard for {} ms", names.join(", "), cfg.timeout.map_or(0, |d| d.as_millis()))
        } else {
            String::new()
        };
        if v.published_for.is_some_and(|p| p > t) {
            return (view, reason.as_str());
        }
        // An override running out is an event too; one set now changes the view now.
        let ovr_end = ovr
            .as_ref()
            .map(|o| (o.until, o.until_unix_ns))
            .filter(|&(u, _)| u <= t && v.published_for.is_none_or(|p| u > p));
        let due = [due, ovr_end].into_iter().flatten().min_by_key(|&(at, _)| at);
        let changed_unix_ns = match due {
            Some((_, ns)) if reason != Reason::Override => ns,
            _ => unix_ns_at(t),
        };
        v.published_for = Some(t);
        let bus = self.can.proto();
        self.tx.send_if_modified(|s| {
            let next = proto::VehicleState {
                turn_left: on(Signal::TurnLeft),
                turn_right: on(Signal::TurnRight),
                hazard: on(Signal::Hazard),
                gear: proto_from_gear(gear) as i32,
                active_view: view.clone(),
                reason: reason.as_str().into(),
                reason_code: reason_code(reason.as_str()) as i32,
                source: v.source.clone(),
                unix_ns: s.unix_ns,
                override_view: live_ovr.map(|o| o.view.clone()).unwrap_or_default(),
                override_expires_unix_ns: live_ovr.map_or(0, |o| o.until_unix_ns),
                turn_left_state: tri(states.get(Signal::TurnLeft)),
                turn_right_state: tri(states.get(Signal::TurnRight)),
                hazard_state: tri(states.get(Signal::Hazard)),
                reverse_state: tri(states.get(Signal::Reverse)),
                blind_spot_left: tri(states.get(Signal::BlindSpotLeft)),
                blind_spot_right: tri(states.get(Signal::BlindSpotRight)),
                has_speed: states.speed.is_some(),
                speed: states.speed.unwrap_or(0.0),
                speed_unit: v.speed_unit.clone(),
                monitor_left: camera[0] as i32,
                monitor_right: camera[1] as i32,
                // Counters change with every frame: compared as the old ones, sent fresh.
                bus: s.bus.clone(),
                decided_unix_ns: v.decided_unix_ns,
                decided_by: v.decided_by.clone(),
                reason_detail: detail.clone(),
                changed_unix_ns: if s.active_view != view || s.reason != reason.as_str() {
                    changed_unix_ns
                } else {
                    s.changed_unix_ns
                },
            };
            if *s == next {
                return false;
            }
            *s = proto::VehicleState { unix_ns: unix_ns_now(), bus: Some(bus.clone()), ..next };
            true
        });
        (view, reason.as_str())
    }

    /// A new vehicle state from the input channel, taken as is.
    pub fn set_input(&self, input: VehicleInput) {
        let now = Instant::now();
        {
            let mut v = lock(&self.vehicle);
            for o in input.observations() {
                v.trackers.iter_mut().for_each(|tr| tr.push(now, o.clone()));
                v.latest.push(now, o);
            }
            v.gear = input.gear;
            v.source = if input.source.is_empty() { "input".into() } else { input.source.clone() };
        }
        self.active_now();
    }

    /// Observations decoded from one CAN frame that arrived at `at`; `what` describes the frame
    /// (called only when it changed the decision).
    pub fn observe(&self, at: Instant, unix_ns: u64, obs: Vec<Observation>, what: impl FnOnce() -> String) {
        let mut v = lock(&self.vehicle);
        for o in obs {
            v.trackers.iter_mut().for_each(|tr| tr.push(at, o.clone()));
            v.latest.push(at, o);
        }
        // The decision as of this frame's arrival (the units' trackers wait for their captures).
        let states = v.latest.at(at);
        // This frame's arrival is known on the wall clock (as `decided_unix_ns` reports it).
        let due = v
            .latest
            .first_event_in(v.published_for, at)
            .map(|e| (e, if e == at { unix_ns } else { unix_ns_at(e) }));
        let ovr = lock(&self.override_).clone();
        let d = decide(&states, ovr.as_ref(), &self.views, v.latest.config(), at);
        if v.decided.as_ref() != Some(&d) {
            v.decided = Some(d);
            v.decided_unix_ns = unix_ns;
            v.decided_by = what();
        }
        self.decide_and_publish(&mut v, &states, at, due);
        drop(v);
        self.can.latency.record(at.elapsed().as_micros() as u64);
    }

    /// Where vehicle signals come from (the status).
    pub fn set_source(&self, source: String) {
        lock(&self.vehicle).source = source;
    }

    /// The unit the speed is in (the DBC signal's).
    pub fn set_speed_unit(&self, unit: &str) {
        lock(&self.vehicle).speed_unit = unit.to_owned();
    }

    /// Sets (or clears, with `None`) the manual override.
    pub fn set_override(&self, ovr: Option<Override>) -> (String, &'static str) {
        *lock(&self.override_) = ovr;
        self.active_now()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn views() -> Views {
        Views {
            default: "panorama".into(),
            left: "blindspot-left".into(),
            right: "blindspot-right".into(),
            reverse: "reverse".into(),
        }
    }

    #[test]
    fn each_unit_decides_from_the_can_frames_that_arrived_before_its_own_capture() {
        let h = VehicleHub::new(2, views(), PolicyConfig::default(), Duration::from_secs(10));
        let t0 = Instant::now();
        let left_on = t0 + Duration::from_millis(10);
        h.observe(left_on, 0, vec![Observation::Flag(Signal::TurnLeft, true)], || "left on".into());
        // Unit 0 captures after the left signal, unit 1 just before it, and decides second: the
        // two cameras' capture threads interleave like this all the time.
        let after = h.active_at(0, left_on + Duration::from_millis(5));
        let before = h.active_at(1, left_on - Duration::from_millis(5));
        assert_eq!(after, ("blindspot-left".into(), "turn_left"));
        assert_eq!(before.0, "panorama", "unit 1's frame was captured before the signal arrived");
        // The published vehicle state stays the newest decision, not unit 1's older one.
        assert_eq!(h.state().active_view, "blindspot-left");
        // Unit 1's next frame, after the signal, switches too.
        let later = h.active_at(1, left_on + Duration::from_millis(20));
        assert_eq!(later, ("blindspot-left".into(), "turn_left"));
    }
}
