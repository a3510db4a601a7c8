//! What the service counts and reports: each unit's capture state and counters, the clients,
//! the CAN link's counters, latency windows, and `GetStatus`'s answer built from them.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use mirrorview_can::BusStatus;

use crate::proto;
use crate::selection::unix_ns_now;
use crate::sync::lock;

/// Latency samples kept for the status figures.
const LATENCY_WINDOW: usize = 1000;
/// Capture state changes (and client faults) kept for the status.
const EVENT_WINDOW: usize = 64;

/// The last [`LATENCY_WINDOW`] latencies (µs).
pub(crate) struct LatencyWindow(Mutex<VecDeque<u64>>);

impl Default for LatencyWindow {
    fn default() -> Self {
        LatencyWindow(Mutex::new(VecDeque::with_capacity(LATENCY_WINDOW)))
    }
}

impl LatencyWindow {
    /// Adds a sample, dropping the oldest beyond the window.
    pub fn record(&self, us: u64) {
        let mut l = lock(&self.0);
        if l.len() == LATENCY_WINDOW {
            l.pop_front();
        }
        l.push_back(us);
    }

    /// p50, p99, max and count of the window.
    pub fn stats(&self) -> proto::LatencyStats {
        let mut v: Vec<u64> = lock(&self.0).iter().copied().collect();
        if v.is_empty() {
            return proto::LatencyStats::default();
        }
        v.sort_unstable();
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        proto::LatencyStats {
            p50_us: q(0.5),
            p99_us: q(0.99),
            max_us: v[v.len() - 1],
            samples: v.len() as u64,
        }
    }
}

/// Appends `event`, dropping the oldest beyond [`EVENT_WINDOW`].
fn push_event(events: &mut VecDeque<proto::CaptureEvent>, event: proto::CaptureEvent) {
    if events.len() == EVENT_WINDOW {
        events.pop_front();
    }
    events.push_back(event);
}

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

    /// The wire enum: `CAPTURE_STATE_` + the name in capitals (`no camera` → `..._NO_CAMERA`).
    pub fn code(self) -> proto::CaptureState {
        let name = format!("CAPTURE_STATE_{}", self.as_str().to_ascii_uppercase().replace(' ', "_"));
        proto::CaptureState::from_str_name(&name).unwrap_or(proto::CaptureState::Unspecified)
    }
}

impl std::fmt::Display for CaptureState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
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

/// The capture state as `GetStatus` reports it.
#[derive(Debug)]
pub(crate) struct CaptureStatus {
    state: CaptureState,
    detail: String,
    events: VecDeque<proto::CaptureEvent>,
    /// Times the state left "running" (or "starting") for a fault.
    faults: u64,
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

    /// The current state.
    pub fn state(&self) -> CaptureState {
        self.state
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
            push_event(
                &mut self.events,
                proto::CaptureEvent {
                    unix_ns: unix_ns_now(),
                    state: state.as_str().into(),
                    detail: detail.clone(),
                    state_code: state.code() as i32,
                },
            );
            match state {
                CaptureState::Running => tracing::info!("capture ({}): {state}: {detail}", self.unit),
                _ => tracing::warn!("capture ({}): {state}: {detail}", self.unit),
            }
        }
        self.state = state;
        self.detail = detail;
    }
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

    /// Whether `view` is one of this unit's (each unit restores its own views only).
    pub fn has_view(&self, view: &str) -> bool {
        self.views.iter().any(|v| v == view)
    }

    /// The unit as `GetStatus` reports it.
    pub fn status(&self) -> proto::UnitStatus {
        // Each lock alone (docs/ARCHITECTURE.md): the two small ones first, then the state.
        let source = lock(&self.source_desc).clone();
        let capture_fps = *lock(&self.capture_fps);
        let c = lock(&self.capture);
        proto::UnitStatus {
            name: self.name.clone(),
            source,
            capture_state: c.state.as_str().into(),
            capture_detail: c.detail.clone(),
            capture_fps,
            frames_captured: self.frames_captured.load(Ordering::Relaxed),
            frames_dropped_by_source: self.source_dropped.load(Ordering::Relaxed),
            capture_faults: c.faults,
            views: self.views.clone(),
            frames_bad: self.frames_bad.load(Ordering::Relaxed),
            capture_events: c.events.iter().cloned().collect(),
            capture_state_code: c.state.code() as i32,
        }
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

/// The streaming clients: admitted under `max_clients`, counted, and their faults.
#[derive(Default)]
pub(crate) struct Clients {
    open: Mutex<HashMap<u64, ClientInfo>>,
    next: AtomicU64,
    /// Client faults (a client gone mid-stream), for the status.
    events: Mutex<VecDeque<proto::CaptureEvent>>,
    gone: AtomicU64,
}

impl Clients {
    /// Registers a stream of `view` for `peer` unless `max` are open (checked and taken under one
    /// lock: concurrent opens cannot pass the check together); its id, or `None` when full.
    pub fn admit(&self, max: usize, peer: &str, view: &str) -> Option<u64> {
        let mut open = lock(&self.open);
        if open.len() >= max {
            return None;
        }
        let id = self.next.fetch_add(1, Ordering::Relaxed) + 1;
        open.insert(id, ClientInfo { peer: peer.to_owned(), view: view.to_owned(), ..ClientInfo::default() });
        Some(id)
    }

    /// Client `id` has been sent `sent` frames and skipped `dropped`.
    pub fn progress(&self, id: u64, sent: u64, dropped: u64) {
        if let Some(c) = lock(&self.open).get_mut(&id) {
            c.sent = sent;
            c.dropped = dropped;
        }
    }

    /// Client `id` now follows `view` (a web session that changed views).
    pub fn retarget(&self, id: u64, view: &str) {
        if let Some(c) = lock(&self.open).get_mut(&id) {
            view.clone_into(&mut c.view);
        }
    }

    /// The open streams, for the status.
    pub fn list(&self) -> Vec<proto::ClientStatus> {
        lock(&self.open)
            .iter()
            .map(|(id, c)| proto::ClientStatus {
                id: *id,
                peer: c.peer.clone(),
                view: c.view.clone(),
                frames_sent: c.sent,
                frames_dropped: c.dropped,
            })
            .collect()
    }

    /// The client faults kept, oldest first.
    pub fn events(&self) -> Vec<proto::CaptureEvent> {
        lock(&self.events).iter().cloned().collect()
    }

    /// Clients that went away mid-stream.
    pub fn gone_count(&self) -> u64 {
        self.gone.load(Ordering::Relaxed)
    }

    /// Client `id`'s stream ended; what it was.
    pub fn remove(&self, id: u64) -> Option<ClientInfo> {
        lock(&self.open).remove(&id)
    }

    /// Open streams.
    pub fn count(&self) -> usize {
        lock(&self.open).len()
    }

    /// A client vanished with its stream open.
    pub fn gone(&self, detail: String) {
        tracing::warn!("client gone: {detail}");
        self.gone.fetch_add(1, Ordering::Relaxed);
        push_event(
            &mut lock(&self.events),
            proto::CaptureEvent {
                unix_ns: unix_ns_now(),
                state: "client_gone".into(),
                detail,
                state_code: proto::CaptureState::Unspecified as i32,
            },
        );
    }
}

/// The CAN link's counters, kept current by the bus and decoder tasks.
#[derive(Default)]
pub(crate) struct CanCounters {
    /// The bus ("none" without CAN).
    pub bus: Arc<Mutex<BusStatus>>,
    pub wrong_length: AtomicU64,
    pub decoded: AtomicU64,
    /// CAN frames the decoder has finished with (ignored, rejected or observed); the bus status's
    /// `frames` counts those handed to it.
    pub done: AtomicU64,
    /// CAN frame read → decision (µs).
    pub latency: LatencyWindow,
    /// The camera's warning sent on the bus (`[can.transmit]`; empty without it).
    pub transmit: Arc<Mutex<mirrorview_can::TransmitStatus>>,
}

impl CanCounters {
    /// Frames handed to the decoder (read, less those a full queue dropped).
    pub fn handed(&self) -> u64 {
        let b = lock(&self.bus);
        b.frames.saturating_sub(b.overflowed)
    }

    /// The bus state ("none" without CAN).
    pub fn state(&self) -> String {
        let b = lock(&self.bus);
        if b.state.is_empty() {
            "none".into()
        } else {
            b.state.clone()
        }
    }

    /// `[can.transmit]` on the wire.
    pub fn transmit_proto(&self) -> proto::CanTransmitStatus {
        let t = lock(&self.transmit);
        proto::CanTransmitStatus {
            interface: if t.interface.is_empty() { "none".into() } else { t.interface.clone() },
            message: t.message.clone(),
            cycle_ms: t.cycle_ms,
            state: if t.state.is_empty() { "none".into() } else { t.state.clone() },
            frames_sent: t.sent,
            cycles_failed: t.failed,
            cycles_queue_full: t.queue_full,
            last_sent_unix_ns: t.last_sent_unix_ns,
        }
    }

    /// The bus on the wire.
    pub fn proto(&self) -> proto::BusStatus {
        let b = lock(&self.bus);
        proto::BusStatus {
            source: if b.source.is_empty() { "none".into() } else { b.source.clone() },
            state: if b.state.is_empty() { "none".into() } else { b.state.clone() },
            frames: b.frames,
            frames_overflowed: b.overflowed,
            error_frames: b.error_frames,
            bus_off: b.bus_off,
            reconnects: b.reconnects,
            wrong_length: self.wrong_length.load(Ordering::Relaxed),
            decoded: self.decoded.load(Ordering::Relaxed),
            last_frame_unix_ns: b.last_frame_unix_ns,
        }
    }
}
