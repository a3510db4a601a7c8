//! The hub every client and the capture thread share, and the capture thread itself:
//! capture → restore each demanded view once → encode each demanded (view, encoding, quality)
//! once → publish latest-frame-wins.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use bytes::Bytes;
use mirrorview_capture::FrameSource;
use mirrorview_restore::{remap, FixedMap, ImageMut, Interp, MapRef, PixelFormat};
use rayon::prelude::*;
use tokio::sync::watch;

use crate::proto;
use mirrorview_can::{
    decide, BusStatus, Observation, Override, PolicyConfig, Reason, Signal, States, Tracker, Tri, Views,
};

use crate::selection::{unix_ns_at, unix_ns_now, Gear, VehicleInput};

/// Latency samples kept for the status figures.
const LATENCY_WINDOW: usize = 1000;

/// A published stream: a view name or `auto`, an encoding and a JPEG quality.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub(crate) struct Key {
    pub view: String,
    pub encoding: proto::Encoding,
    pub quality: u32,
}

/// A frame as published on one key's channel; `index` counts publications on that channel.
#[derive(Debug)]
pub(crate) struct Published {
    pub index: u64,
    pub frame: proto::Frame,
}

struct Channel {
    tx: watch::Sender<Option<Arc<Published>>>,
    subscribers: usize,
    index: u64,
}

/// Capture state changes kept for the status.
const EVENT_WINDOW: usize = 64;

/// A unit's capture state; `as_str()` is what `GetStatus` and the logs say.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum CaptureState {
    /// No frame yet.
    Starting,
    /// Frames arrive.
    Running,
    /// The camera is not there (or went away).
    NoCamera,
    /// The source lost its signal.
    NoSignal,
    /// No frame within the source's time-out.
    Stalled,
    /// The same content frame after frame.
    Frozen,
    /// Anything else (restore, encode, a bad source).
    Error,
}

impl CaptureState {
    /// The wire and log name.
    pub fn as_str(self) -> &'static str {
        match self {
            CaptureState::Starting => "starting",
            CaptureState::Running => "running",
            CaptureState::NoCamera => "no camera",
            CaptureState::NoSignal => "no signal",
            CaptureState::Stalled => "stalled",
            CaptureState::Frozen => "frozen",
            CaptureState::Error => "error",
        }
    }
}

impl CaptureState {
    /// The wire enum: `CAPTURE_STATE_` + the name in capitals (`no camera` → `..._NO_CAMERA`).
    pub fn code(self) -> proto::CaptureState {
        let name = format!("CAPTURE_STATE_{}", self.as_str().to_ascii_uppercase().replace(' ', "_"));
        proto::CaptureState::from_str_name(&name).unwrap_or(proto::CaptureState::Unspecified)
    }
}

/// A view's reason (`Reason::as_str`, or "fixed") as the wire enum: the value named
/// `VIEW_REASON_` + it in capitals. Called for every published frame: compares names, allocates
/// nothing.
pub(crate) fn reason_code(reason: &str) -> proto::ViewReason {
    (1..)
        .map_while(|i| proto::ViewReason::try_from(i).ok())
        .find(|r| {
            r.as_str_name().strip_prefix("VIEW_REASON_").is_some_and(|n| n.eq_ignore_ascii_case(reason))
        })
        .unwrap_or(proto::ViewReason::Unspecified)
}

impl std::fmt::Display for CaptureState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The capture state as `GetStatus` reports it.
#[derive(Debug)]
pub(crate) struct CaptureStatus {
    pub state: CaptureState,
    pub detail: String,
    pub events: VecDeque<proto::CaptureEvent>,
    /// Times the state left "running" (or "starting") for a fault.
    pub faults: u64,
    /// The unit's name, for the log.
    unit: String,
}

impl CaptureStatus {
    fn new(unit: &str) -> Self {
        CaptureStatus {
            state: CaptureState::Starting,
            detail: String::new(),
            events: VecDeque::new(),
            faults: 0,
            unit: unit.to_owned(),
        }
    }

    /// Sets the state; a change of state is recorded as an event.
    pub fn set(&mut self, state: CaptureState, detail: impl Into<String>) {
        let detail = detail.into();
        if state != self.state {
            if matches!(self.state, CaptureState::Running | CaptureState::Starting)
                && state != CaptureState::Running
            {
                self.faults += 1;
            }
            if self.events.len() == EVENT_WINDOW {
                self.events.pop_front();
            }
            self.events.push_back(proto::CaptureEvent {
                unix_ns: unix_ns_now(),
                state: state.as_str().into(),
                detail: detail.clone(),
                state_code: state.code() as i32,
            });
            match state {
                CaptureState::Running => tracing::info!("capture ({}): {state}: {detail}", self.unit),
                _ => tracing::warn!("capture ({}): {state}: {detail}", self.unit),
            }
        }
        self.state = state;
        self.detail = detail;
    }
}

/// One client, for the status.
#[derive(Clone, Debug, Default)]
pub(crate) struct ClientInfo {
    pub peer: String,
    pub view: String,
    pub sent: u64,
    pub dropped: u64,
}

/// One camera: its source's state and the views it restores.
pub(crate) struct Unit {
    pub name: String,
    pub views: Vec<String>,
    pub source_desc: Mutex<String>,
    pub frames_captured: AtomicU64,
    pub source_dropped: AtomicU64,
    pub frames_bad: AtomicU64,
    /// Capture-loop iterations (the watchdog's sign of life).
    pub capture_loops: AtomicU64,
    pub capture: Mutex<CaptureStatus>,
    pub capture_fps: Mutex<f64>,
}

impl Unit {
    pub fn new(name: String, views: Vec<String>, source_desc: String) -> Self {
        let capture = Mutex::new(CaptureStatus::new(&name));
        Unit {
            capture,
            name,
            views,
            source_desc: Mutex::new(source_desc),
            frames_captured: AtomicU64::new(0),
            source_dropped: AtomicU64::new(0),
            frames_bad: AtomicU64::new(0),
            capture_loops: AtomicU64::new(0),
            capture_fps: Mutex::new(0.0),
        }
    }
}

/// Shared state.
pub(crate) struct Hub {
    /// Every view of every unit, for ListViews (in config order).
    pub view_info: Vec<proto::ViewInfo>,
    pub maps: HashMap<String, FixedMap>,
    /// The cameras: one capture thread each.
    pub units: Vec<Unit>,
    pub views: Views,
    pub default_quality: u32,
    pub default_override: Duration,
    pub fill: [u8; 3],
    pub start: Instant,
    channels: Mutex<HashMap<Key, Channel>>,
    vehicle: Mutex<Vehicle>,
    override_: Mutex<Option<Override>>,
    /// The CAN bus (kept current by the bus task; "none" without CAN).
    pub can_bus: Arc<Mutex<BusStatus>>,
    pub can_wrong_length: AtomicU64,
    pub can_decoded: AtomicU64,
    /// CAN frames the decoder has finished with (ignored, rejected or observed); the bus status's
    /// `frames` counts those handed to it.
    pub can_done: AtomicU64,
    can_latency_us: Mutex<VecDeque<u64>>,
    pub vehicle_tx: watch::Sender<proto::VehicleState>,
    pub clients: Mutex<HashMap<u64, ClientInfo>>,
    pub next_client: AtomicU64,
    /// Client faults (a client gone mid-stream), for the status.
    pub client_events: Mutex<VecDeque<proto::CaptureEvent>>,
    pub clients_gone: AtomicU64,
    latency_us: Mutex<VecDeque<u64>>,
    pub shutdown: watch::Sender<bool>,
}

/// Locks, recovering from a panicked holder (the data are counters and tables that stay valid).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The vehicle signals and what decided the view.
pub(crate) struct Vehicle {
    /// One tracker per unit, each fed every observation and advanced only to its own unit's
    /// capture instants: the two cameras' captures interleave, and a unit deciding for a frame
    /// captured at `t` must not see CAN frames that arrived after `t` because the other unit
    /// captured later. (The RPC paths and the per-frame "as of this CAN frame" decision use
    /// `latest`.)
    pub trackers: Vec<Tracker>,
    /// Every observation applied as it arrives: the decision "as of the newest CAN frame" and
    /// the RPC paths' "now", in O(1) per frame (cloning a unit's tracker with its queue per
    /// frame made a flood outrun the decoder).
    pub latest: Tracker,
    /// "none", "scripted", "can:socketcan:vcan0".
    pub source: String,
    /// Gear from the input channel (CAN only says whether reverse is on).
    pub gear: Gear,
    /// The unit of the speed (the DBC signal's), empty when no speed is mapped.
    pub speed_unit: String,
    /// The decision as of the last CAN frame, to see which frame changed it.
    decided: Option<(String, Reason)>,
    decided_unix_ns: u64,
    decided_by: String,
    /// The instant the published vehicle state was decided for: a decision for an earlier
    /// instant (the other unit's older capture) is not published over a newer one.
    published_for: Option<Instant>,
}

fn tri(t: Tri) -> i32 {
    (match t {
        Tri::Unknown => proto::SignalState::Unknown,
        Tri::Off => proto::SignalState::Off,
        Tri::On => proto::SignalState::On,
        Tri::NotMapped => proto::SignalState::NotMapped,
    }) as i32
}

/// `BusStatus` → wire.
pub(crate) fn proto_from_bus(b: &BusStatus, wrong_length: u64, decoded: u64) -> proto::BusStatus {
    proto::BusStatus {
        source: if b.source.is_empty() { "none".into() } else { b.source.clone() },
        state: if b.state.is_empty() { "none".into() } else { b.state.clone() },
        frames: b.frames,
        frames_overflowed: b.overflowed,
        error_frames: b.error_frames,
        bus_off: b.bus_off,
        reconnects: b.reconnects,
        wrong_length,
        decoded,
        last_frame_unix_ns: b.last_frame_unix_ns,
    }
}

/// p50, p99, max and count of a window of µs samples.
fn stats(window: &Mutex<VecDeque<u64>>) -> proto::LatencyStats {
    let mut v: Vec<u64> = lock(window).iter().copied().collect();
    if v.is_empty() {
        return proto::LatencyStats::default();
    }
    v.sort_unstable();
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    proto::LatencyStats { p50_us: q(0.5), p99_us: q(0.99), max_us: v[v.len() - 1], samples: v.len() as u64 }
}

fn record(window: &Mutex<VecDeque<u64>>, us: u64) {
    let mut l = lock(window);
    if l.len() == LATENCY_WINDOW {
        l.pop_front();
    }
    l.push_back(us);
}

impl Hub {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        view_info: Vec<proto::ViewInfo>,
        maps: HashMap<String, FixedMap>,
        units: Vec<Unit>,
        views: Views,
        policy: PolicyConfig,
        default_quality: u32,
        default_override: Duration,
        fill: [u8; 3],
    ) -> Self {
        let initial = proto::VehicleState {
            active_view: views.default.clone(),
            reason: "default".into(),
            source: "none".into(),
            unix_ns: unix_ns_now(),
            changed_unix_ns: unix_ns_now(),
            ..Default::default()
        };
        let n_units = units.len().max(1);
        Hub {
            view_info,
            maps,
            units,
            views,
            default_quality,
            default_override,
            fill,
            start: Instant::now(),
            channels: Mutex::new(HashMap::new()),
            vehicle: Mutex::new(Vehicle {
                trackers: vec![Tracker::new(policy.clone()); n_units],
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
            can_bus: Arc::new(Mutex::new(BusStatus::default())),
            can_wrong_length: AtomicU64::new(0),
            can_decoded: AtomicU64::new(0),
            can_done: AtomicU64::new(0),
            can_latency_us: Mutex::new(VecDeque::with_capacity(LATENCY_WINDOW)),
            vehicle_tx: watch::channel(initial).0,
            clients: Mutex::new(HashMap::new()),
            next_client: AtomicU64::new(1),
            client_events: Mutex::new(VecDeque::new()),
            clients_gone: AtomicU64::new(0),
            latency_us: Mutex::new(VecDeque::with_capacity(LATENCY_WINDOW)),
            shutdown: watch::channel(false).0,
        }
    }

    /// Starts watching `key`: the receiver sees the latest frame published on it.
    pub fn subscribe(&self, key: &Key) -> watch::Receiver<Option<Arc<Published>>> {
        let mut ch = lock(&self.channels);
        let c = ch.entry(key.clone()).or_insert_with(|| Channel {
            tx: watch::channel(None).0,
            subscribers: 0,
            index: 0,
        });
        c.subscribers += 1;
        c.tx.subscribe()
    }

    /// Stops watching `key`; the channel goes when its last subscriber does.
    pub fn unsubscribe(&self, key: &Key) {
        let mut ch = lock(&self.channels);
        if let Some(c) = ch.get_mut(key) {
            c.subscribers = c.subscribers.saturating_sub(1);
            if c.subscribers == 0 {
                ch.remove(key);
            }
        }
    }

    /// Keys someone watches.
    pub fn demanded(&self) -> Vec<Key> {
        lock(&self.channels).keys().cloned().collect()
    }

    /// Number of open channels (tests: nothing leaks).
    pub fn channel_count(&self) -> usize {
        lock(&self.channels).len()
    }

    fn publish(&self, key: &Key, mut frame: proto::Frame) {
        let mut ch = lock(&self.channels);
        if let Some(c) = ch.get_mut(key) {
            c.index += 1;
            frame.missed = 0;
            c.tx.send_replace(Some(Arc::new(Published { index: c.index, frame })));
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
        let handed = || {
            let b = lock(&self.can_bus);
            b.frames.saturating_sub(b.overflowed)
        };
        while self.can_done.load(Ordering::Acquire) < handed() && Instant::now() < deadline {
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
        let bus = proto_from_bus(
            &lock(&self.can_bus),
            self.can_wrong_length.load(Ordering::Relaxed),
            self.can_decoded.load(Ordering::Relaxed),
        );
        self.vehicle_tx.send_if_modified(|s| {
            let next = proto::VehicleState {
                turn_left: on(Signal::TurnLeft),
                turn_right: on(Signal::TurnRight),
                hazard: on(Signal::Hazard),
                gear: gear_to_proto(gear) as i32,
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
        record(&self.can_latency_us, at.elapsed().as_micros() as u64);
    }

    /// A client vanished with its stream open.
    pub fn client_gone(&self, detail: String) {
        tracing::warn!("client gone: {detail}");
        self.clients_gone.fetch_add(1, Ordering::Relaxed);
        let mut e = lock(&self.client_events);
        if e.len() == EVENT_WINDOW {
            e.pop_front();
        }
        e.push_back(proto::CaptureEvent {
            unix_ns: unix_ns_now(),
            state: "client_gone".into(),
            detail,
            state_code: proto::CaptureState::Unspecified as i32,
        });
    }

    /// Where vehicle signals come from (the status).
    pub fn set_vehicle_source(&self, source: String) {
        lock(&self.vehicle).source = source;
    }

    /// The unit the speed is in (the DBC signal's).
    pub fn set_speed_unit(&self, unit: &str) {
        lock(&self.vehicle).speed_unit = unit.to_owned();
    }

    /// p50/p99/max of CAN frame read → decision (µs).
    pub fn can_latency(&self) -> proto::LatencyStats {
        stats(&self.can_latency_us)
    }

    /// Sets (or clears, with `None`) the manual override.
    pub fn set_override(&self, ovr: Option<Override>) -> (String, &'static str) {
        *lock(&self.override_) = ovr;
        self.active_now()
    }

    fn record_latency(&self, us: u64) {
        record(&self.latency_us, us);
    }

    /// p50, p99, max and the sample count of the recent capture → publish latencies (µs).
    pub fn latency(&self) -> proto::LatencyStats {
        stats(&self.latency_us)
    }
}

/// `Gear` → wire enum.
pub(crate) fn gear_to_proto(g: crate::selection::Gear) -> proto::Gear {
    use crate::selection::Gear;
    match g {
        Gear::Unknown => proto::Gear::Unknown,
        Gear::Park => proto::Gear::Park,
        Gear::Reverse => proto::Gear::Reverse,
        Gear::Neutral => proto::Gear::Neutral,
        Gear::Drive => proto::Gear::Drive,
    }
}

/// Restores `name` from `img` into `buf` and encodes it for each of `keys` (all showing `name`),
/// publishing each as soon as it is ready.
#[allow(clippy::too_many_arguments)] // the capture loop's state for one view; called in one place
fn restore_and_publish(
    hub: &Hub,
    unit: &Unit,
    frame: &mirrorview_capture::Frame,
    img: &mirrorview_restore::ImageRef,
    name: &str,
    keys: &[&Key],
    reason: &str,
    buf: &mut Vec<u8>,
) {
    let Some(map) = hub.maps.get(name) else { return };
    let (w, h) = (map.geometry.width, map.geometry.height);
    buf.resize(3 * (w * h) as usize, 0);
    let ok = ImageMut::packed(w, h, PixelFormat::Rgb8, buf)
        .and_then(|mut dst| remap(img, MapRef::Fixed(map), Interp::Bilinear, hub.fill, &mut dst));
    if let Err(e) = ok {
        lock(&unit.capture).set(CaptureState::Error, format!("restoring {name}: {e}"));
        return;
    }
    let mut encoded: Vec<((proto::Encoding, u32), Bytes)> = Vec::new();
    for key in keys {
        let variant = (key.encoding, key.quality);
        let data = match encoded.iter().find(|(v, _)| *v == variant) {
            Some((_, d)) => d.clone(),
            None => {
                let d = match key.encoding {
                    proto::Encoding::Rgb8 => Bytes::copy_from_slice(buf),
                    _ => match encode_jpeg(buf, w, h, key.quality) {
                        Ok(d) => d,
                        Err(e) => {
                            lock(&unit.capture).set(CaptureState::Error, format!("JPEG: {e}"));
                            continue;
                        }
                    },
                };
                encoded.push((variant, d.clone()));
                d
            }
        };
        let latency = frame.captured.elapsed();
        hub.record_latency(latency.as_micros() as u64);
        hub.publish(
            key,
            proto::Frame {
                sequence: frame.sequence,
                capture_unix_ns: frame.capture_unix_ns,
                server_latency_us: latency.as_micros() as u64,
                ..frame_of(key, name, reason, (w, h), data, proto::Signal::Live)
            },
        );
    }
}

thread_local! {
    /// One libjpeg-turbo compressor per worker thread, reused frame after frame.
    static COMPRESSOR: std::cell::RefCell<Option<turbojpeg::Compressor>> = const { std::cell::RefCell::new(None) };
}

/// JPEG (4:2:0) of packed RGB8 with the calling thread's compressor.
fn encode_jpeg(rgb: &[u8], w: u32, h: u32, quality: u32) -> Result<Bytes, turbojpeg::Error> {
    COMPRESSOR.with(|c| {
        let mut c = c.borrow_mut();
        if c.is_none() {
            *c = Some(turbojpeg::Compressor::new()?);
        }
        let Some(comp) = c.as_mut() else { unreachable!("set above") };
        comp.set_quality(quality as i32)?;
        comp.set_subsamp(turbojpeg::Subsamp::Sub2x2)?;
        let image = turbojpeg::Image {
            pixels: rgb,
            width: w as usize,
            pitch: 3 * w as usize,
            height: h as usize,
            format: turbojpeg::PixelFormat::RGB,
        };
        Ok(Bytes::from(comp.compress_to_vec(image)?))
    })
}

/// A published frame of `name` for `key` (sequence, times and latency left for the caller).
fn frame_of(
    key: &Key,
    name: &str,
    reason: &str,
    (w, h): (u32, u32),
    data: Bytes,
    signal: proto::Signal,
) -> proto::Frame {
    let reason = if key.view == "auto" { reason } else { "fixed" };
    proto::Frame {
        view: name.to_owned(),
        reason: reason.into(),
        reason_code: reason_code(reason) as i32,
        width: w,
        height: h,
        encoding: key.encoding as i32,
        jpeg_quality: if key.encoding == proto::Encoding::Rgb8 { 0 } else { key.quality },
        data,
        signal: signal as i32,
        ..Default::default()
    }
}

/// The no-signal frames of each (view, signal), rendered and encoded once.
#[derive(Default)]
struct NoSignalFrames {
    rgb: HashMap<(String, i32), Vec<u8>>,
    encoded: HashMap<(String, i32, proto::Encoding, u32), Bytes>,
}

impl NoSignalFrames {
    fn get(&mut self, view: &str, signal: proto::Signal, key: &Key, w: u32, h: u32) -> Option<Bytes> {
        let id = (view.to_owned(), signal as i32, key.encoding, key.quality);
        if let Some(b) = self.encoded.get(&id) {
            return Some(b.clone());
        }
        let why = match signal {
            proto::Signal::NoCamera => "NO CAMERA",
            proto::Signal::Lost => "CAMERA LOST",
            proto::Signal::Stalled => "CAMERA STALLED",
            proto::Signal::Frozen => "FROZEN IMAGE",
            _ => "",
        };
        let rgb = self
            .rgb
            .entry((view.to_owned(), signal as i32))
            .or_insert_with(|| crate::nosignal::render(w, h, why));
        let data = match key.encoding {
            proto::Encoding::Rgb8 => Bytes::copy_from_slice(rgb),
            _ => encode_jpeg(rgb, w, h, key.quality).ok()?,
        };
        self.encoded.insert(id, data.clone());
        Some(data)
    }
}

/// Publishes the no-signal frame on every demanded key (instead of a stale image).
fn publish_no_signal(
    hub: &Hub,
    unit: usize,
    frames: &mut NoSignalFrames,
    signal: proto::Signal,
    last_sequence: u64,
) {
    let (active, reason) = hub.active_at(unit, Instant::now());
    let unit = &hub.units[unit];
    for key in hub.demanded() {
        let name = if key.view == "auto" { active.as_str() } else { key.view.as_str() };
        // Each unit speaks for its own views only.
        if !unit.views.iter().any(|v| v == name) {
            continue;
        }
        let Some(map) = hub.maps.get(name) else { continue };
        let (w, h) = (map.geometry.width, map.geometry.height);
        let Some(data) = frames.get(name, signal, &key, w, h) else { continue };
        hub.publish(
            &key,
            proto::Frame {
                sequence: last_sequence,
                capture_unix_ns: unix_ns_now(),
                ..frame_of(&key, name, reason, (w, h), data, signal)
            },
        );
    }
}

/// Shortest time between two no-signal publications of the same state.
const NO_SIGNAL_REPEAT: Duration = Duration::from_millis(100);

/// The capture thread: runs until `stop` is set. Each frame: the demanded keys are grouped by the
/// view they show (`auto` resolves to the active view), and the views are restored and encoded in
/// parallel (rayon), each published as soon as it is ready.
pub(crate) fn run_pipeline(
    hub: Arc<Hub>,
    unit: usize,
    mut source: Box<dyn FrameSource>,
    stop: Arc<AtomicBool>,
) {
    let u = &hub.units[unit];
    // Restored RGB per view, reused frame after frame (the per-frame path allocates only the
    // encoded bytes it hands to clients).
    let mut scratch: HashMap<String, Vec<u8>> = u.views.iter().map(|k| (k.clone(), Vec::new())).collect();
    let mut last_seq: Option<u64> = None;
    let mut last_t: Option<Instant> = None;
    let mut no_signal = NoSignalFrames::default();
    let mut last_no_signal: Option<(proto::Signal, Instant)> = None;
    let drop_warning = mirrorview_can::throttle::Throttle::new(Duration::from_secs(10));
    while !stop.load(Ordering::Relaxed) {
        use mirrorview_capture::Error as E;
        // The source's description changes as a camera connects; read it while not running.
        let desc = (lock(&u.capture).state != CaptureState::Running).then(|| source.describe());
        u.capture_loops.fetch_add(1, Ordering::Relaxed);
        let result = source.next_frame();
        // A fault: say so in the status and show clients the no-signal frame, never a stale one.
        let fault = match &result {
            Ok(f) if f.frozen => Some((
                proto::Signal::Frozen,
                CaptureState::Frozen,
                format!(
                    "{}: identical content frame after frame (the source's freeze_frames)",
                    desc.as_deref().unwrap_or("the source")
                ),
            )),
            Ok(_) => None,
            Err(E::BadFrame { .. }) => {
                u.frames_bad.fetch_add(1, Ordering::Relaxed);
                if let Err(e) = &result {
                    tracing::debug!("{e}");
                }
                continue;
            }
            Err(e @ E::NoCamera { .. }) => {
                Some((proto::Signal::NoCamera, CaptureState::NoCamera, e.to_string()))
            }
            Err(e @ E::Lost { .. }) => Some((proto::Signal::Lost, CaptureState::NoSignal, e.to_string())),
            Err(e @ E::Stalled { .. }) => {
                Some((proto::Signal::Stalled, CaptureState::Stalled, e.to_string()))
            }
            Err(e) => Some((proto::Signal::Lost, CaptureState::Error, e.to_string())),
        };
        if let Some((signal, state, detail)) = fault {
            if let Ok(f) = &result {
                u.frames_captured.fetch_add(1, Ordering::Relaxed);
                last_seq = Some(f.sequence);
            }
            lock(&u.capture).set(state, detail);
            let due = last_no_signal.is_none_or(|(s, t)| s != signal || t.elapsed() >= NO_SIGNAL_REPEAT);
            if due {
                publish_no_signal(&hub, unit, &mut no_signal, signal, last_seq.unwrap_or(0));
                last_no_signal = Some((signal, Instant::now()));
            }
            if state == CaptureState::Error {
                // Sources that block on their own (V4L2) do not return plain errors.
                std::thread::sleep(Duration::from_millis(100));
            }
            continue;
        }
        let Ok(frame) = result else { continue };
        last_no_signal = None;
        u.frames_captured.fetch_add(1, Ordering::Relaxed);
        if let Some(prev) = last_seq {
            let gap = frame.sequence.saturating_sub(prev + 1);
            if gap > 0 {
                let total = u.source_dropped.fetch_add(gap, Ordering::Relaxed) + gap;
                drop_warning.warn(|held| {
                    tracing::warn!(
                        "unit {:?}: the source dropped {gap} frame(s) before frame {} ({total} so far; \
                         {held} more gaps since the last warning)",
                        u.name,
                        frame.sequence
                    )
                });
            }
        }
        last_seq = Some(frame.sequence);
        if let Some(t) = last_t {
            let dt = (frame.captured - t).as_secs_f64();
            if dt > 0.0 {
                let mut fps = lock(&u.capture_fps);
                *fps = if *fps == 0.0 { 1.0 / dt } else { 0.9 * *fps + 0.1 / dt };
            }
        }
        last_t = Some(frame.captured);
        if let Some(desc) = desc {
            *lock(&u.source_desc) = desc.clone();
            lock(&u.capture).set(CaptureState::Running, desc);
        }
        let (active, reason) = hub.active_at(unit, frame.captured);
        let keys = hub.demanded();
        if keys.is_empty() {
            continue;
        }
        let img = match frame.image() {
            Ok(img) => img,
            Err(e) => {
                lock(&u.capture).set(CaptureState::Error, format!("frame {}: {e}", frame.sequence));
                continue;
            }
        };
        let mut jobs: Vec<(&str, Vec<&Key>, Vec<u8>)> = Vec::new();
        for key in &keys {
            let name = if key.view == "auto" { active.as_str() } else { key.view.as_str() };
            // Another unit's view: that unit's thread restores it from its own camera.
            if !u.views.iter().any(|v| v == name) {
                continue;
            }
            match jobs.iter_mut().find(|(n, _, _)| *n == name) {
                Some((_, ks, _)) => ks.push(key),
                None => jobs.push((
                    name,
                    vec![key],
                    scratch.get_mut(name).map(std::mem::take).unwrap_or_default(),
                )),
            }
        }
        jobs.par_iter_mut()
            .for_each(|(name, ks, buf)| restore_and_publish(&hub, u, &frame, &img, name, ks, reason, buf));
        for (name, _, buf) in jobs {
            if let Some(slot) = scratch.get_mut(name) {
                *slot = buf;
            }
        }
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

    fn hub(units: usize) -> Hub {
        let units = (0..units).map(|i| Unit::new(format!("u{i}"), Vec::new(), String::new())).collect();
        let policy = PolicyConfig::default();
        Hub::new(Vec::new(), HashMap::new(), units, views(), policy, 80, Duration::from_secs(10), [0; 3])
    }

    /// Every capture state and every reason has its wire enum value (derived from the names: a new
    /// state or reason without one would be UNSPECIFIED on the wire).
    #[test]
    fn every_state_and_reason_has_its_wire_code() {
        use CaptureState as S;
        for s in [S::Starting, S::Running, S::NoCamera, S::NoSignal, S::Stalled, S::Frozen, S::Error] {
            assert_ne!(s.code(), proto::CaptureState::Unspecified, "{s}");
            assert_eq!(
                s.code().as_str_name().strip_prefix("CAPTURE_STATE_").unwrap(),
                s.as_str().to_uppercase().replace(' ', "_")
            );
        }
        use Reason as R;
        let reasons = [
            R::Reverse,
            R::Override,
            R::Hazard,
            R::TurnLeft,
            R::TurnRight,
            R::BlindSpotLeft,
            R::BlindSpotRight,
            R::SignalTimeout,
            R::Default,
        ];
        for r in reasons.map(Reason::as_str).into_iter().chain(["fixed"]) {
            assert_ne!(reason_code(r), proto::ViewReason::Unspecified, "{r}");
        }
        assert_eq!(reason_code("turn_left"), proto::ViewReason::TurnLeft);
        assert_eq!(reason_code("no such reason"), proto::ViewReason::Unspecified);
    }

    #[test]
    fn each_unit_decides_from_the_can_frames_that_arrived_before_its_own_capture() {
        let h = hub(2);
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
        assert_eq!(h.vehicle_tx.borrow().active_view, "blindspot-left");
        // Unit 1's next frame, after the signal, switches too.
        let later = h.active_at(1, left_on + Duration::from_millis(20));
        assert_eq!(later, ("blindspot-left".into(), "turn_left"));
    }
}
