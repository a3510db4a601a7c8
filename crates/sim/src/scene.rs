//! Scenes in TOML: the optics config they use, the mount, primitives (ground, boxes, vehicles,
//! walls, poles, sky), time and effects. Coordinates are the vehicle frame (ISO 8855: x forward,
//! y left, z up, metres, ground at z = 0). Unknown keys and impossible values are errors naming
//! them.

use std::path::Path;

use mirrorview_optics::Vec3;
use mirrorview_restore::{Config, MountConfig, Restorer};

use crate::effects::{Effect, EffectConfig};
use crate::error::{Error, Result};

/// A scene file.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneConfig {
    /// Path of the mirror/camera config (`[mirror]`, `[camera]`, views), relative to the scene.
    pub optics: String,
    /// Mount of the mirror frame in the vehicle frame (default: the optics file's).
    #[serde(default)]
    pub mount: Option<MountConfig>,
    /// Seed of every random effect (noise).
    #[serde(default)]
    pub seed: u64,
    /// Frames per second and duration of the sequence.
    #[serde(default)]
    pub time: TimeConfig,
    /// Sky gradient.
    #[serde(default)]
    pub sky: SkyConfig,
    /// The ground plane `z = 0` (absent: no ground, the sky continues below the horizon).
    #[serde(default)]
    pub ground: Option<GroundConfig>,
    /// Boxes (the paper's open parallelepiped, curbs, obstacles).
    #[serde(default)]
    pub boxes: Vec<BoxConfig>,
    /// Vehicles: textured boxes, usually moving.
    #[serde(default)]
    pub vehicles: Vec<BoxConfig>,
    /// Vertical walls.
    #[serde(default)]
    pub walls: Vec<WallConfig>,
    /// Vertical poles.
    #[serde(default)]
    pub poles: Vec<PoleConfig>,
    /// Effects to render, in order; none by default.
    #[serde(default)]
    pub effects: Vec<EffectConfig>,
    /// Planar calibration targets (checkerboards) at poses near the mirror.
    #[serde(default)]
    pub targets: Vec<crate::target::TargetConfig>,
    /// The ego vehicle's motion (absent: standing still).
    #[serde(default)]
    pub ego: Option<EgoMotionConfig>,
    /// The blind-spot zones the truth's occupancy is stated for (absent: the defaults, which
    /// are also the monitor's).
    #[serde(default)]
    pub monitor: Option<mirrorview_monitor::MonitorConfig>,
}

/// `[ego]`: the ego vehicle's speed along its x axis. The road and everything on it (ground,
/// lane marks, boxes, walls, poles) move at −speed in the vehicle frame; vehicles' velocities
/// stay relative to the ego. Give `speed_mps` or `profile`, not both.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EgoMotionConfig {
    /// A constant speed (m/s), [-20, 70].
    #[serde(default)]
    pub speed_mps: Option<f64>,
    /// A speed profile: `[[t_s, speed_mps], …]`, times strictly increasing from ≥ 0, linear in
    /// between, constant before the first and after the last point.
    #[serde(default)]
    pub profile: Option<Vec<[f64; 2]>>,
}

/// The ego's validated motion: a piecewise-linear speed over time.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EgoMotion {
    /// `(t_s, speed_mps)` points (empty: standing still).
    points: Vec<(f64, f64)>,
}

impl EgoMotion {
    /// Speed at `t` (m/s).
    pub fn speed_mps(&self, t: f64) -> f64 {
        let p = &self.points;
        match p.len() {
            0 => 0.0,
            _ if t <= p[0].0 => p[0].1,
            _ => {
                for w in p.windows(2) {
                    let ((t0, v0), (t1, v1)) = (w[0], w[1]);
                    if t <= t1 {
                        return v0 + (v1 - v0) * (t - t0) / (t1 - t0);
                    }
                }
                p[p.len() - 1].1
            }
        }
    }

    /// Distance travelled from time 0 to `t` (m): the integral of the speed (exact for the
    /// piecewise-linear profile: trapezoids).
    pub fn displacement_m(&self, t: f64) -> f64 {
        let p = &self.points;
        let Some(&(t_first, v_first)) = p.first() else { return 0.0 };
        // Constant v_first up to the first point.
        if t <= t_first {
            return t * v_first;
        }
        let mut acc = t_first * v_first;
        for w in p.windows(2) {
            let ((t0, v0), (t1, v1)) = (w[0], w[1]);
            let end = t.min(t1);
            let v_end = v0 + (v1 - v0) * (end - t0) / (t1 - t0);
            acc += (end - t0) * (v0 + v_end) / 2.0;
            if t <= t1 {
                return acc;
            }
        }
        // Constant after the last point.
        let (t_last, v_last) = p[p.len() - 1];
        acc + (t - t_last) * v_last
    }

    /// Whether the ego moves at any time.
    pub fn moves(&self) -> bool {
        self.points.iter().any(|p| p.1 != 0.0)
    }
}

impl EgoMotionConfig {
    fn build(&self) -> Result<EgoMotion> {
        let speed = |field: String, v: f64| {
            if v.is_finite() && (-20.0..=70.0).contains(&v) {
                Ok(v)
            } else {
                Err(bad(field, v, "in [-20, 70] m/s"))
            }
        };
        match (self.speed_mps, &self.profile) {
            (Some(_), Some(_)) => Err(bad("ego.profile", "(set)", "absent when ego.speed_mps is given")),
            (None, None) => Ok(EgoMotion::default()),
            (Some(v), None) => Ok(EgoMotion { points: vec![(0.0, speed("ego.speed_mps".into(), v)?)] }),
            (None, Some(pts)) => {
                if pts.is_empty() {
                    return Err(bad("ego.profile", "[]", "at least one [t_s, speed_mps] point"));
                }
                let mut out: Vec<(f64, f64)> = Vec::with_capacity(pts.len());
                for (i, [t, v]) in pts.iter().copied().enumerate() {
                    let after = out.last().map_or(0.0, |l| l.0);
                    if !(t.is_finite() && t >= 0.0 && (out.is_empty() || t > after)) {
                        return Err(bad(
                            format!("ego.profile[{i}][0]"),
                            t,
                            "finite, ≥ 0, after the previous point's time",
                        ));
                    }
                    out.push((t, speed(format!("ego.profile[{i}][1]"), v)?));
                }
                Ok(EgoMotion { points: out })
            }
        }
    }
}

/// A vehicle as the truth states it at time 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleBox {
    /// Index in `[[vehicles]]`.
    pub index: usize,
    /// Centre at time 0 (m).
    pub center_m: Vec3,
    /// Size (m).
    pub size_m: [f64; 3],
    /// Heading (rad).
    pub yaw_rad: f64,
    /// Velocity relative to the ego (m/s).
    pub velocity_mps: Vec3,
}

impl VehicleBox {
    /// The footprint at time `t` (s).
    pub fn footprint(&self, t: f64) -> mirrorview_monitor::Footprint {
        let c = self.center_m + self.velocity_mps * t;
        mirrorview_monitor::Footprint {
            center_m: [c.x, c.y],
            size_m: [self.size_m[0], self.size_m[1]],
            yaw_rad: self.yaw_rad,
            velocity_mps: [self.velocity_mps.x, self.velocity_mps.y],
        }
    }
}

/// `[time]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeConfig {
    /// Frames per second, (0, 1000].
    pub fps: f64,
    /// Sequence length in seconds (0: a still scene).
    #[serde(default)]
    pub duration_s: f64,
}

impl Default for TimeConfig {
    fn default() -> Self {
        TimeConfig { fps: 30.0, duration_s: 0.0 }
    }
}

/// `[sky]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkyConfig {
    /// Colour straight up.
    pub zenith: [u8; 3],
    /// Colour at the horizon.
    pub horizon: [u8; 3],
}

impl Default for SkyConfig {
    fn default() -> Self {
        SkyConfig { zenith: [70, 120, 200], horizon: [200, 215, 230] }
    }
}

/// `[ground]`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundConfig {
    /// `checkerboard` or `asphalt`.
    pub kind: String,
    /// Checkerboard: square side (m).
    #[serde(default)]
    pub square_m: Option<f64>,
    /// Checkerboard: the two colours; asphalt: the surface colour (first).
    #[serde(default)]
    pub colors: Option<Vec<[u8; 3]>>,
    /// Asphalt: lane markings.
    #[serde(default)]
    pub lanes: Option<LanesConfig>,
}

/// `[ground.lanes]`: lines parallel to x at `y = first_line_y_m + k·width_m`, `k = 0..=count`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LanesConfig {
    /// Lane width (m).
    pub width_m: f64,
    /// Number of lanes.
    pub count: u32,
    /// y of the first line (m).
    pub first_line_y_m: f64,
    /// Line width (m), default 0.15.
    #[serde(default)]
    pub line_width_m: Option<f64>,
    /// Inner lines are dashed: dash length (m), default 3.
    #[serde(default)]
    pub dash_m: Option<f64>,
    /// Gap length (m), default 9.
    #[serde(default)]
    pub gap_m: Option<f64>,
}

/// `[[boxes]]` / `[[vehicles]]`: an oriented box.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxConfig {
    /// Centre at time 0 (m).
    pub center_m: [f64; 3],
    /// Size along its own x, y, z (m), each > 0.
    pub size_m: [f64; 3],
    /// Rotation about z (degrees).
    #[serde(default)]
    pub yaw_deg: f64,
    /// Base colour.
    pub color: [u8; 3],
    /// `solid` (default for boxes), `checker`, or `vehicle` (default for vehicles: windows, tyres).
    #[serde(default)]
    pub texture: Option<String>,
    /// Checker square (m), default 0.1.
    #[serde(default)]
    pub square_m: Option<f64>,
    /// Faces left open (`+x`, `-x`, `+y`, `-y`, `+z`, `-z`, in the box's frame).
    #[serde(default)]
    pub open: Vec<String>,
    /// Linear velocity (m/s).
    #[serde(default)]
    pub velocity_mps: [f64; 3],
}

/// `[[walls]]`: a vertical rectangle from `from_m` to `to_m` (ground xy), `height_m` tall.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallConfig {
    /// One end on the ground (m).
    pub from_m: [f64; 2],
    /// The other end (m).
    pub to_m: [f64; 2],
    /// Height (m).
    pub height_m: f64,
    /// Colour.
    pub color: [u8; 3],
    /// `solid` (default) or `checker`.
    #[serde(default)]
    pub texture: Option<String>,
    /// Checker square (m), default 0.25.
    #[serde(default)]
    pub square_m: Option<f64>,
}

/// `[[poles]]`: a vertical cylinder standing on the ground.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoleConfig {
    /// Axis position on the ground (m).
    pub base_m: [f64; 2],
    /// Radius (m).
    pub radius_m: f64,
    /// Height (m).
    pub height_m: f64,
    /// Colour.
    pub color: [u8; 3],
    /// Linear velocity (m/s, horizontal).
    #[serde(default)]
    pub velocity_mps: [f64; 2],
}

/// Surface patterns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Texture {
    /// One colour.
    Solid,
    /// Checker of the colour and a darker shade, square side in m.
    Checker(f64),
    /// A car body: windows band and tyres band darker.
    Vehicle,
}

/// A rectangle: centre, unit axes `u`, `v`, half extents, normal; optionally moving.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Face {
    /// Centre at time 0 (m).
    pub center: Vec3,
    /// In-plane unit axis.
    pub u: Vec3,
    /// In-plane unit axis (vertical for side faces).
    pub v: Vec3,
    /// Half extents along `u`, `v`.
    pub half: [f64; 2],
    /// Unit normal.
    pub n: Vec3,
    /// Colour.
    pub color: [u8; 3],
    /// Pattern.
    pub texture: Texture,
    /// Velocity (m/s).
    pub velocity: Vec3,
    /// Index of the object the face belongs to (motion blur groups faces by object).
    pub object: usize,
    /// Part of the road (boxes, walls): moves at −ego speed on top of `velocity`; vehicles' faces
    /// are not (their velocity is relative to the ego).
    pub road: bool,
}

/// A vertical cylinder.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pole {
    /// Axis position (m).
    pub base: [f64; 2],
    /// Radius (m).
    pub radius: f64,
    /// Height (m).
    pub height: f64,
    /// Colour.
    pub color: [u8; 3],
    /// Velocity (m/s, horizontal).
    pub velocity: [f64; 2],
}

/// Ground materials.
#[derive(Clone, Debug, PartialEq)]
pub enum Ground {
    /// Squares of `square_m`, two colours.
    Checkerboard {
        /// Square side (m).
        square_m: f64,
        /// The two colours.
        colors: [[u8; 3]; 2],
    },
    /// Asphalt with optional lane lines.
    Asphalt {
        /// Surface colour.
        color: [u8; 3],
        /// Lines.
        lanes: Option<Lanes>,
    },
}

/// Validated lane markings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lanes {
    /// Lane width (m).
    pub width_m: f64,
    /// Lanes.
    pub count: u32,
    /// y of the first line (m).
    pub first_line_y_m: f64,
    /// Line width (m).
    pub line_width_m: f64,
    /// Dash (m).
    pub dash_m: f64,
    /// Gap (m).
    pub gap_m: f64,
}

/// A validated scene, ready to render.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Optics, mount and views.
    pub restorer: Restorer,
    /// Seed of random effects.
    pub seed: u64,
    /// Frames per second.
    pub fps: f64,
    /// Duration (s).
    pub duration_s: f64,
    /// Sky.
    pub sky: SkyConfig,
    /// Ground.
    pub ground: Option<Ground>,
    /// Rectangles of boxes, vehicles and walls.
    pub faces: Vec<Face>,
    /// Poles.
    pub poles: Vec<Pole>,
    /// Effects in order.
    pub effects: Vec<Effect>,
    /// Swept bounds of each moving object: (object index, min, max at time 0, velocity).
    pub movers: Vec<(usize, Vec3, Vec3, Vec3)>,
    /// Calibration targets.
    pub targets: Vec<crate::target::Board>,
    /// The rig as rendered when the `misalignment` effect poses the mirror (built once here, not
    /// per pixel).
    pub(crate) posed_rig: Option<mirrorview_optics::Rig>,
    /// The camera as rendered: the optics' intrinsics with `lens_distortion` / `intrinsics`.
    pub(crate) lens: RenderedCamera,
    /// The ego's motion.
    pub ego: EgoMotion,
    /// The vehicles, for the truth and their contact shadows.
    pub vehicles: Vec<VehicleBox>,
    /// The zones the truth's occupancy is stated for.
    pub zones: mirrorview_monitor::Zones,
}

fn bad(field: impl Into<String>, value: impl std::fmt::Debug, allowed: impl Into<String>) -> Error {
    Error::BadField { field: field.into(), value: format!("{value:?}"), allowed: allowed.into() }
}

fn positive(field: String, v: f64) -> Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(bad(field, v, "finite and > 0"))
    }
}

fn finite3(field: String, v: [f64; 3]) -> Result<Vec3> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(Vec3::from(v))
    } else {
        Err(bad(field, v, "finite"))
    }
}

fn texture(
    field: String,
    name: Option<&str>,
    default: Texture,
    square: Option<f64>,
    default_sq: f64,
) -> Result<Texture> {
    Ok(match name {
        None => default,
        Some("solid") => Texture::Solid,
        Some("checker") => {
            Texture::Checker(positive(format!("{field}.square_m"), square.unwrap_or(default_sq))?)
        }
        Some("vehicle") => Texture::Vehicle,
        Some(other) => return Err(bad(format!("{field}.texture"), other, "solid, checker or vehicle")),
    })
}

impl SceneConfig {
    /// Reads a scene file and the optics config it names (relative to the scene's folder).
    pub fn load(path: &Path) -> Result<Scene> {
        Self::load_with_effects(path, &[])
    }

    /// [`Self::load`], with `extra` effects appended to the scene's own (a scene re-run with
    /// noise, defocus or an exposure change).
    pub fn load_with_effects(path: &Path, extra: &[EffectConfig]) -> Result<Scene> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| Error::Load { what: format!("reading {}: {e}", path.display()) })?;
        let mut cfg: SceneConfig = toml::from_str(&text)
            .map_err(|e| Error::Load { what: format!("parsing {}: {e}", path.display()) })?;
        let optics_path = path.parent().unwrap_or(Path::new(".")).join(&cfg.optics);
        let optics_text = std::fs::read_to_string(&optics_path).map_err(|e| Error::Load {
            what: format!("optics = {:?}: reading {}: {e}", cfg.optics, optics_path.display()),
        })?;
        let optics: Config = toml::from_str(&optics_text)
            .map_err(|e| Error::Load { what: format!("parsing {}: {e}", optics_path.display()) })?;
        cfg.effects.extend_from_slice(extra);
        cfg.build(optics)
    }

    /// Validates against an already parsed optics config.
    pub fn build(&self, mut optics: Config) -> Result<Scene> {
        if let Some(m) = self.mount {
            optics.mount = Some(m);
        }
        let restorer = optics.build()?;
        let t = self.time;
        if !(t.fps.is_finite() && t.fps > 0.0 && t.fps <= 1000.0) {
            return Err(bad("time.fps", t.fps, "in (0, 1000]"));
        }
        if !(t.duration_s.is_finite() && (0.0..=3600.0).contains(&t.duration_s)) {
            return Err(bad("time.duration_s", t.duration_s, "in [0, 3600] seconds"));
        }
        let ground = match &self.ground {
            None => None,
            Some(g) => Some(match g.kind.as_str() {
                "checkerboard" => {
                    let colors = match g.colors.as_deref() {
                        None => [[235, 235, 235], [30, 30, 30]],
                        Some([a, b]) => [*a, *b],
                        Some(other) => {
                            return Err(bad("ground.colors", other, "two colours for a checkerboard"))
                        }
                    };
                    if g.lanes.is_some() {
                        return Err(bad("ground.lanes", "(set)", "absent for a checkerboard"));
                    }
                    Ground::Checkerboard {
                        square_m: positive("ground.square_m".into(), g.square_m.unwrap_or(0.5))?,
                        colors,
                    }
                }
                "asphalt" => {
                    let color = match g.colors.as_deref() {
                        None => [85, 85, 90],
                        Some([a]) => *a,
                        Some(other) => return Err(bad("ground.colors", other, "one colour for asphalt")),
                    };
                    if g.square_m.is_some() {
                        return Err(bad("ground.square_m", "(set)", "absent for asphalt"));
                    }
                    let lanes = match g.lanes {
                        None => None,
                        Some(l) => {
                            if l.count == 0 || l.count > 16 {
                                return Err(bad("ground.lanes.count", l.count, "in [1, 16]"));
                            }
                            if !l.first_line_y_m.is_finite() {
                                return Err(bad("ground.lanes.first_line_y_m", l.first_line_y_m, "finite"));
                            }
                            Some(Lanes {
                                width_m: positive("ground.lanes.width_m".into(), l.width_m)?,
                                count: l.count,
                                first_line_y_m: l.first_line_y_m,
                                line_width_m: positive(
                                    "ground.lanes.line_width_m".into(),
                                    l.line_width_m.unwrap_or(0.15),
                                )?,
                                dash_m: positive("ground.lanes.dash_m".into(), l.dash_m.unwrap_or(3.0))?,
                                gap_m: positive("ground.lanes.gap_m".into(), l.gap_m.unwrap_or(9.0))?,
                            })
                        }
                    };
                    Ground::Asphalt { color, lanes }
                }
                other => return Err(bad("ground.kind", other, "checkerboard or asphalt")),
            }),
        };
        let mut faces = Vec::new();
        let mut vehicles = Vec::new();
        let mut movers = Vec::new();
        let mut object = 0usize;
        for (list, name, default_tex) in
            [(&self.boxes, "boxes", Texture::Solid), (&self.vehicles, "vehicles", Texture::Vehicle)]
        {
            for (i, b) in list.iter().enumerate() {
                let f = format!("{name}[{i}]");
                let c = finite3(format!("{f}.center_m"), b.center_m)?;
                let mut size = [0.0; 3];
                for (k, s) in b.size_m.iter().enumerate() {
                    size[k] = positive(format!("{f}.size_m"), *s)?;
                }
                if !(b.yaw_deg.is_finite() && b.yaw_deg.abs() <= 360.0) {
                    return Err(bad(format!("{f}.yaw_deg"), b.yaw_deg, "finite, in [-360, 360]"));
                }
                let vel = finite3(format!("{f}.velocity_mps"), b.velocity_mps)?;
                let tex = texture(f.clone(), b.texture.as_deref(), default_tex, b.square_m, 0.1)?;
                for o in &b.open {
                    if !["+x", "-x", "+y", "-y", "+z", "-z"].contains(&o.as_str()) {
                        return Err(bad(format!("{f}.open"), o, "faces among +x, -x, +y, -y, +z, -z"));
                    }
                }
                let (sy, cy) = b.yaw_deg.to_radians().sin_cos();
                let ax = [Vec3::new(cy, sy, 0.0), Vec3::new(-sy, cy, 0.0), Vec3::new(0.0, 0.0, 1.0)];
                let half = [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0];
                for (k, axis_name) in ["x", "y", "z"].iter().enumerate() {
                    for sign in [1.0, -1.0] {
                        let label = format!("{}{axis_name}", if sign > 0.0 { "+" } else { "-" });
                        if b.open.contains(&label) {
                            continue;
                        }
                        let (a1, a2) = ((k + 1) % 3, (k + 2) % 3);
                        // Side faces keep v vertical so textures read upright.
                        let (ui, vi) = if k == 2 {
                            (a1, a2)
                        } else if a1 == 2 {
                            (a2, a1)
                        } else {
                            (a1, a2)
                        };
                        faces.push(Face {
                            center: c + ax[k] * (sign * half[k]),
                            u: ax[ui],
                            v: ax[vi],
                            half: [half[ui], half[vi]],
                            n: ax[k] * sign,
                            color: b.color,
                            texture: tex,
                            velocity: vel,
                            object,
                            road: name == "boxes",
                        });
                    }
                }
                if name == "vehicles" {
                    vehicles.push(VehicleBox {
                        index: i,
                        center_m: c,
                        size_m: size,
                        yaw_rad: b.yaw_deg.to_radians(),
                        velocity_mps: vel,
                    });
                }
                if vel != Vec3::ZERO {
                    let r = half[0].hypot(half[1]);
                    movers.push((object, c - Vec3::new(r, r, half[2]), c + Vec3::new(r, r, half[2]), vel));
                }
                object += 1;
            }
        }
        for (i, w) in self.walls.iter().enumerate() {
            let f = format!("walls[{i}]");
            let (a, b) = (
                finite3(format!("{f}.from_m"), [w.from_m[0], w.from_m[1], 0.0])?,
                finite3(format!("{f}.to_m"), [w.to_m[0], w.to_m[1], 0.0])?,
            );
            let h = positive(format!("{f}.height_m"), w.height_m)?;
            let along = b - a;
            let len = along.length();
            if !(len > 0.0) {
                return Err(bad(format!("{f}.to_m"), w.to_m, "different from from_m"));
            }
            let u = along * (1.0 / len);
            faces.push(Face {
                center: (a + b) * 0.5 + Vec3::new(0.0, 0.0, h / 2.0),
                u,
                v: Vec3::new(0.0, 0.0, 1.0),
                half: [len / 2.0, h / 2.0],
                n: u.cross(Vec3::new(0.0, 0.0, 1.0)),
                color: w.color,
                texture: texture(f, w.texture.as_deref(), Texture::Solid, w.square_m, 0.25)?,
                velocity: Vec3::ZERO,
                object,
                road: true,
            });
            object += 1;
        }
        let mut poles = Vec::new();
        for (i, p) in self.poles.iter().enumerate() {
            let f = format!("poles[{i}]");
            if !p.base_m.iter().all(|v| v.is_finite()) {
                return Err(bad(format!("{f}.base_m"), p.base_m, "finite"));
            }
            if !p.velocity_mps.iter().all(|v| v.is_finite()) {
                return Err(bad(format!("{f}.velocity_mps"), p.velocity_mps, "finite"));
            }
            let pole = Pole {
                base: p.base_m,
                radius: positive(format!("{f}.radius_m"), p.radius_m)?,
                height: positive(format!("{f}.height_m"), p.height_m)?,
                color: p.color,
                velocity: p.velocity_mps,
            };
            if pole.velocity != [0.0, 0.0] {
                let (r, b) = (pole.radius, pole.base);
                movers.push((
                    object,
                    Vec3::new(b[0] - r, b[1] - r, 0.0),
                    Vec3::new(b[0] + r, b[1] + r, pole.height),
                    Vec3::new(pole.velocity[0], pole.velocity[1], 0.0),
                ));
            }
            object += 1;
            poles.push(pole);
        }
        let effects = self.effects.iter().enumerate().map(|(i, e)| e.build(i)).collect::<Result<Vec<_>>>()?;
        let targets = self
            .targets
            .iter()
            .enumerate()
            .map(|(k, t)| t.build(k, &restorer.mount))
            .collect::<Result<Vec<_>>>()?;
        let posed_rig = effects.iter().find_map(|e| match e {
            Effect::Misalignment { pose } => Some(restorer.rig.with_pose(*pose)),
            _ => None,
        });
        let lens = RenderedCamera::of(&restorer.rig, &effects)?;
        let ego = self.ego.as_ref().map(EgoMotionConfig::build).transpose()?.unwrap_or_default();
        let monitor = self.monitor.unwrap_or_default();
        let zones = monitor.zones.build(&monitor.ego).map_err(|e| Error::Load { what: e.to_string() })?;
        Ok(Scene {
            ego,
            vehicles,
            zones,
            posed_rig,
            lens,
            targets,
            restorer,
            seed: self.seed,
            fps: t.fps,
            duration_s: t.duration_s,
            sky: self.sky,
            ground,
            faces,
            poles,
            effects,
            movers,
        })
    }
}

impl Scene {
    /// Every vehicle's box at time `t` (s).
    pub fn truth_vehicles(&self, t: f64) -> Vec<crate::target::TruthVehicle> {
        self.vehicles
            .iter()
            .map(|v| {
                let c = v.center_m + v.velocity_mps * t;
                let fp = v.footprint(t);
                crate::target::TruthVehicle {
                    vehicle: v.index,
                    center_m: [c.x, c.y, c.z],
                    size_m: v.size_m,
                    yaw_deg: v.yaw_rad.to_degrees(),
                    velocity_mps: v.velocity_mps.to_array(),
                    front_x_m: fp.front_x_m(),
                    ttc_s: self.zones.ttc_s(fp.front_x_m(), v.velocity_mps.x),
                }
            })
            .collect()
    }

    /// What each side's zones hold at time `t` (s).
    pub fn truth_zones(&self, t: f64) -> crate::target::TruthZones {
        use mirrorview_monitor::Side;
        let side = |s: Side| {
            let mut out = crate::target::TruthSide::default();
            for v in &self.vehicles {
                let o = self.zones.occupancy(s, &v.footprint(t));
                if o.in_blind {
                    out.blind.push(v.index);
                }
                if o.closing {
                    out.closing.push(v.index);
                }
            }
            out.state = if !out.blind.is_empty() {
                "occupied"
            } else if !out.closing.is_empty() {
                "closing"
            } else {
                "clear"
            };
            out
        };
        crate::target::TruthZones { left: side(Side::Left), right: side(Side::Right) }
    }

    /// Number of frames of the sequence (at least 1).
    pub fn frame_count(&self) -> u64 {
        ((self.duration_s * self.fps).round() as u64).max(1)
    }
}

impl Scene {
    /// The truth of frames `frames` (`(frame number, file name)`): the unit as rendered and the
    /// boards' poses.
    pub fn truth(&self, frames: &[(u64, String)]) -> crate::target::Truth {
        use crate::target::{Truth, TruthBoard, TruthCamera, TruthFrame, TruthPose};
        let mut pose = TruthPose { rotation_deg: [0.0; 3], decenter_mm: [0.0; 3] };
        for e in &self.effects {
            if let Effect::Misalignment { pose: p } = *e {
                let d = p.decenter_mm();
                pose = TruthPose {
                    rotation_deg: p.rotation_rad().map(f64::to_degrees),
                    decenter_mm: [d.x, d.y, d.z],
                };
            }
        }
        Truth {
            camera: {
                let l = &self.lens;
                let d = l.distortion;
                let field_stop = self.effects.iter().find_map(|e| match *e {
                    Effect::FieldStop { center_px, radius_px, edge_px } => {
                        Some(crate::target::TruthFieldStop {
                            center_px: center_px.unwrap_or([l.cx, l.cy]),
                            radius_px,
                            edge_px,
                        })
                    }
                    _ => None,
                });
                TruthCamera {
                    field_stop,
                    focal_px: l.fx,
                    fy_px: l.fy,
                    cx: l.cx,
                    cy: l.cy,
                    k1: d.k1,
                    k2: d.k2,
                    p1: d.p1,
                    p2: d.p2,
                }
            },
            mirror_pose: pose,
            frames: frames
                .iter()
                .map(|(k, file)| TruthFrame {
                    file: file.clone(),
                    time_s: *k as f64 / self.fps,
                    ego_speed_mps: self.ego.speed_mps(*k as f64 / self.fps),
                    ego_travel_m: self.ego.displacement_m(*k as f64 / self.fps),
                    vehicles: self.truth_vehicles(*k as f64 / self.fps),
                    zones: self.truth_zones(*k as f64 / self.fps),
                    boards: self
                        .targets
                        .iter()
                        .enumerate()
                        .map(|(i, b)| {
                            let p = b.poses[b.pose_index(*k)];
                            TruthBoard {
                                target: i,
                                cols: b.cols,
                                rows: b.rows,
                                square_mm: b.square_mm,
                                position_mm: p.position_mm,
                                rotation_deg: p.rotation_deg,
                            }
                        })
                        .collect(),
                })
                .collect(),
        }
    }
}

/// The camera a scene renders through: the optics file's, unless `lens_distortion` (radial
/// k1, k2) or `intrinsics` (any of focal lengths, principal point, k1, k2, p1, p2) says the
/// real one differs — the optics file is then the calibration's guess, this the truth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderedCamera {
    /// Focal length along x (px).
    pub fx: f64,
    /// Focal length along y (px).
    pub fy: f64,
    /// Principal point (px).
    pub cx: f64,
    /// Principal point (px).
    pub cy: f64,
    /// The lens distortion.
    pub distortion: mirrorview_optics::Distortion,
}

impl RenderedCamera {
    fn of(rig: &mirrorview_optics::Rig, effects: &[Effect]) -> Result<RenderedCamera> {
        let cam = rig.camera();
        let mut c = RenderedCamera {
            fx: cam.focal_px(),
            fy: cam.fy_px(),
            cx: cam.cx(),
            cy: cam.cy(),
            distortion: *cam.distortion(),
        };
        let listed = |n: &str| effects.iter().any(|e| e.name() == n);
        if listed("lens_distortion") && listed("intrinsics") {
            return Err(Error::Load {
                what: "effects: lens_distortion and intrinsics both set the lens; give k1/k2 in intrinsics"
                    .into(),
            });
        }
        for e in effects {
            match *e {
                Effect::LensDistortion { k1, k2 } => {
                    c.distortion = mirrorview_optics::Distortion { k1, k2, p1: 0.0, p2: 0.0 };
                }
                Effect::Intrinsics { fx, fy, cx, cy, k } => {
                    c.fx = fx.unwrap_or(c.fx);
                    // Unless given, fy keeps the optics' pixel aspect.
                    c.fy = fy.unwrap_or(c.fx * cam.aspect());
                    c.cx = cx.unwrap_or(c.cx);
                    c.cy = cy.unwrap_or(c.cy);
                    let d = c.distortion;
                    let [k1, k2, p1, p2] = [
                        k[0].unwrap_or(d.k1),
                        k[1].unwrap_or(d.k2),
                        k[2].unwrap_or(d.p1),
                        k[3].unwrap_or(d.p2),
                    ];
                    c.distortion = mirrorview_optics::Distortion::new(k1, k2, p1, p2)
                        .map_err(|e| Error::Load { what: format!("intrinsics: {e}") })?;
                    // The principal point must lie on the sensor and fy/fx in range, as the optics
                    // require.
                    mirrorview_optics::Camera::new(c.fx, c.cx, c.cy, cam.width(), cam.height(), None)
                        .and_then(|cam| cam.with_fy(c.fy))
                        .map_err(|e| Error::Load { what: format!("intrinsics: {e}") })?;
                }
                _ => {}
            }
        }
        Ok(c)
    }

    /// The normalized, undistorted image coordinates of pixel `(u, v)` (`None` where the
    /// distortion cannot be inverted).
    pub fn undistort(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        let (x, y) = ((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        if self.distortion == mirrorview_optics::Distortion::NONE {
            return Some((x, y));
        }
        self.distortion.undistort(x, y)
    }
}
