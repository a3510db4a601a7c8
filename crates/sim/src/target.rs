//! Planar calibration targets: checkerboards at known poses near the mirror, rendered like any
//! other object (the cylinder's parallax and every listed effect included), with the truth a
//! calibration needs (`Scene::truth`).
//!
//! A board's frame: origin at its first inner corner (top-left as printed), `x` along its
//! `cols` inner corners, `y` along its `rows`, `z = x × y` out of the printed face; millimetres.
//! The squares run from `−square_mm` to `cols·square_mm` in `x` (and likewise in `y`): `cols + 1`
//! by `rows + 1` squares, the square at the origin's lower-left black, and a white margin of one
//! square around them. A pose places the board in the camera's nominal frame (the mirror frame
//! of the design: pinhole at `F′`, +y toward the mirror, mm): `p = R·p_board + position_mm`,
//! `R = Rz(rz)·Ry(ry)·Rx(rx)`.

use mirrorview_optics::{Rot3, Vec3};
use mirrorview_restore::Mount;

use crate::error::{Error, Result};

/// `[[targets]]`.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetConfig {
    /// `checkerboard` (the only kind).
    pub kind: String,
    /// Inner corners along the board's x (2..=64).
    pub cols: u32,
    /// Inner corners along the board's y (2..=64).
    pub rows: u32,
    /// Square size (mm, (0, 1000]).
    pub square_mm: f64,
    /// One pose for every frame...
    #[serde(default)]
    pub pose: Option<BoardPoseConfig>,
    /// ...or one per frame, cycled (frame k shows `poses[k % len]`).
    #[serde(default)]
    pub poses: Vec<BoardPoseConfig>,
}

/// A board's pose in the camera's nominal frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardPoseConfig {
    /// Where the board's origin (first inner corner) is (mm).
    pub position_mm: [f64; 3],
    /// `[rx, ry, rz]` (degrees): `R = Rz·Ry·Rx` turns board axes into the nominal frame.
    #[serde(default)]
    pub rotation_deg: [f64; 3],
}

/// A validated board, its poses in the vehicle frame (metres) for rendering.
#[derive(Clone, Debug, PartialEq)]
pub struct Board {
    /// Inner corners along x.
    pub cols: u32,
    /// Inner corners along y.
    pub rows: u32,
    /// Square size (mm).
    pub square_mm: f64,
    /// The configured poses (nominal frame), for the truth.
    pub poses: Vec<BoardPoseConfig>,
    /// Per pose: origin (m), x axis, y axis, normal, in the vehicle frame.
    placed: Vec<[Vec3; 4]>,
}

fn bad(field: String, value: impl std::fmt::Debug, allowed: &str) -> Error {
    Error::BadField { field, value: format!("{value:?}"), allowed: allowed.into() }
}

impl TargetConfig {
    /// Validates `targets[k]` and places its poses through the mount.
    pub fn build(&self, k: usize, mount: &Mount) -> Result<Board> {
        let f = |name: &str| format!("targets[{k}].{name}");
        if self.kind != "checkerboard" {
            return Err(bad(f("kind"), &self.kind, "\"checkerboard\""));
        }
        for (name, v) in [("cols", self.cols), ("rows", self.rows)] {
            if !(2..=64).contains(&v) {
                return Err(bad(f(name), v, "inner corners in 2..=64"));
            }
        }
        if !(self.square_mm.is_finite() && self.square_mm > 0.0 && self.square_mm <= 1000.0) {
            return Err(bad(f("square_mm"), self.square_mm, "in (0, 1000] mm"));
        }
        let poses: Vec<BoardPoseConfig> = match (&self.pose, self.poses.is_empty()) {
            (Some(p), true) => vec![*p],
            (None, false) => self.poses.clone(),
            (Some(_), false) => return Err(bad(f("pose"), "(set)", "absent when poses is given")),
            (None, true) => return Err(bad(f("poses"), "[]", "a pose or a list of poses")),
        };
        let mut placed = Vec::new();
        for (j, p) in poses.iter().enumerate() {
            if !p.position_mm.iter().chain(&p.rotation_deg).all(|v| v.is_finite())
                || p.position_mm.iter().any(|v| v.abs() > 1e5)
            {
                return Err(bad(format!("targets[{k}].poses[{j}]"), p, "finite, within 100 m"));
            }
            let r = p.rotation_deg.map(f64::to_radians);
            let rot = Rot3::from_yaw_pitch_roll(r[2], r[1], r[0]);
            let (ax, ay) = (rot.apply(Vec3::new(1.0, 0.0, 0.0)), rot.apply(Vec3::new(0.0, 1.0, 0.0)));
            let to_v = |v: Vec3| mount.vehicle_from_mirror.apply(v);
            let origin = to_v(Vec3::from(p.position_mm) * 1e-3) + mount.position_m;
            placed.push([origin, to_v(ax), to_v(ay), to_v(ax.cross(ay))]);
        }
        Ok(Board { cols: self.cols, rows: self.rows, square_mm: self.square_mm, poses, placed })
    }
}

impl Board {
    /// The pose shown in frame `frame`.
    pub fn pose_index(&self, frame: u64) -> usize {
        (frame % self.poses.len() as u64) as usize
    }

    /// Where the ray `o + s·d` (vehicle frame, m) meets the board in its pose `k`, and the colour
    /// there: `(s, colour)` for `s > s_min`.
    pub fn hit(&self, k: usize, o: Vec3, d: Vec3, s_min: f64) -> Option<(f64, [f64; 3])> {
        let [origin, ax, ay, n] = self.placed[k];
        let dn = d.dot(n);
        if dn == 0.0 || !dn.is_finite() {
            return None;
        }
        let s = (origin - o).dot(n) / dn;
        if !(s > s_min) {
            return None;
        }
        let rel = (o + d * s - origin) * 1e3; // mm
        let (x, y) = (rel.dot(ax) / self.square_mm, rel.dot(ay) / self.square_mm);
        let (c, r) = (f64::from(self.cols), f64::from(self.rows));
        // The printed sheet: squares from −1 to cols (in squares), a white margin of one square.
        if !(x >= -2.0 && x <= c + 1.0 && y >= -2.0 && y <= r + 1.0) {
            return None;
        }
        let white = [235.0, 235.0, 235.0];
        if x < -1.0 || x > c || y < -1.0 || y > r {
            return Some((s, white));
        }
        let parity = (x.floor() as i64 + y.floor() as i64).rem_euclid(2);
        Some((s, if parity == 0 { [20.0, 20.0, 20.0] } else { white }))
    }
}

/// What a calibration should find: the unit the scene renders (its lens from the camera config and
/// the `lens_distortion` effect, its mirror pose from the `misalignment` effect) and each board's
/// pose per frame. `mirrorview sim --frames N --out-dir D` writes it as `truth.json`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Truth {
    /// Intrinsics and distortion as rendered.
    pub camera: TruthCamera,
    /// The mirror's pose relative to the camera, as rendered.
    pub mirror_pose: TruthPose,
    /// Per written frame, the boards in view and their poses.
    pub frames: Vec<TruthFrame>,
}

/// The rendered camera.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct TruthCamera {
    /// Focal length (px; along x).
    pub focal_px: f64,
    /// Focal length along y (px; `focal_px` unless the `intrinsics` effect says otherwise).
    pub fy_px: f64,
    /// Principal point (px).
    pub cx: f64,
    /// Principal point (px).
    pub cy: f64,
    /// Radial distortion as rendered.
    pub k1: f64,
    /// Radial distortion as rendered.
    pub k2: f64,
    /// Tangential distortion as rendered.
    pub p1: f64,
    /// Tangential distortion as rendered.
    pub p2: f64,
    /// The `field_stop` effect's image circle as rendered (absent: the lens's own circle, about
    /// the principal point).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field_stop: Option<TruthFieldStop>,
}

/// A rendered field stop.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct TruthFieldStop {
    /// Centre (px).
    pub center_px: [f64; 2],
    /// Radius at half transmission (px).
    pub radius_px: f64,
    /// Width of the soft edge (px).
    pub edge_px: f64,
}

/// The rendered mirror pose.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct TruthPose {
    /// `[rx, ry, rz]` (degrees).
    pub rotation_deg: [f64; 3],
    /// `[dx, dy, dz]` (mm).
    pub decenter_mm: [f64; 3],
}

/// One written frame.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TruthFrame {
    /// The image file's name.
    pub file: String,
    /// Scene time (s).
    pub time_s: f64,
    /// Each board and its pose in this frame.
    pub boards: Vec<TruthBoard>,
    /// The ego's speed (m/s) and its travel since time 0 (m).
    pub ego_speed_mps: f64,
    /// The ego's travel since time 0 (m).
    pub ego_travel_m: f64,
    /// Every vehicle's box in the vehicle frame.
    pub vehicles: Vec<TruthVehicle>,
    /// What the zones hold, per side.
    pub zones: TruthZones,
}

/// One vehicle in one frame (vehicle frame, ISO 8855).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct TruthVehicle {
    /// Index in `[[vehicles]]`.
    pub vehicle: usize,
    /// Box centre (m).
    pub center_m: [f64; 3],
    /// Box size (m).
    pub size_m: [f64; 3],
    /// Heading (degrees).
    pub yaw_deg: f64,
    /// Velocity relative to the ego (m/s).
    pub velocity_mps: [f64; 3],
    /// Its front (largest x of its footprint, m).
    pub front_x_m: f64,
    /// Time-to-contact with the rear bumper line (s), when closing.
    pub ttc_s: Option<f64>,
}

/// Both sides' zones in one frame.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct TruthZones {
    /// Left (+y).
    pub left: TruthSide,
    /// Right (−y).
    pub right: TruthSide,
}

/// One side's zones in one frame.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct TruthSide {
    /// Vehicles (indices) overlapping the blind-spot zone.
    pub blind: Vec<usize>,
    /// Vehicles in the closing zone with a time-to-contact within the limit.
    pub closing: Vec<usize>,
    /// The state a perfect monitor reports without a turn signal: `occupied` when the blind
    /// list is not empty, else `closing` when that list is not, else `clear`.
    pub state: &'static str,
}

/// One board in one frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct TruthBoard {
    /// Index in `[[targets]]`.
    pub target: usize,
    /// Inner corners along x.
    pub cols: u32,
    /// Inner corners along y.
    pub rows: u32,
    /// Square size (mm).
    pub square_mm: f64,
    /// Origin (first inner corner) in the nominal frame (mm).
    pub position_mm: [f64; 3],
    /// `[rx, ry, rz]` (degrees).
    pub rotation_deg: [f64; 3],
}
