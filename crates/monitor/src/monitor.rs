//! The monitor: both sides' detectors, trackers and states over one camera, fed frame by frame.

use mirrorview_restore::Restorer;

use crate::detect::{Blind, Detector, SpeedSource};
use crate::error::{bad, Result};
use crate::frame::FrameRef;
use crate::grid::Grid;
use crate::state::{Seen, SideState, State};
use crate::track::Tracker;
use crate::zones::{EgoConfig, Side, Zones, ZonesConfig};

/// A side is watched when the unit sees at least this fraction of its blind-spot zone.
pub const MIN_COVERAGE: f64 = 0.9;
/// A vehicle closes when it is at least this much faster than the ego (m/s): a track's speed
/// from a few frames scatters by about ±1 m/s.
pub const MIN_CLOSING_MPS: f64 = 1.0;
/// The ego speed above which objects standing on the road are told apart (m/s).
pub const STATIC_MIN_EGO_MPS: f64 = 3.0;

/// Whether a track moving at `vx_mps` relative to an ego at `ego_mps` stands on the road
/// (posts, guardrails, parked cars, lane marks misread): its speed over the ground
/// `vx + ego` within `max(2 m/s, 15 %)` of zero. Production blind-spot systems suppress
/// stationary objects the same way; standing still, nothing is suppressed.
pub fn is_static(vx_mps: f64, ego_mps: f64) -> bool {
    ego_mps.abs() >= STATIC_MIN_EGO_MPS && (vx_mps + ego_mps).abs() <= (0.15 * ego_mps.abs()).max(2.0)
}

/// `[monitor]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MonitorConfig {
    /// The ego vehicle's outline.
    pub ego: EgoConfig,
    /// The zones.
    pub zones: ZonesConfig,
    /// Bit-identical frames in a row after which the camera counts as frozen, [2, 1000]: a
    /// live sensor's noise makes every frame differ.
    pub frozen_frames: u32,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        MonitorConfig { ego: EgoConfig::default(), zones: ZonesConfig::default(), frozen_frames: 10 }
    }
}

/// Why a side is unavailable.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// The unit does not see this side's blind-spot zone.
    NotCovered,
    /// The camera delivers the same frame over and over.
    Frozen,
    /// No frame (the caller says so: no signal, a stalled camera).
    NoSignal,
    /// The detector cannot run on what it sees.
    Detector(Blind),
    /// Recovering: too few good frames in a row yet.
    Recovering,
}

impl Reason {
    /// A short name for logs and the wire.
    pub fn name(self) -> &'static str {
        match self {
            Reason::NotCovered => "not_covered",
            Reason::Frozen => "frozen",
            Reason::NoSignal => "no_signal",
            Reason::Detector(b) => b.name(),
            Reason::Recovering => "recovering",
        }
    }
}

/// A tracked object as reported (vehicle frame).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Object {
    /// Track id (per side).
    pub id: u32,
    /// Front x (m).
    pub x_m: f64,
    /// Nearest y to the ego (m).
    pub y_m: f64,
    /// Velocity along x relative to the ego (m/s, + overtaking).
    pub vx_mps: f64,
    /// Time-to-contact with the rear bumper line (s), when closing.
    pub ttc_s: Option<f64>,
    /// In the blind-spot zone.
    pub in_blind: bool,
    /// Closing within the limit.
    pub closing: bool,
}

/// One side's result for one frame.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SideReport {
    /// The state.
    pub state: State,
    /// Why, when unavailable.
    pub reason: Option<Reason>,
    /// Confirmed objects.
    pub objects: Vec<Object>,
    /// Ego speed the detector used (m/s), when it ran.
    pub speed_mps: Option<f64>,
    /// Where that speed came from.
    pub speed_source: Option<SpeedSource>,
}

/// Both sides for one frame.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Report {
    /// The frame's time (s).
    pub t: f64,
    /// Left.
    pub left: SideReport,
    /// Right.
    pub right: SideReport,
}

/// What the vehicle says at a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Vehicle {
    /// Speed (m/s), when a speed signal is mapped and heard.
    pub speed_mps: Option<f64>,
    /// Left turn signal on.
    pub turn_left: bool,
    /// Right turn signal on.
    pub turn_right: bool,
}

struct SideMonitor {
    side: Side,
    detector: Option<Detector>,
    tracker: Tracker,
    state: SideState,
    coverage: f64,
    /// This frame's grid, sampled before the detector runs.
    buf: Vec<f32>,
}

/// The monitor of one camera.
pub struct Monitor {
    zones: Zones,
    config: MonitorConfig,
    size: (u32, u32),
    sides: [SideMonitor; 2],
    last_hash: Option<u64>,
    same_frames: u32,
}

impl Monitor {
    /// Builds both sides' grids through `unit` (its rig, pose, distortion and mount).
    pub fn new(unit: &Restorer, config: &MonitorConfig) -> Result<Monitor> {
        if !(2..=1000).contains(&config.frozen_frames) {
            return Err(bad("monitor.frozen_frames", config.frozen_frames, "in [2, 1000]"));
        }
        let zones = config.zones.build(&config.ego)?;
        let side = |s: Side| {
            let grid = Grid::new(unit, &zones, s);
            let coverage = grid.blind_coverage();
            SideMonitor {
                side: s,
                detector: (coverage >= MIN_COVERAGE).then(|| Detector::new(grid)),
                tracker: Tracker::default(),
                state: SideState::default(),
                coverage,
                buf: Vec::new(),
            }
        };
        let cam = unit.rig.camera();
        Ok(Monitor {
            sides: [side(Side::Left), side(Side::Right)],
            zones,
            config: *config,
            size: (cam.width(), cam.height()),
            last_hash: None,
            same_frames: 0,
        })
    }

    /// The zones.
    pub fn zones(&self) -> &Zones {
        &self.zones
    }

    /// Fraction of `side`'s blind-spot zone the unit sees.
    pub fn coverage(&self, side: Side) -> f64 {
        self.sides[side as usize].coverage
    }

    /// The detector of `side`, when the unit watches it (its grid, its last residual).
    pub fn detector(&self, side: Side) -> Option<&Detector> {
        self.sides[side as usize].detector.as_ref()
    }

    /// The grid of `side`, when the unit watches it.
    pub fn grid(&self, side: Side) -> Option<&Grid> {
        self.sides[side as usize].detector.as_ref().map(Detector::grid)
    }

    /// Processes the camera frame taken at `t_s` (seconds, increasing).
    pub fn process(&mut self, t_s: f64, frame: &FrameRef<'_>, vehicle: &Vehicle) -> Result<Report> {
        if (frame.width(), frame.height()) != self.size {
            return Err(bad(
                "frame.size",
                (frame.width(), frame.height()),
                format!("the camera's {}×{}", self.size.0, self.size.1),
            ));
        }
        // Every watched side's grid sampled first: the freeze check hashes what the monitor reads
        // (35 k samples), not the whole frame (2.8 MB at 720p); identical frames give identical
        // grids, and a live sensor's noise changes them.
        let mut hasher = xxhash_rust::xxh3::Xxh3::new();
        for sm in &mut self.sides {
            if let Some(det) = &sm.detector {
                det.grid().sample(frame, &mut sm.buf);
                for v in &sm.buf {
                    hasher.update(&v.to_bits().to_le_bytes());
                }
            }
        }
        let hash = hasher.digest();
        self.same_frames = if self.last_hash == Some(hash) { self.same_frames + 1 } else { 0 };
        self.last_hash = Some(hash);
        let frozen = self.same_frames + 1 >= self.config.frozen_frames;
        let zones = self.zones;
        let mut reports = Vec::with_capacity(2);
        for sm in &mut self.sides {
            let turn = match sm.side {
                Side::Left => vehicle.turn_left,
                Side::Right => vehicle.turn_right,
            };
            let report = match &mut sm.detector {
                None => blind(sm, t_s, Reason::NotCovered),
                Some(_) if frozen => blind(sm, t_s, Reason::Frozen),
                Some(det) => match det.run(t_s, &mut sm.buf, vehicle.speed_mps) {
                    Err(b) => blind(sm, t_s, Reason::Detector(b)),
                    Ok(d) => {
                        sm.tracker.update(t_s, &d.blobs);
                        let z = zones.side(sm.side);
                        let mut objects = Vec::new();
                        for tr in sm.tracker.tracks().iter().filter(|t| t.confirmed()) {
                            let e = tr.estimate(t_s);
                            if is_static(e.vx_mps, d.speed_mps) {
                                continue;
                            }
                            let ttc_s = zones.ttc_s(e.front_x_m, e.vx_mps);
                            let in_blind = e.front_x_m >= z.blind.x_m[0] && e.rear_x_m <= z.blind.x_m[1];
                            let closing = !in_blind
                                && tr.speed_known()
                                && (z.closing.x_m[0]..=z.closing.x_m[1]).contains(&e.front_x_m)
                                && e.vx_mps >= MIN_CLOSING_MPS
                                && ttc_s.is_some_and(|t| t <= zones.config.closing_ttc_s);
                            objects.push(Object {
                                id: tr.id,
                                x_m: e.front_x_m,
                                y_m: e.near_y_m,
                                vx_mps: e.vx_mps,
                                ttc_s,
                                in_blind,
                                closing,
                            });
                        }
                        let seen = Seen::Ran {
                            occupied: objects.iter().any(|o| o.in_blind),
                            closing: objects.iter().any(|o| o.closing),
                        };
                        let state = sm.state.step(t_s, seen, turn);
                        SideReport {
                            state,
                            reason: (state == State::Unavailable).then_some(Reason::Recovering),
                            objects: if state == State::Unavailable { Vec::new() } else { objects },
                            speed_mps: Some(d.speed_mps),
                            speed_source: Some(d.speed_source),
                        }
                    }
                },
            };
            reports.push(report);
        }
        let right = reports.pop().unwrap_or_else(|| unavailable(Reason::NotCovered));
        let left = reports.pop().unwrap_or_else(|| unavailable(Reason::NotCovered));
        Ok(Report { t: t_s, left, right })
    }

    /// No frame came by `t_s` (the capture says NO SIGNAL or STALE): both sides unavailable.
    pub fn no_signal(&mut self, t_s: f64) -> Report {
        let mut out = [Reason::NoSignal; 2].map(unavailable);
        for (sm, o) in self.sides.iter_mut().zip(&mut out) {
            *o = blind(sm, t_s, if sm.detector.is_some() { Reason::NoSignal } else { Reason::NotCovered });
        }
        let [left, right] = out;
        Report { t: t_s, left, right }
    }
}

fn unavailable(reason: Reason) -> SideReport {
    SideReport {
        state: State::Unavailable,
        reason: Some(reason),
        objects: Vec::new(),
        speed_mps: None,
        speed_source: None,
    }
}

fn blind(sm: &mut SideMonitor, t_s: f64, reason: Reason) -> SideReport {
    sm.state.step(t_s, Seen::Blind, false);
    sm.tracker.reset();
    unavailable(reason)
}
