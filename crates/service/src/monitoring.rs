//! The camera's own blind-spot monitor in the service: one [`Monitor`] per unit, fed every frame
//! the unit captures (whether or not anyone watches a view) from its capture thread, with the
//! vehicle's turn signals and speed as of that frame; the units' reports combined per side into
//! one [`proto::BlindSpotStatus`], published latest-wins, aged (a side whose camera stopped
//! reporting turns `unavailable`, `stale`) and handed to the vehicle side for `auto`.
//!
//! Combining: a side is watched by the units whose camera sees its blind-spot zone. With none,
//! it is `unavailable` (`not_covered`). Otherwise the most urgent state of the watching units
//! that can see (alert > occupied > closing > clear); when none of them can, `unavailable` with
//! the first one's reason. A side is never `clear` on the word of a unit that cannot see it.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use mirrorview_monitor::{FrameRef, Monitor, Report, Side, SideReport, State, Vehicle};
use tokio::sync::watch;

use crate::proto;
use crate::selection::unix_ns_now;
use crate::sync::lock;

/// How often the watchdog re-ages the published status while no frame arrives.
pub(crate) const REFRESH: Duration = Duration::from_millis(100);

struct Latest {
    report: Report,
    at: Instant,
    sequence: u64,
    capture_unix_ns: u64,
}

struct UnitSlot {
    name: String,
    /// Its views prepared, its mount and the mirror's focus: where a tracked object is drawn.
    views: Vec<(String, mirrorview_restore::Prepared, u32, u32)>,
    mount: mirrorview_restore::Mount,
    focus_mm: mirrorview_optics::Vec3,
    /// Whether this unit's camera sees each side's blind-spot zone (left, right).
    covers: [bool; 2],
    monitor: Mutex<Option<Monitor>>,
    latest: Mutex<Option<Latest>>,
}

/// Every unit's monitor and the combined status.
pub(crate) struct MonitorHub {
    enabled: bool,
    stale: Duration,
    units: Vec<UnitSlot>,
    tx: watch::Sender<proto::BlindSpotStatus>,
}

fn proto_state(s: State) -> proto::MonitorState {
    match s {
        State::Clear => proto::MonitorState::Clear,
        State::Occupied => proto::MonitorState::Occupied,
        State::Closing => proto::MonitorState::Closing,
        State::Alert => proto::MonitorState::Alert,
        State::Unavailable => proto::MonitorState::Unavailable,
    }
}

fn unavailable(reason: &str, unit: &str) -> proto::BlindSpotSide {
    proto::BlindSpotSide {
        state: proto::MonitorState::Unavailable as i32,
        state_name: "unavailable".into(),
        reason: reason.into(),
        unit: unit.into(),
        ..Default::default()
    }
}

/// Urgency for combining: alert > occupied > closing > clear.
fn rank(s: State) -> u8 {
    match s {
        State::Alert => 4,
        State::Occupied => 3,
        State::Closing => 2,
        State::Clear => 1,
        State::Unavailable => 0,
    }
}

fn side_of(r: &Report, s: Side) -> &SideReport {
    match s {
        Side::Left => &r.left,
        Side::Right => &r.right,
    }
}

impl MonitorHub {
    /// Off: both sides `unavailable`, `disabled`.
    pub fn disabled() -> Self {
        MonitorHub {
            enabled: false,
            stale: Duration::from_millis(300),
            units: Vec::new(),
            tx: watch::channel(Self::off()).0,
        }
    }

    fn off() -> proto::BlindSpotStatus {
        proto::BlindSpotStatus {
            left: Some(unavailable("disabled", "")),
            right: Some(unavailable("disabled", "")),
            unix_ns: unix_ns_now(),
            enabled: false,
        }
    }

    /// One monitor per unit (`(name, monitor)` in unit order); `stale`: the age after which a
    /// unit's last report no longer counts.
    pub fn new(units: Vec<(String, Monitor, mirrorview_restore::Restorer)>, stale: Duration) -> Self {
        let units: Vec<UnitSlot> = units
            .into_iter()
            .map(|(name, m, r)| UnitSlot {
                views: r
                    .views
                    .iter()
                    .map(|v| (v.name.clone(), v.prepare(&r.mount), v.width, v.height))
                    .collect(),
                mount: r.mount,
                focus_mm: r.rig.mirror().focus(),
                covers: Side::BOTH.map(|s| m.coverage(s) >= mirrorview_monitor::MIN_COVERAGE),
                name,
                monitor: Mutex::new(Some(m)),
                latest: Mutex::new(None),
            })
            .collect();
        for u in &units {
            tracing::info!(
                unit = %u.name,
                left = u.covers[0],
                right = u.covers[1],
                "blind-spot monitor: unit {:?} watches {}",
                u.name,
                match u.covers {
                    [true, true] => "both sides",
                    [true, false] => "the left side",
                    [false, true] => "the right side",
                    [false, false] => "neither side (its camera sees no blind-spot zone)",
                }
            );
        }
        let hub = MonitorHub { enabled: true, stale, units, tx: watch::channel(Self::off()).0 };
        hub.publish(hub.status(Instant::now()));
        hub
    }

    /// Whether `[monitor]` runs.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// Runs `unit`'s monitor on a frame it captured at `at` (capture thread) and publishes.
    pub fn process(
        &self,
        unit: usize,
        at: Instant,
        sequence: u64,
        capture_unix_ns: u64,
        frame: &FrameRef<'_>,
        v: &Vehicle,
    ) {
        let Some(slot) = self.units.get(unit) else { return };
        let report = {
            let mut m = lock(&slot.monitor);
            let Some(m) = m.as_mut() else { return };
            match m.process(seconds(at), frame, v) {
                Ok(r) => r,
                Err(e) => {
                    // The frame does not fit the unit (size): the monitor cannot see.
                    tracing::warn!("blind-spot monitor, unit {:?}: {e}", slot.name);
                    m.no_signal(seconds(at))
                }
            }
        };
        // Aged from when the monitor reported (the frame's own age is in capture_unix_ns): a
        // slow render or a loaded machine delays a report, and stale_ms says how long silence
        // is tolerated.
        *lock(&slot.latest) = Some(Latest { report, at: Instant::now(), sequence, capture_unix_ns });
    }

    /// `unit` has no frame (no camera, no signal, stalled, frozen): its sides are unavailable.
    pub fn no_signal(&self, unit: usize, sequence: u64) {
        let Some(slot) = self.units.get(unit) else { return };
        let now = Instant::now();
        let report = match lock(&slot.monitor).as_mut() {
            Some(m) => m.no_signal(seconds(now)),
            None => return,
        };
        *lock(&slot.latest) = Some(Latest { report, at: now, sequence, capture_unix_ns: unix_ns_now() });
    }

    /// The combined status as of `now` (staleness applied).
    pub fn status(&self, now: Instant) -> proto::BlindSpotStatus {
        if !self.enabled {
            return Self::off();
        }
        let side = |s: Side| -> proto::BlindSpotSide {
            let mut best: Option<proto::BlindSpotSide> = None;
            let mut first_blind: Option<proto::BlindSpotSide> = None;
            for u in self.units.iter().filter(|u| u.covers[s as usize]) {
                let latest = lock(&u.latest);
                let one = match latest.as_ref() {
                    None => unavailable("starting", &u.name),
                    Some(l) if now.saturating_duration_since(l.at) > self.stale => {
                        unavailable("stale", &u.name)
                    }
                    Some(l) => {
                        let r = side_of(&l.report, s);
                        proto::BlindSpotSide {
                            state: proto_state(r.state) as i32,
                            state_name: r.state.name().into(),
                            reason: r.reason.map(|x| x.name().to_owned()).unwrap_or_default(),
                            objects: r
                                .objects
                                .iter()
                                .map(|o| proto::TrackedObject {
                                    id: o.id,
                                    x_m: o.x_m,
                                    y_m: o.y_m,
                                    vx_mps: o.vx_mps,
                                    has_ttc: o.ttc_s.is_some(),
                                    ttc_s: o.ttc_s.unwrap_or(0.0),
                                    in_blind_zone: o.in_blind,
                                    closing: o.closing,
                                })
                                .collect(),
                            unit: u.name.clone(),
                            sequence: l.sequence,
                            capture_unix_ns: l.capture_unix_ns,
                            has_ego_speed: r.speed_mps.is_some(),
                            ego_speed_mps: r.speed_mps.unwrap_or(0.0),
                            speed_source: match r.speed_source {
                                Some(mirrorview_monitor::SpeedSource::Can) => "can".into(),
                                Some(mirrorview_monitor::SpeedSource::Ground) => "ground".into(),
                                None => String::new(),
                            },
                        }
                    }
                };
                let state =
                    proto::MonitorState::try_from(one.state).unwrap_or(proto::MonitorState::Unavailable);
                if state == proto::MonitorState::Unavailable {
                    first_blind.get_or_insert(one);
                    continue;
                }
                let r = rank(state_of(state));
                if best.as_ref().is_none_or(|b| {
                    rank(state_of(
                        proto::MonitorState::try_from(b.state).unwrap_or(proto::MonitorState::Unavailable),
                    )) < r
                }) {
                    best = Some(one);
                }
            }
            best.or(first_blind).unwrap_or_else(|| unavailable("not_covered", ""))
        };
        proto::BlindSpotStatus {
            left: Some(side(Side::Left)),
            right: Some(side(Side::Right)),
            unix_ns: unix_ns_now(),
            enabled: true,
        }
    }

    /// Publishes `next` (a [`Self::status`]) when it changed: through `Hub::monitor_changed`
    /// (after each frame a capture thread hands in, and from the watchdog every [`REFRESH`]),
    /// which tells the vehicle side first, so a client that sees a state here finds it in the
    /// vehicle state too.
    pub fn publish(&self, next: proto::BlindSpotStatus) {
        self.tx.send_if_modified(|s| {
            let same = s.left == next.left && s.right == next.right && s.enabled == next.enabled;
            if !same {
                *s = next;
            }
            !same
        });
    }

    /// Follows the published status.
    pub fn watch(&self) -> watch::Receiver<proto::BlindSpotStatus> {
        self.tx.subscribe()
    }

    /// Each side's state in `s` (left, right).
    pub fn states(s: &proto::BlindSpotStatus) -> [proto::MonitorState; 2] {
        [&s.left, &s.right].map(|x| {
            x.as_ref()
                .and_then(|x| proto::MonitorState::try_from(x.state).ok())
                .unwrap_or(proto::MonitorState::Unavailable)
        })
    }
}

/// A tracked vehicle's assumed box (m): it is tracked by its front and its side nearest the ego;
/// the page outlines a car of this size behind and beyond those.
pub(crate) const OUTLINE_BOX_M: [f64; 3] = [4.5, 1.8, 1.5];

impl MonitorHub {
    /// Where `unit`'s views show a tracked object: per view, the bounding rectangle
    /// `[i0, j0, i1, j1]` (output pixels, clipped to the image) of a car-sized box
    /// ([`OUTLINE_BOX_M`]) with its front at `x_m` and its near side at `y_m` (vehicle frame),
    /// through each view's exact inverse; views that do not show it are left out.
    pub fn outlines(&self, unit: &str, x_m: f64, y_m: f64) -> Vec<(String, [f64; 4])> {
        let Some(u) = self.units.iter().find(|u| u.name == unit) else { return Vec::new() };
        let [l, w, h] = OUTLINE_BOX_M;
        let far = if y_m >= 0.0 { y_m + w } else { y_m - w };
        let mut corners = Vec::with_capacity(8);
        for x in [x_m, x_m - l] {
            for y in [y_m, far] {
                for z in [0.0, h] {
                    let p = mirrorview_optics::Vec3::new(x, y, z) - u.mount.position_m;
                    corners.push(u.mount.mirror_from_vehicle.apply(p) * 1e3);
                }
            }
        }
        let mut out = Vec::new();
        for (name, prepared, vw, vh) in &u.views {
            let px: Option<Vec<[f64; 2]>> =
                corners.iter().map(|c| prepared.pixel_of(*c, u.focus_mm)).collect();
            let Some(px) = px else { continue };
            let (mut i0, mut j0, mut i1, mut j1) =
                (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
            for [i, j] in px {
                (i0, j0, i1, j1) = (i0.min(i), j0.min(j), i1.max(i), j1.max(j));
            }
            let (wf, hf) = (f64::from(*vw), f64::from(*vh));
            // A box wider than the view (a panorama's seam between corners) says nothing useful.
            if i1 < 0.0 || j1 < 0.0 || i0 > wf || j0 > hf || i1 - i0 > wf * 0.9 {
                continue;
            }
            out.push((name.clone(), [i0.max(0.0), j0.max(0.0), i1.min(wf), j1.min(hf)]));
        }
        out
    }
}

fn state_of(p: proto::MonitorState) -> State {
    match p {
        proto::MonitorState::Clear => State::Clear,
        proto::MonitorState::Occupied => State::Occupied,
        proto::MonitorState::Closing => State::Closing,
        proto::MonitorState::Alert => State::Alert,
        _ => State::Unavailable,
    }
}

/// A monotonic instant as seconds since a process-wide origin (the monitor's time axis).
fn seconds(t: Instant) -> f64 {
    static ORIGIN: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    let origin = *ORIGIN.get_or_init(|| t.checked_sub(Duration::from_secs(1)).unwrap_or(t));
    t.saturating_duration_since(origin).as_secs_f64()
}

/// A speed in `unit` (a DBC signal's unit) in m/s, when the unit is one of km/h, m/s, mph.
pub(crate) fn mps_from(value: f64, unit: &str) -> Option<f64> {
    let k = match unit.trim().to_ascii_lowercase().as_str() {
        "km/h" | "kph" | "kmh" | "km/hr" => 1.0 / 3.6,
        "m/s" | "mps" => 1.0,
        "mph" | "mi/h" => 0.447_04,
        _ => return None,
    };
    Some(value * k).filter(|v| v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speed_units() {
        assert_eq!(mps_from(90.0, "km/h"), Some(25.0));
        assert_eq!(mps_from(25.0, "m/s"), Some(25.0));
        assert!((mps_from(10.0, "MPH").unwrap_or(0.0) - 4.4704).abs() < 1e-12);
        assert_eq!(mps_from(1.0, "furlong/fortnight"), None);
        assert_eq!(mps_from(f64::NAN, "m/s"), None);
    }

    #[test]
    fn disabled_is_unavailable_on_both_sides() {
        let h = MonitorHub::disabled();
        let s = h.status(Instant::now());
        assert!(!s.enabled);
        for side in [s.left, s.right] {
            let side = side.unwrap_or_default();
            assert_eq!(side.state, proto::MonitorState::Unavailable as i32);
            assert_eq!(side.reason, "disabled");
        }
    }
}
