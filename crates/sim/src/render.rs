//! Backward ray tracing through the mirror: pixel → camera ray → mirror hit and reflection (optics)
//! → world ray from the hit point (so the cylinder's non-central parallax is exact) → scene →
//! colour; then the listed effects. Deterministic and parallel over rows.

use std::time::Instant;

use mirrorview_optics::Target;
use mirrorview_optics::Vec3;
use rayon::prelude::*;

use crate::effects::{gaussian, hash_unit, Effect, SHADOW_FADE_M};
use crate::error::Result;
use crate::scene::{Face, Ground, Scene, Texture};

/// Rows per parallel task.
const ROWS_PER_TASK: usize = 4;
/// Length of the simulated camera body behind the pinhole (mm), for self-occlusion.
const BODY_LENGTH_MM: f64 = 80.0;
/// Smallest ray parameter accepted as a hit (m): avoids re-hitting the surface a ray leaves.
const T_MIN_M: f64 = 1e-6;

/// One stage of a render and what it cost.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Stage {
    /// Stage name: `trace`, or an effect's name.
    pub name: &'static str,
    /// Wall time (ms); `None` for ray modifiers that run inside `trace`.
    pub ms: Option<f64>,
    /// Pixels the stage touched.
    pub pixels: u64,
}

/// What ran and how long it took.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Report {
    /// Stages in the order they ran.
    pub stages: Vec<Stage>,
    /// Total (ms).
    pub total_ms: f64,
}

impl Report {
    /// `true` when a stage of that name ran.
    pub fn ran(&self, name: &str) -> bool {
        self.stages.iter().any(|s| s.name == name)
    }
}

/// A rendered RGB8 image.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Packed RGB8 rows.
    pub rgb: Vec<u8>,
}

/// The sun direction used for shading (vehicle frame).
fn sun() -> Vec3 {
    Vec3::new(0.3, 0.5, 0.8).normalized().unwrap_or(Vec3::new(0.0, 0.0, 1.0))
}

fn scale(c: [u8; 3], k: f64) -> [f64; 3] {
    c.map(|v| f64::from(v) * k)
}

struct Ray {
    o: Vec3,
    d: Vec3,
}

impl Scene {
    fn effect(&self, name: &str) -> Option<Effect> {
        self.effects.iter().copied().find(|e| e.name() == name)
    }

    /// The unit as rendered — the optics with the `lens_distortion` and `misalignment` effects
    /// this scene lists — as a calibration would find it: what a detector reading these frames
    /// through the unit's exact model must use.
    pub fn unit_as_rendered(&self) -> Result<mirrorview_restore::Restorer> {
        let mut unit = self.restorer.clone();
        let mut rig = self.posed_rig.unwrap_or(unit.rig);
        let l = &self.lens;
        let c = rig.camera();
        if (l.fx, l.fy, l.cx, l.cy, l.distortion)
            != (c.focal_px(), c.fy_px(), c.cx(), c.cy(), *c.distortion())
        {
            let load = |e: mirrorview_optics::Error| crate::Error::Load {
                what: format!("the rendered camera: {e}"),
            };
            let cam = mirrorview_optics::Camera::new(
                l.fx,
                l.cx,
                l.cy,
                c.width(),
                c.height(),
                c.lens_half_fov().map(f64::to_degrees),
            )
            .and_then(|cam| cam.with_fy(l.fy))
            .and_then(|cam| cam.with_distortion(l.distortion))
            .map_err(load)?;
            rig = mirrorview_optics::Rig::new(*rig.mirror(), cam).with_pose(*rig.pose());
        }
        unit.rig = rig;
        Ok(unit)
    }

    /// The world ray (vehicle frame, metres) of camera pixel `(u, v)`, or `None` where the camera
    /// sees no mirror. Applies lens distortion, misalignment and self-occlusion when listed;
    /// `Err(colour)` when the camera body blocks the ray.
    fn pixel_ray(&self, u: f64, v: f64) -> Option<Result<Ray, [f64; 3]>> {
        let rig = &self.restorer.rig;
        // The camera as rendered (the optics', or the `lens_distortion` / `intrinsics` effect's):
        // the lens maps undistorted (x_u) to distorted (x_d = x_u·(1 + k1 r² + k2 r⁴) + tangential):
        // what this pixel recorded came from the undistorted ray (the optics' own inverse, Newton's
        // method to 1e-13; a pixel it cannot invert sees nothing).
        let (x, y) = self.lens.undistort(u, v)?;
        let d = Vec3::new(x, 1.0, -y);
        let (hit, dir) = match self.effect("misalignment") {
            None => {
                let t = rig.trace_camera_ray(d)?;
                (t.hit_mm, t.world_dir)
            }
            Some(Effect::Misalignment { .. }) => {
                // The unit's own backward model: p_nominal = R·p_mirror + decentre, the generic
                // ray–quadric path in the mirror's frame (mirrorview_optics::Rig::trace_unit_ray).
                let t = self.posed_rig.as_ref()?.trace_unit_ray(d)?;
                (t.hit_mm, t.world_dir)
            }
            Some(_) => return None,
        };
        if let Some(Effect::SelfOcclusion { radius_mm, color }) = self.effect("self_occlusion") {
            if hits_body(rig.mirror().c_mm(), radius_mm, hit, dir) {
                return Some(Err(color.map(f64::from)));
            }
        }
        Some(Ok(self.to_vehicle(hit, dir)))
    }

    /// Mirror-frame point (mm) and direction → vehicle-frame ray (m).
    fn to_vehicle(&self, origin_mm: Vec3, dir: Vec3) -> Ray {
        let m = &self.restorer.mount;
        Ray {
            o: m.vehicle_from_mirror.apply(origin_mm * 1e-3) + m.position_m,
            d: m.vehicle_from_mirror.apply(dir),
        }
    }

    /// Colour of the scene along a ray at time `t` (s), and the object hit (for motion blur).
    fn shade(&self, ray: &Ray, t: f64) -> [f64; 3] {
        let (o, d) = (ray.o, ray.d);
        // The road has moved back by the ego's travel: road-frame x = vehicle-frame x + ego_m.
        let ego_m = self.ego.displacement_m(t);
        let mut best = f64::INFINITY;
        let mut colour = None;
        if let Some(g) = &self.ground {
            if d.z < 0.0 {
                let s = -o.z / d.z;
                if s > T_MIN_M && s < best {
                    best = s;
                    let p = o + d * s;
                    let c = ground_colour(g, p.x + ego_m, p.y);
                    colour = Some(match self.effect("contact_shadow") {
                        Some(Effect::ContactShadow { strength }) => {
                            let k = 1.0 - strength * self.shadow_at(p.x, p.y, t);
                            c.map(|v| v * k)
                        }
                        _ => c,
                    });
                }
            }
        }
        for face in &self.faces {
            if let Some((s, c)) = hit_face(face, o, d, t, if face.road { ego_m } else { 0.0 }) {
                if s < best {
                    best = s;
                    colour = Some(c);
                }
            }
        }
        if !self.targets.is_empty() {
            let frame = (t * self.fps).round().max(0.0) as u64;
            for b in &self.targets {
                if let Some((s, c)) = b.hit(b.pose_index(frame), o, d, T_MIN_M) {
                    if s < best {
                        best = s;
                        colour = Some(c);
                    }
                }
            }
        }
        for p in &self.poles {
            let (ox, oy) = (o.x + ego_m - p.base[0] - p.velocity[0] * t, o.y - p.base[1] - p.velocity[1] * t);
            let a = d.x * d.x + d.y * d.y;
            if a <= 0.0 {
                continue;
            }
            let b = ox * d.x + oy * d.y;
            let c = ox * ox + oy * oy - p.radius * p.radius;
            let disc = b * b - a * c;
            if disc < 0.0 {
                continue;
            }
            let s = (-b - disc.sqrt()) / a;
            let z = o.z + d.z * s;
            if s > T_MIN_M && s < best && (0.0..=p.height).contains(&z) {
                best = s;
                let n = Vec3::new(ox + d.x * s, oy + d.y * s, 0.0) * (1.0 / p.radius);
                // Red and white bands every 0.25 m make a pole's straightness visible.
                let band = (z / 0.25).floor() as i64 % 2 == 0;
                let base = if band { p.color } else { [235, 235, 235] };
                colour = Some(scale(base, 0.55 + 0.45 * n.dot(sun()).abs()));
            }
        }
        colour.unwrap_or_else(|| self.sky_colour(d))
    }

    /// Contact shadow at ground point `(x, y)` (vehicle frame) at time `t`, in [0, 1]: 1 inside a
    /// vehicle's footprint, falling linearly to 0 at [`SHADOW_FADE_M`] outside it.
    fn shadow_at(&self, x: f64, y: f64, t: f64) -> f64 {
        self.vehicles
            .iter()
            .map(|v| {
                let c = v.center_m + v.velocity_mps * t;
                let (s, co) = v.yaw_rad.sin_cos();
                let (dx, dy) = (x - c.x, y - c.y);
                // In the vehicle's own axes: distance outside its rectangle.
                let (a, b) = (co * dx + s * dy, -s * dx + co * dy);
                let ox = (a.abs() - v.size_m[0] / 2.0).max(0.0);
                let oy = (b.abs() - v.size_m[1] / 2.0).max(0.0);
                (1.0 - ox.hypot(oy) / SHADOW_FADE_M).max(0.0)
            })
            .fold(0.0, f64::max)
    }

    fn sky_colour(&self, d: Vec3) -> [f64; 3] {
        let len = d.length();
        let e = if len > 0.0 { (d.z / len).clamp(-1.0, 1.0).asin() } else { 0.0 };
        let k = (e / std::f64::consts::FRAC_PI_2).max(0.0);
        let (z, h) = (self.sky.zenith, self.sky.horizon);
        let below = if e < 0.0 { 0.7 } else { 1.0 };
        std::array::from_fn(|c| (f64::from(h[c]) + (f64::from(z[c]) - f64::from(h[c])) * k) * below)
    }

    /// Whether the ray of camera pixel `(u, v)` can meet a moving object during `[t0, t1]`
    /// (slab test against each mover's swept box): motion blur resamples only those pixels.
    fn may_see_motion(&self, ray: &Ray, t0: f64, t1: f64) -> bool {
        // A moving ego moves the whole road: every pixel may blur.
        self.ego.moves()
            || self.movers.iter().any(|&(_, lo, hi, v)| {
                let (a, b) = (v * t0, v * t1);
                let lo = Vec3::new(lo.x + a.x.min(b.x), lo.y + a.y.min(b.y), lo.z + a.z.min(b.z));
                let hi = Vec3::new(hi.x + a.x.max(b.x), hi.y + a.y.max(b.y), hi.z + a.z.max(b.z));
                slab(ray, lo, hi)
            })
    }

    /// Renders the camera image at time `t` (s), frame number `frame` (for the noise), with the
    /// listed effects, and reports the stages that ran.
    pub fn render(&self, t: f64, frame: u64) -> (Image, Report) {
        let start = Instant::now();
        let cam = self.restorer.rig.camera();
        let (w, h) = (cam.width() as usize, cam.height() as usize);
        let mut report = Report::default();
        let mut acc = vec![[0f64; 3]; w * h];
        let mut seen = vec![false; w * h];
        // trace: one sample at each pixel centre.
        let t0 = Instant::now();
        acc.par_chunks_mut(w * ROWS_PER_TASK)
            .zip(seen.par_chunks_mut(w * ROWS_PER_TASK))
            .enumerate()
            .for_each(|(task, (rows, seen))| {
                for (k, (px, s)) in rows.iter_mut().zip(seen.iter_mut()).enumerate() {
                    let (u, v) = ((k % w) as f64, (task * ROWS_PER_TASK + k / w) as f64);
                    match self.pixel_ray(u, v) {
                        Some(Ok(ray)) => {
                            *px = self.shade(&ray, t);
                            *s = true;
                        }
                        Some(Err(body)) => {
                            *px = body;
                            *s = true;
                        }
                        None => {}
                    }
                }
            });
        let traced = seen.iter().filter(|&&s| s).count() as u64;
        report.stages.push(Stage { name: "trace", ms: Some(ms(t0)), pixels: traced });
        for e in &self.effects {
            if matches!(
                e,
                Effect::LensDistortion { .. }
                    | Effect::Intrinsics { .. }
                    | Effect::Misalignment { .. }
                    | Effect::SelfOcclusion { .. }
            ) {
                report.stages.push(Stage { name: e.name(), ms: None, pixels: traced });
            }
        }
        if let Some(Effect::Antialias { samples }) = self.effect("antialias") {
            let t0 = Instant::now();
            let n = samples as usize;
            // A pixel is integrated over its footprint when the footprint may reach what the
            // camera sees: its centre or one of its 8 neighbours' is seen. Integrating only the
            // pixels whose centre is seen left the outer half of every outline pixel black — the
            // outline's edge then read 0.09 px inside the geometric one on average (up to 0.5).
            let near = dilate(&seen, w, h);
            let near_count = near.iter().filter(|&&s| s).count() as u64;
            acc.par_chunks_mut(w).zip(near.par_chunks(w)).enumerate().for_each(|(j, (row, near))| {
                for (i, (px, &s)) in row.iter_mut().zip(near).enumerate() {
                    if !s {
                        continue;
                    }
                    let mut sum = [0f64; 3];
                    let mut count = 0.0;
                    for sy in 0..n {
                        for sx in 0..n {
                            let du = (sx as f64 + 0.5) / n as f64 - 0.5;
                            let dv = (sy as f64 + 0.5) / n as f64 - 0.5;
                            let c = match self.pixel_ray(i as f64 + du, j as f64 + dv) {
                                Some(Ok(ray)) => self.shade(&ray, t),
                                Some(Err(body)) => body,
                                None => [0.0; 3],
                            };
                            for ch in 0..3 {
                                sum[ch] += c[ch];
                            }
                            count += 1.0;
                        }
                    }
                    *px = sum.map(|v| v / count);
                }
            });
            report.stages.push(Stage { name: "antialias", ms: Some(ms(t0)), pixels: near_count });
        }
        if let Some(Effect::MotionBlur { samples, exposure_s }) = self.effect("motion_blur") {
            let t0 = Instant::now();
            let (ta, tb) = (t - exposure_s / 2.0, t + exposure_s / 2.0);
            let touched: u64 = acc
                .par_chunks_mut(w)
                .zip(seen.par_chunks(w))
                .enumerate()
                .map(|(j, (row, seen))| {
                    let mut n = 0;
                    for (i, (px, &s)) in row.iter_mut().zip(seen).enumerate() {
                        if !s {
                            continue;
                        }
                        let Some(Ok(ray)) = self.pixel_ray(i as f64, j as f64) else { continue };
                        if !self.may_see_motion(&ray, ta, tb) {
                            continue;
                        }
                        n += 1;
                        let mut sum = [0f64; 3];
                        for k in 0..samples {
                            let tk = ta + (tb - ta) * (f64::from(k) + 0.5) / f64::from(samples);
                            let c = self.shade(&ray, tk);
                            for ch in 0..3 {
                                sum[ch] += c[ch];
                            }
                        }
                        *px = sum.map(|v| v / f64::from(samples));
                    }
                    n
                })
                .sum();
            report.stages.push(Stage { name: "motion_blur", ms: Some(ms(t0)), pixels: touched });
        }
        for e in &self.effects {
            let t0 = Instant::now();
            let touched = match *e {
                Effect::Defocus { radius_px } => {
                    let r = radius_px.round().max(1.0) as usize;
                    box_blur(&mut acc, w, h, r);
                    box_blur(&mut acc, w, h, r);
                    traced
                }
                Effect::Vignetting { strength } => {
                    let (cx, cy) = (self.lens.cx, self.lens.cy);
                    let r_max = self.lens.fx * self.restorer.rig.tan_lens();
                    acc.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
                        for (i, px) in row.iter_mut().enumerate() {
                            let r = ((i as f64 - cx).powi(2) + (j as f64 - cy).powi(2)).sqrt() / r_max;
                            let k = (1.0 - strength * r * r).max(0.0);
                            *px = px.map(|c| c * k);
                        }
                    });
                    traced
                }
                Effect::FieldStop { center_px, radius_px, edge_px } => {
                    let [cx, cy] = center_px.unwrap_or([self.lens.cx, self.lens.cy]);
                    acc.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
                        for (i, px) in row.iter_mut().enumerate() {
                            let r = (i as f64 - cx).hypot(j as f64 - cy);
                            let k = field_stop_transmission(r, radius_px, edge_px);
                            *px = px.map(|c| c * k);
                        }
                    });
                    traced
                }
                Effect::Exposure { gain, gamma } => {
                    acc.par_iter_mut().for_each(|px| {
                        *px = px.map(|c| 255.0 * ((c * gain / 255.0).clamp(0.0, 1.0)).powf(1.0 / gamma));
                    });
                    traced
                }
                Effect::Noise { shot, read } => {
                    let seed = self.seed;
                    acc.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
                        for (i, px) in row.iter_mut().enumerate() {
                            let p = (j * w + i) as u64;
                            for (ch, c) in px.iter_mut().enumerate() {
                                let sigma = (shot * c.max(0.0) + read * read).sqrt();
                                let s = ch as u64 * 2;
                                let g =
                                    gaussian(hash_unit(seed, frame, p, s), hash_unit(seed, frame, p, s + 1));
                                *c += sigma * g;
                            }
                        }
                    });
                    traced
                }
                _ => continue,
            };
            report.stages.push(Stage { name: e.name(), ms: Some(ms(t0)), pixels: touched });
        }
        let rgb = acc.iter().flat_map(|px| px.map(|c| c.round().clamp(0.0, 255.0) as u8)).collect();
        report.total_ms = ms(start);
        (Image { width: w as u32, height: h as u32, rgb }, report)
    }

    /// Renders a view directly from the mirror's focus F — the ideal the restoration aims at: for
    /// each output pixel, the scene along the view's direction (or toward its ground point) from
    /// F, at time `t`, without effects.
    pub fn render_ground_truth(&self, view: &str, t: f64) -> Result<Image> {
        let r = &self.restorer;
        let v = r.view(view)?;
        let p = v.prepare(&r.mount);
        let (w, h) = (v.width as usize, v.height as usize);
        let f = r.rig.mirror().focus();
        let mut rgb = vec![0u8; 3 * w * h];
        rgb.par_chunks_mut(3 * w).enumerate().for_each(|(j, row)| {
            for (i, px) in row.chunks_exact_mut(3).enumerate() {
                let dir = match p.target(i as u32, j as u32) {
                    Target::Direction(d) => d,
                    Target::Point(q) => q - f,
                };
                let c = self.shade(&self.to_vehicle(f, dir), t);
                for ch in 0..3 {
                    px[ch] = c[ch].round().clamp(0.0, 255.0) as u8;
                }
            }
        });
        Ok(Image { width: w as u32, height: h as u32, rgb })
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Does the world ray from the mirror point `hit` (mm) along `dir` meet the camera body: a
/// cylinder of `radius` around the y axis from `y = −c − BODY_LENGTH_MM` to `y = −c`?
fn hits_body(c: f64, radius: f64, hit: Vec3, dir: Vec3) -> bool {
    let a = dir.x * dir.x + dir.z * dir.z;
    if a <= 0.0 {
        return hit.x.hypot(hit.z) <= radius;
    }
    let b = hit.x * dir.x + hit.z * dir.z;
    let cc = hit.x * hit.x + hit.z * hit.z - radius * radius;
    let disc = b * b - a * cc;
    if disc < 0.0 {
        return false;
    }
    let sq = disc.sqrt();
    [(-b - sq) / a, (-b + sq) / a].into_iter().any(|s| {
        let y = hit.y + dir.y * s;
        s > 0.0 && y <= -c && y >= -c - BODY_LENGTH_MM
    })
}

fn slab(ray: &Ray, lo: Vec3, hi: Vec3) -> bool {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for (o, d, l, h) in
        [(ray.o.x, ray.d.x, lo.x, hi.x), (ray.o.y, ray.d.y, lo.y, hi.y), (ray.o.z, ray.d.z, lo.z, hi.z)]
    {
        if d == 0.0 {
            if o < l || o > h {
                return false;
            }
            continue;
        }
        let (a, b) = ((l - o) / d, (h - o) / d);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    t0 <= t1
}

/// The ray `o + s·d` against `face` at time `t`, the face moved back by `back_m` along x (the
/// ego's travel, for the road's faces).
fn hit_face(face: &Face, o: Vec3, d: Vec3, t: f64, back_m: f64) -> Option<(f64, [f64; 3])> {
    let den = d.dot(face.n);
    if den.abs() < 1e-12 {
        return None;
    }
    let c = face.center + face.velocity * t - Vec3::new(back_m, 0.0, 0.0);
    let s = (c - o).dot(face.n) / den;
    if !(s > T_MIN_M) {
        return None;
    }
    let q = o + d * s - c;
    let (a, b) = (q.dot(face.u), q.dot(face.v));
    if a.abs() > face.half[0] || b.abs() > face.half[1] {
        return None;
    }
    let base = match face.texture {
        Texture::Solid => face.color.map(f64::from),
        Texture::Checker(sq) => {
            let odd = ((a / sq).floor() as i64 + (b / sq).floor() as i64).rem_euclid(2) == 1;
            scale(face.color, if odd { 0.45 } else { 1.0 })
        }
        Texture::Vehicle => {
            let (ra, rb) = (a / face.half[0], b / face.half[1]);
            let side = face.v.z.abs() > 0.9;
            if side && (0.15..0.75).contains(&rb) && ra.abs() < 0.85 {
                [40.0, 55.0, 70.0]
            } else if side && rb < -0.55 && (0.45..0.85).contains(&ra.abs()) {
                [18.0, 18.0, 18.0]
            } else {
                face.color.map(f64::from)
            }
        }
    };
    let k = 0.55 + 0.45 * face.n.dot(sun()).abs();
    Some((s, base.map(|v| v * k)))
}

fn ground_colour(g: &Ground, x: f64, y: f64) -> [f64; 3] {
    match g {
        Ground::Checkerboard { square_m, colors } => {
            let odd = ((x / square_m).floor() as i64 + (y / square_m).floor() as i64).rem_euclid(2) == 1;
            colors[usize::from(odd)].map(f64::from)
        }
        Ground::Asphalt { color, lanes } => {
            if let Some(l) = lanes {
                for k in 0..=l.count {
                    let yk = l.first_line_y_m + f64::from(k) * l.width_m;
                    if (y - yk).abs() <= l.line_width_m / 2.0 {
                        let edge = k == 0 || k == l.count;
                        if edge || (x.rem_euclid(l.dash_m + l.gap_m)) < l.dash_m {
                            return [230.0, 230.0, 225.0];
                        }
                    }
                }
            }
            // Fine-grained aggregate: a deterministic ±8 DN texture on 5 cm cells.
            let cell = ((x / 0.05).floor() as i64).wrapping_mul(73_856_093)
                ^ ((y / 0.05).floor() as i64).wrapping_mul(19_349_663);
            let n = hash_unit(0, 0, cell as u64, 7) * 16.0 - 8.0;
            color.map(|c| f64::from(c) + n)
        }
    }
}

/// `mask` grown by one pixel in each of the 8 directions (a `w × h` image, row-major).
fn dilate(mask: &[bool], w: usize, h: usize) -> Vec<bool> {
    let mut out = vec![false; w * h];
    for j in 0..h {
        for i in 0..w {
            out[j * w + i] = (j.saturating_sub(1)..(j + 2).min(h))
                .any(|y| (i.saturating_sub(1)..(i + 2).min(w)).any(|x| mask[y * w + x]));
        }
    }
    out
}

/// In-place separable box blur of radius `r` (clamped at the edges).
fn box_blur(img: &mut [[f64; 3]], w: usize, h: usize, r: usize) {
    let mut tmp = vec![[0f64; 3]; w * h];
    tmp.par_chunks_mut(w).zip(img.par_chunks(w)).for_each(|(out, row)| {
        for (i, o) in out.iter_mut().enumerate() {
            let (a, b) = (i.saturating_sub(r), (i + r).min(w - 1));
            let mut s = [0f64; 3];
            for px in &row[a..=b] {
                for c in 0..3 {
                    s[c] += px[c];
                }
            }
            *o = s.map(|v| v / (b - a + 1) as f64);
        }
    });
    img.par_chunks_mut(w).enumerate().for_each(|(j, out)| {
        let (a, b) = (j.saturating_sub(r), (j + r).min(h - 1));
        for (i, o) in out.iter_mut().enumerate() {
            let mut s = [0f64; 3];
            for jj in a..=b {
                for c in 0..3 {
                    s[c] += tmp[jj * w + i][c];
                }
            }
            *o = s.map(|v| v / (b - a + 1) as f64);
        }
    });
}

/// A field stop's transmission at `r` px from its centre: 1 inside `radius − edge/2`, 0 beyond
/// `radius + edge/2`, smoothstep (3s² − 2s³) between; a sharp step at `radius` for `edge` 0.
pub fn field_stop_transmission(r: f64, radius: f64, edge: f64) -> f64 {
    if edge <= 0.0 {
        return if r <= radius { 1.0 } else { 0.0 };
    }
    let s = ((radius + edge / 2.0 - r) / edge).clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{EffectConfig, SceneConfig};
    use mirrorview_optics::{Target, Warm};

    /// deploy/scenes/monitor/hold-left.toml with `effects` added.
    fn scene_with_all(effects: &[EffectConfig]) -> crate::Result<Scene> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../deploy/scenes/monitor/hold-left.toml");
        SceneConfig::load_with_effects(&path, effects)
    }

    fn scene_with(e: EffectConfig) -> crate::Result<Scene> {
        scene_with_all(&[e])
    }

    fn real_lens() -> EffectConfig {
        EffectConfig {
            kind: "intrinsics".into(),
            focal_px: Some(497.0 * 1.03),
            cx: Some(331.5),
            cy: Some(230.5),
            k1: Some(-0.08),
            k2: Some(0.01),
            p1: Some(2e-4),
            p2: Some(-1e-4),
            ..Default::default()
        }
    }

    /// A camera that is not the optics file's (focal +3 %, pixels 0.4 % taller than wide, principal
    /// point (+12, −9) px, radial and tangential distortion): each pixel's rendered ray, taken 5 m out and projected *forward*
    /// through `unit_as_rendered` (the optics' Newton solver and its distortion model — not the
    /// renderer's undistortion), lands back on that pixel; through the nominal unit it does not.
    #[test]
    fn the_intrinsics_effect_renders_the_camera_the_unit_as_rendered_projects() {
        let mut lens = real_lens();
        lens.fy_px = Some(497.0 * 1.03 * 1.004);
        let scene = scene_with(lens).unwrap();
        let unit = scene.unit_as_rendered().unwrap();
        let t = scene.truth(&[]).camera;
        assert_eq!((t.focal_px, t.fy_px, t.cx, t.cy), (497.0 * 1.03, 497.0 * 1.03 * 1.004, 331.5, 230.5));
        assert_eq!(unit.rig.camera().fy_px(), t.fy_px);
        assert_eq!((t.k1, t.k2, t.p1, t.p2), (-0.08, 0.01, 2e-4, -1e-4));
        let m = &unit.mount;
        let (mut checked, mut worst, mut nominal_off) = (0, 0f64, 0);
        for v in (8..472).step_by(17) {
            for u in (8..632).step_by(19) {
                let (u, v) = (f64::from(u), f64::from(v));
                let Some(Ok(ray)) = scene.pixel_ray(u, v) else { continue };
                let p = ray.o + ray.d.normalized().unwrap() * 5.0;
                let p_mm = m.mirror_from_vehicle.apply(p - m.position_m) * 1e3;
                let back = unit.rig.solve_target(Target::Point(p_mm), &mut Warm::default()).pixel();
                let [bu, bv] = back.unwrap_or_else(|| panic!("pixel ({u}, {v}) does not project back"));
                worst = worst.max((bu - u).hypot(bv - v));
                checked += 1;
                let nominal =
                    scene.restorer.rig.solve_target(Target::Point(p_mm), &mut Warm::default()).pixel();
                if nominal.is_none_or(|[nu, nv]| (nu - u).hypot(nv - v) > 3.0) {
                    nominal_off += 1;
                }
            }
        }
        assert!(checked > 300, "{checked} pixels");
        // The forward solver's tolerance is 1e-6 px; undistortion's Newton 1e-13.
        assert!(worst < 1e-5, "worst {worst} px");
        assert!(nominal_off * 10 > checked * 9, "{nominal_off} of {checked} away from the nominal model");
    }

    #[test]
    fn what_the_optics_cannot_hold_is_an_error() {
        // Unless given, fy follows fx (square pixels); pixels three times as tall as wide are
        // refused by name with the allowed range.
        let scene = scene_with(real_lens()).unwrap();
        assert_eq!(scene.truth(&[]).camera.fy_px, 497.0 * 1.03);
        let mut e = real_lens();
        e.fy_px = Some(497.0 * 1.03 * 3.0);
        let err = scene_with(e).unwrap_err().to_string();
        assert!(err.contains("camera.fy_px") && err.contains("[0.5, 2]"), "{err}");
        // A principal point off the sensor.
        let mut e = real_lens();
        e.cx = Some(700.0);
        assert!(scene_with(e).unwrap_err().to_string().contains("camera.cx"));
        // Out of range, by name.
        let mut e = real_lens();
        e.p1 = Some(0.5);
        assert!(scene_with(e).unwrap_err().to_string().contains("p1"));
        // A parameter of another kind.
        let mut e = real_lens();
        e.gain = Some(1.0);
        assert!(scene_with(e).unwrap_err().to_string().contains("gain"));
        // Two effects setting the lens.
        let radial = EffectConfig { kind: "lens_distortion".into(), k1: Some(-0.05), ..Default::default() };
        let err = scene_with_all(&[radial, real_lens()]).unwrap_err().to_string();
        assert!(err.contains("lens_distortion and intrinsics"), "{err}");
    }

    /// An off-centre, soft field stop: each pixel is the plain render times the transmission at
    /// its distance from the stop's centre (written out here: 1 inside r − e/2, 0 beyond r + e/2,
    /// smoothstep between), to 1 DN (the 8-bit rounding); the truth reports the stop.
    #[test]
    fn a_field_stop_cuts_an_off_centre_soft_image_circle() {
        let (c, radius, edge) = ([331.5, 232.0], 200.0, 12.0);
        let shadow = || EffectConfig { kind: "contact_shadow".into(), ..Default::default() };
        let stop = EffectConfig {
            kind: "field_stop".into(),
            center_px: Some(c),
            radius_px: Some(radius),
            edge_px: Some(edge),
            ..Default::default()
        };
        // The same scene and effects with the stop added last: only the stop differs.
        let plain = scene_with(shadow()).unwrap();
        let both = scene_with_all(&[shadow(), stop]).unwrap();
        let fs = both.truth(&[]).camera.field_stop.expect("the stop in the truth");
        assert_eq!((fs.center_px, fs.radius_px, fs.edge_px), (c, radius, edge));
        assert!(plain.truth(&[]).camera.field_stop.is_none());
        let (a, _) = plain.render(1.0, 30);
        let (b, _) = both.render(1.0, 30);
        let (mut inside, mut ramp, mut outside) = (0, 0, 0);
        for (k, (pa, pb)) in a.rgb.chunks_exact(3).zip(b.rgb.chunks_exact(3)).enumerate() {
            let (u, v) = ((k % a.width as usize) as f64, (k / a.width as usize) as f64);
            let r = (u - c[0]).hypot(v - c[1]);
            let s = ((radius + edge / 2.0 - r) / edge).clamp(0.0, 1.0);
            let t = s * s * (3.0 - 2.0 * s);
            for ch in 0..3 {
                let want = f64::from(pa[ch]) * t;
                assert!(
                    (f64::from(pb[ch]) - want).abs() <= 1.0,
                    "({u}, {v}) r {r:.2}: {} vs {want:.2}",
                    pb[ch]
                );
            }
            match t {
                t if t >= 1.0 => inside += 1,
                t if t <= 0.0 => outside += 1,
                _ => ramp += 1,
            }
        }
        assert!(inside > 50_000 && ramp > 5_000 && outside > 50_000, "{inside} / {ramp} / {outside}");
    }
}
