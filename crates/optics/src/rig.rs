//! The whole imaging system: mirror + camera at its pinhole. Backward (pixel → world) and forward
//! (world → pixel) models, in the stable direction-vector forms of docs/DESIGN.md §3.

use crate::camera::Camera;
use crate::mirror::{Mirror, Section};
use crate::pose::MirrorPose;
use crate::vec3::{norm2, Vec3};

/// Relative slack on the default lens cone (the lens the mirror needs, half-angle `α`), so the rim
/// itself — which lies exactly on that cone — is inside it despite rounding (4 ulp).
const DEFAULT_LENS_SLACK: f64 = 4.0 * f64::EPSILON;

/// Result of tracing a camera ray backward to the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BackwardTrace {
    /// The section the ray reflects from.
    pub section: Section,
    /// Reflection point `C` on the mirror (mm, mirror frame).
    pub hit_mm: Vec3,
    /// Unit direction of the reflected (world) ray, mirror frame.
    pub world_dir: Vec3,
    /// Origin of the world ray (mm): `F` for the bowl (single viewpoint), `C` for the cylinder,
    /// whose world rays do not share a viewpoint.
    pub world_origin_mm: Vec3,
}

/// Result of projecting a world direction or point forward into the camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForwardTrace {
    /// The section that reflects the object into the camera.
    pub section: Section,
    /// Reflection point `C` on the mirror (mm, mirror frame).
    pub hit_mm: Vec3,
    /// Unit camera ray from `F'` to `C`.
    pub camera_ray: Vec3,
    /// Pixel `(u, v)`; `None` when the ray falls outside the lens circle or off the sensor.
    pub pixel: Option<[f64; 2]>,
}

/// A camera at `F'` looking at a combined mirror: the catadioptric imaging system.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rig {
    mirror: Mirror,
    camera: Camera,
    /// `tan` of the lens half-angle in use (the configured lens, or the mirror's `α` plus slack).
    tan_lens: f64,
    /// The mirror's pose relative to the camera (identity for the nominal design).
    pose: MirrorPose,
    /// The pinhole `F′` in the posed mirror's own frame, `Rᵀ(F′ − d)`.
    pinhole_in_mirror: Vec3,
    /// `1/a²`, `1/b²` (the quadrics' coefficients, for the posed solver).
    inv_a2: f64,
    inv_b2: f64,
}

impl Rig {
    /// Puts `camera` at the pinhole of `mirror`. Without a configured lens the camera gets the lens
    /// the mirror needs: half-angle `α = atan((w/2)/(y_rim + c))`, so the image is the mirror's
    /// image circle (the paper's 2α = 40.08°).
    pub fn new(mirror: Mirror, camera: Camera) -> Self {
        let tan_lens = match camera.lens_half_fov() {
            Some(half) => half.tan(),
            None => 0.5 * mirror.w_mm() / (mirror.y_rim_mm() + mirror.c_mm()) * (1.0 + DEFAULT_LENS_SLACK),
        };
        Rig {
            mirror,
            camera,
            tan_lens,
            pose: MirrorPose::identity(),
            pinhole_in_mirror: mirror.pinhole(),
            inv_a2: 1.0 / (mirror.a_mm() * mirror.a_mm()),
            inv_b2: 1.0 / (mirror.b_mm() * mirror.b_mm()),
        }
    }

    /// The paper's Table 1 system with its 640×480 camera.
    pub fn paper_table1() -> Self {
        Rig::new(Mirror::paper_table1(), Camera::paper_table1())
    }

    /// The mirror.
    pub fn mirror(&self) -> &Mirror {
        &self.mirror
    }
    /// The camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }
    /// Half-angle of the lens cone in use (radians).
    pub fn lens_half_fov(&self) -> f64 {
        self.tan_lens.atan()
    }
    /// `tan` of the lens half-angle in use.
    pub fn tan_lens(&self) -> f64 {
        self.tan_lens
    }

    /// `true` when the camera ray `d` (from `F'`) lies inside the lens cone:
    /// `hypot(d_x, d_z) ≤ tan(lens)·d_y`.
    #[inline(always)]
    pub fn in_lens(&self, d: Vec3) -> bool {
        // Squared: no square root on the hot path. Overflow makes a huge ray "outside", correctly.
        let t = self.tan_lens * d.y;
        d.y > 0.0 && d.x * d.x + d.z * d.z <= t * t
    }

    /// Traces the camera ray `dir_in_mirror` (from `F'`, any positive length) to the world.
    ///
    /// Hit point as [`Mirror::hit_from_pinhole`]. Bowl: single viewpoint, the world ray leaves `F`
    /// through `C`, `world_dir = normalize(C − F)`. Cylinder: the normal is horizontal, so the
    /// reflection keeps `d_z` and reflects the horizontal part as in 2-D,
    /// `world_dir = normalize(ρ_xy·û, d_z)` with `û = normalize(C_xy − F_xy)`, `ρ_xy = hypot(d_x, d_y)`;
    /// the world ray starts at `C`. `None` when the ray is outside the lens cone or misses the mirror.
    #[inline]
    pub fn trace_camera_ray(&self, dir_in_mirror: Vec3) -> Option<BackwardTrace> {
        let d = dir_in_mirror;
        if !self.in_lens(d) {
            return None;
        }
        let (section, hit) = self.mirror.hit_from_pinhole(d)?;
        let c = self.mirror.c_mm();
        let (world_dir, world_origin_mm) = match section {
            Section::Bowl => (Vec3::new(hit.x, hit.y - c, hit.z).normalized()?, self.mirror.focus()),
            Section::Cylinder => {
                let (ux, uy) = (hit.x, hit.y - c);
                let n = norm2(ux, uy);
                if !(n > 0.0) {
                    return None;
                }
                let rho_xy = norm2(d.x, d.y);
                (Vec3::new(rho_xy * ux / n, rho_xy * uy / n, d.z).normalized()?, hit)
            }
        };
        Some(BackwardTrace { section, hit_mm: hit, world_dir, world_origin_mm })
    }

    /// Traces a ray from any origin `origin_mm` along `dir` (mirror frame) off the mirror: the
    /// generic 3-D ray–quadric intersection with each section's surface (the smallest positive
    /// root on the upper branch, within the section's bounds), then the reflection
    /// `r = d − 2(d·n)n` about the surface normal. For rays from `F'` prefer
    /// [`Self::trace_camera_ray`] (closed forms, exact near asymptotes); this form serves cameras
    /// that are not at the focus (a misaligned mirror, simulated). No lens check. The world ray
    /// starts at the hit point for both sections. `None` when no section reflects the ray.
    pub fn trace_ray_from(&self, origin_mm: Vec3, dir: Vec3) -> Option<BackwardTrace> {
        let d = dir.normalized()?;
        let o = origin_mm;
        let mut best: Option<(f64, Section, Vec3)> = None;
        for section in [Section::Cylinder, Section::Bowl] {
            let Some(roots) = self.quadric_roots(section, o, d) else { continue };
            for t in roots {
                if !(t.is_finite() && t > 1e-9) {
                    continue;
                }
                let p = o + d * t;
                if p.y > 0.0 && self.mirror.in_bounds(section, p) && best.is_none_or(|(bt, _, _)| t < bt) {
                    best = Some((t, section, p));
                }
            }
        }
        let (_, section, hit) = best?;
        let n = self.mirror.normal_at(section, hit)?;
        let world_dir = (d - n * (2.0 * d.dot(n))).normalized()?;
        Some(BackwardTrace { section, hit_mm: hit, world_dir, world_origin_mm: hit })
    }

    /// Traces pixel `(u, v)` to the world through the unit: the lens distortion undone
    /// ([`Camera::undistorted_ray`]), then [`Self::trace_unit_ray`] (the closed forms of
    /// [`Self::trace_camera_ray`] for the nominal pose). `None` off the sensor, outside the lens,
    /// or off the mirror.
    #[inline]
    pub fn trace_pixel(&self, u: f64, v: f64) -> Option<BackwardTrace> {
        if !self.camera.on_sensor(u, v) {
            return None;
        }
        self.trace_unit_ray(self.camera.undistorted_ray(u, v)?)
    }

    /// Mirror point reflecting the world direction `dir` (object at infinity, mirror frame, any
    /// positive length) into the camera.
    ///
    /// Bowl (`e_z < 0`): `C = F + s·e`, `s = a²/(b − c·e_y)` for unit `e`
    /// (`Mirror::quadric_point_from_focus`, then the bounds). Cylinder (`e_z ≥ 0`): `C_xy = F_xy + s·u` with
    /// `u = normalize(e_x, e_y)` and the 2-D `s` ([`Mirror::cylinder_xy_toward`]), then
    /// `z_C = (e_z / hypot(e_x, e_y))·|C_xy − F'_xy|` (the camera ray's elevation equals the world
    /// ray's). `None` when the mirror does not reflect it (straight up included: it is parallel to
    /// the cylinder's rulings).
    #[inline(always)]
    pub fn hit_from_direction(&self, dir: Vec3) -> Option<(Section, Vec3)> {
        let (section, p) = self.quadric_hit_from_direction(dir)?;
        self.mirror.in_bounds(section, p).then_some((section, p))
    }

    /// As [`Self::hit_from_direction`] on the section's quadric, before the bounds check.
    #[inline(always)]
    fn quadric_hit_from_direction(&self, dir: Vec3) -> Option<(Section, Vec3)> {
        let e = dir;
        if !e.is_finite() {
            return None;
        }
        if e.z < 0.0 {
            Some((Section::Bowl, self.mirror.quadric_point_from_focus(e)?))
        } else {
            let h = norm2(e.x, e.y);
            if !(h > 0.0) {
                return None;
            }
            let p = self.mirror.quadric_point_from_focus_norm(Vec3::new(e.x, e.y, 0.0), h)?;
            let z = e.z / h * norm2(p.x, p.y + self.mirror.c_mm());
            let p = Vec3::new(p.x, p.y, z);
            p.is_finite().then_some((Section::Cylinder, p))
        }
    }

    /// Mirror point reflecting the finite world point `o_mm` (mm, mirror frame) into the camera.
    ///
    /// Bowl (`O_z < 0`): single viewpoint, as [`Self::hit_from_direction`] with `e = O − F`.
    /// Cylinder (`O_z ≥ 0`, paper eq. 6): `C_xy` from `u = normalize(O_xy − F_xy)`; with `E` the
    /// pinhole reflected in the tangent plane at `C` (the effective viewpoint), the object, `C`
    /// and `E` are collinear in plan and `|C_xy − E_xy| = |C_xy − F'_xy|`, so
    ///
    /// ```text
    /// z_C = O_z·|C_xy − E_xy| / |O_xy − E_xy| = O_z·p / (p + |O_xy − C_xy|),   p = |C_xy − F'_xy|
    /// ```
    ///
    /// `None` when the point is not beyond the mirror seen from `F` (inside the mirror's body) or
    /// is not reflected into the camera.
    #[inline(always)]
    pub fn hit_from_point(&self, o_mm: Vec3) -> Option<(Section, Vec3)> {
        let (section, p) = self.quadric_hit_from_point(o_mm)?;
        self.mirror.in_bounds(section, p).then_some((section, p))
    }

    /// As [`Self::hit_from_point`] on the section's quadric, before the bounds check.
    #[inline(always)]
    fn quadric_hit_from_point(&self, o_mm: Vec3) -> Option<(Section, Vec3)> {
        if !o_mm.is_finite() {
            return None;
        }
        let c = self.mirror.c_mm();
        let g = Vec3::new(o_mm.x, o_mm.y - c, o_mm.z);
        if o_mm.z < 0.0 {
            let p = self.mirror.quadric_point_from_focus(g)?;
            let beyond = (o_mm - p).dot(g) > 0.0;
            beyond.then_some((Section::Bowl, p))
        } else {
            if !(norm2(g.x, g.y) > 0.0) {
                return None;
            }
            let q = self.mirror.quadric_point_from_focus(Vec3::new(g.x, g.y, 0.0))?;
            let (x, y) = (q.x, q.y);
            let (ox, oy) = (o_mm.x - x, o_mm.y - y);
            if !(ox * g.x + oy * g.y > 0.0) {
                return None;
            }
            let p_len = norm2(x, y + c);
            let z = o_mm.z * p_len / (p_len + norm2(ox, oy));
            let p = Vec3::new(x, y, z);
            p.is_finite().then_some((Section::Cylinder, p))
        }
    }

    /// Pixel of a mirror point `hit_mm`: `u = cx + f·x_C/(y_C + c)`, `v = cy − f·z_C/(y_C + c)`;
    /// `None` outside the lens circle or off the sensor.
    #[inline(always)]
    pub fn pixel_of_hit(&self, hit_mm: Vec3) -> Option<[f64; 2]> {
        let d = Vec3::new(hit_mm.x, hit_mm.y + self.mirror.c_mm(), hit_mm.z);
        if !self.in_lens(d) {
            return None;
        }
        let px = self.camera.pixel_from_ray(d)?;
        self.camera.on_sensor(px[0], px[1]).then_some(px)
    }

    /// Pixel seeing the world direction `dir` (object at infinity): the nominal map builder's
    /// hot path; through the unit's pose ([`Self::solve_target`]) when it has one.
    #[inline(always)]
    pub fn pixel_from_direction(&self, dir: Vec3) -> Option<[f64; 2]> {
        if !self.pose.is_identity() {
            return self.solve_target(Target::Direction(dir), &mut Warm::default()).pixel();
        }
        let (_, hit) = self.hit_from_direction(dir)?;
        self.pixel_of_hit(hit)
    }

    /// Full forward trace of a world direction (object at infinity), through the unit.
    pub fn project_direction(&self, dir: Vec3) -> Option<ForwardTrace> {
        if !self.pose.is_identity() {
            return self.project_posed(Target::Direction(dir));
        }
        let (section, hit) = self.hit_from_direction(dir)?;
        Some(self.forward_trace(section, hit))
    }

    /// Full forward trace of a finite world point (mm, mirror frame), through the unit.
    pub fn project_point(&self, o_mm: Vec3) -> Option<ForwardTrace> {
        if !self.pose.is_identity() {
            return self.project_posed(Target::Point(o_mm));
        }
        let (section, hit) = self.hit_from_point(o_mm)?;
        Some(self.forward_trace(section, hit))
    }

    /// [`Self::project_direction`] / [`Self::project_point`] of a posed unit: the solved pixel,
    /// and the hit and camera ray of the backward trace that verified it.
    fn project_posed(&self, target: Target) -> Option<ForwardTrace> {
        let Solved::Pixel(section, px) = self.solve_target(target, &mut Warm::default()) else { return None };
        let ray = self.camera.undistorted_ray(px[0], px[1])?;
        let t = self.trace_unit_ray(ray)?;
        Some(ForwardTrace {
            section,
            hit_mm: t.hit_mm,
            camera_ray: ray.normalized().unwrap_or(Vec3::new(0.0, 1.0, 0.0)),
            pixel: Some(px),
        })
    }

    fn forward_trace(&self, section: Section, hit_mm: Vec3) -> ForwardTrace {
        let ray = Vec3::new(hit_mm.x, hit_mm.y + self.mirror.c_mm(), hit_mm.z);
        ForwardTrace {
            section,
            hit_mm,
            // y + c > 0 for every mirror point, so the ray is never zero.
            camera_ray: ray.normalized().unwrap_or(Vec3::new(0.0, 1.0, 0.0)),
            pixel: self.pixel_of_hit(hit_mm),
        }
    }

    /// The effective viewpoint of the cylinder at `hit_mm` (paper Fig. 4): the pinhole `F'`
    /// reflected in the tangent plane at `C`, `E = F' − 2((F' − C)·n)n`. Millimetres.
    pub fn effective_viewpoint(&self, hit_mm: Vec3) -> Option<Vec3> {
        let n = self.mirror.normal_at(Section::Cylinder, hit_mm)?;
        let fp = self.mirror.pinhole();
        Some(fp - n * (2.0 * (fp - hit_mm).dot(n)))
    }
}

/// Longitude and latitude of a direction (radians), docs/DESIGN.md §2:
/// `lon = atan2(x, −y)` (0 looks back toward the camera, +90° is +x), `lat = atan2(z, hypot(x, y))`.
#[inline]
pub fn lon_lat(dir: Vec3) -> (f64, f64) {
    (dir.x.atan2(-dir.y), dir.z.atan2(norm2(dir.x, dir.y)))
}

/// Unit direction of longitude/latitude (radians), the inverse of [`lon_lat`]:
/// `(cos lat·sin lon, −cos lat·cos lon, sin lat)`.
#[inline]
pub fn dir_from_lon_lat(lon: f64, lat: f64) -> Vec3 {
    let (sl, cl) = lon.sin_cos();
    let (sp, cp) = lat.sin_cos();
    Vec3::new(cp * sl, -cp * cl, sp)
}

/// What a world ray must reach, in the nominal (camera-attached) frame: a direction (object at
/// infinity, any positive length) or a point (mm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Target {
    /// A direction (object at infinity), any positive length.
    Direction(Vec3),
    /// A point at finite distance (mm).
    Point(Vec3),
}

/// The forward model's answer for one target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Solved {
    /// The pixel that sees the target (distorted sensor coordinates), and the section.
    Pixel(Section, [f64; 2]),
    /// No pixel sees it (outside the mirror, the lens or the sensor).
    Unseen,
    /// The general unit's solver did not converge: no pixel is claimed (counted by callers).
    NotConverged,
}

impl Solved {
    /// The pixel, if one sees the target.
    pub fn pixel(self) -> Option<[f64; 2]> {
        match self {
            Solved::Pixel(_, p) => Some(p),
            _ => None,
        }
    }
}

/// State carried from one target to the next along a row of a map (the general unit's solver
/// starts from the previous pixels' solutions and Jacobian); start each row with `default()`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Warm {
    /// The previous target's section, nominal guess and solution (normalized camera
    /// coordinates), and the Jacobian of the residual at the solution.
    prev: Option<WarmPoint>,
    /// The solutions of the three targets before that, on the same section, newest first: with
    /// all three, the start extrapolates the solution cubically along the row (no closed form is
    /// evaluated then).
    before: [Option<[f64; 2]>; 3],
}

/// One solved target, as the next one along a row starts from it.
#[derive(Clone, Copy, Debug)]
struct WarmPoint {
    section: Section,
    /// The nominal model's answer (normalized camera coordinates), when it was computed.
    guess: Option<[f64; 2]>,
    /// The unit's answer.
    sol: [f64; 2],
    /// The residual's Jacobian there.
    j: [[f64; 2]; 2],
}

/// The general unit's forward solve stops when the Newton step is below this, in pixels: a
/// hundredth of what f32 maps resolve at 2048 px (2⁻¹³), 30 000× finer than the fixed-point maps'
/// 1/32 (the error left after that step is smaller still: the steps shrink at least tenfold).
pub const FORWARD_TOL_PX: f64 = 1e-6;
/// [`Rig::solve_target_precise`]'s step tolerance (px): ~1e-13 in normalized coordinates, a
/// thousand times the rounding of the residual, so it is still reached.
pub const PRECISE_TOL_PX: f64 = 1e-10;
/// ... and gives up after this many steps (2–3 from a warm start, 4–6 cold at 5°).
pub const FORWARD_MAX_ITERS: usize = 30;
/// The forward solve's answer is accepted when its step is within the tolerance and its
/// residual's miss (a sine, before that last step) within this many tolerances (normalized
/// units): measured at most 11.2 over 6.8 million solves (three poses up to the limits of ±5° and
/// ±5 mm, directions every 0.1° warm along rows as maps are built, and cold precise and
/// unbounded solves of points among them, 2026-12-24), so a 9× margin.
const MAX_MISS_PER_TOL: f64 = 100.0;
/// Finite-difference step for the solver's first Jacobian (normalized units, ~1e-4 px).
const FD_STEP: f64 = 1e-7;

impl Rig {
    /// The rig of a real unit: `self` with the mirror at `pose` relative to the camera. The
    /// identity pose is the nominal rig, exactly.
    pub fn with_pose(mut self, pose: MirrorPose) -> Rig {
        self.pose = pose;
        self.pinhole_in_mirror = pose.point_to_mirror(self.mirror.pinhole());
        self
    }

    /// The mirror's pose relative to the camera.
    pub fn pose(&self) -> &MirrorPose {
        &self.pose
    }

    /// `true` when the rig is the nominal design: zero pose and no lens distortion, so the closed
    /// forms apply as they are.
    pub fn is_nominal(&self) -> bool {
        self.pose.is_identity() && self.camera.distortion().is_none()
    }

    /// Traces the camera ray `d` (from the pinhole, in the camera's nominal frame, any positive
    /// length) to the world through the unit's mirror pose: the closed forms for the identity
    /// pose ([`Self::trace_camera_ray`]), else the generic ray–quadric path in the mirror's own
    /// frame (origin `Rᵀ(F′ − d)`, direction `Rᵀd`) brought back to the nominal frame. The world
    /// ray starts at the hit point then (no viewpoint is shared once the camera is off the
    /// focus). `None` outside the lens cone or off the mirror.
    #[inline]
    pub fn trace_unit_ray(&self, d: Vec3) -> Option<BackwardTrace> {
        if self.pose.is_identity() {
            return self.trace_camera_ray(d);
        }
        if !self.in_lens(d) {
            return None;
        }
        let o = self.pose.point_to_mirror(self.mirror.pinhole());
        let t = self.trace_ray_from(o, self.pose.dir_to_mirror(d))?;
        let hit = self.pose.point_to_nominal(t.hit_mm);
        Some(BackwardTrace {
            section: t.section,
            hit_mm: hit,
            world_dir: self.pose.dir_to_nominal(t.world_dir),
            world_origin_mm: hit,
        })
    }

    /// The forward model of the unit: the pixel that sees `target` (nominal frame).
    ///
    /// Nominal pose: the closed forms ([`Self::hit_from_direction`], [`Self::hit_from_point`]),
    /// then the lens distortion (closed form). With a pose, no closed form exists: Newton's
    /// method on the normalized undistorted camera coordinates `(x, y)` (ray `(x, 1, −y)`), the
    /// residual being the backward-traced world ray's deviation from the target (two components
    /// orthogonal to it), started from the nominal solution (plus the previous pixel's
    /// correction when `warm` carries one), Jacobian by finite differences once, then Broyden
    /// updates. Converged when a step is below [`FORWARD_TOL_PX`] and the residual is as small
    /// as such a step implies (a Jacobian gone wrong makes small steps far from the answer);
    /// [`Solved::NotConverged`]
    /// after [`FORWARD_MAX_ITERS`] steps or when the steps stop shrinking — never a pixel that
    /// was not verified by the backward model.
    pub fn solve_target(&self, target: Target, warm: &mut Warm) -> Solved {
        if self.pose.is_identity() {
            let hit = match target {
                Target::Direction(d) => self.hit_from_direction(d),
                Target::Point(p) => self.hit_from_point(p),
            };
            return match hit.and_then(|(s, h)| Some((s, self.pixel_of_hit(h)?))) {
                Some((s, px)) => Solved::Pixel(s, px),
                None => Solved::Unseen,
            };
        }
        self.solve_posed(target, warm, FORWARD_TOL_PX)
    }

    /// [`Self::solve_target`] solved to [`PRECISE_TOL_PX`] instead of [`FORWARD_TOL_PX`], cold
    /// (no warm start): for a calibration, which differentiates the forward model by finite
    /// differences and must not see the solver's stopping point as noise. The nominal rig's
    /// answer is the same closed form.
    pub fn solve_target_precise(&self, target: Target) -> Solved {
        if self.pose.is_identity() {
            return self.solve_target(target, &mut Warm::default());
        }
        self.solve_posed(target, &mut Warm::default(), PRECISE_TOL_PX)
    }

    /// The forward model without the unit's visibility limits — the mirror's rim and top edge, the
    /// lens cone, the sensor's edge — on the sections' quadrics (still one section each side of
    /// the seam), to [`PRECISE_TOL_PX`], cold: the pixel a calibration compares with a corner it
    /// *saw*. Through an estimate still off the unit, a seen corner may lie just past the
    /// model's rim or lens cone, where [`Self::solve_target_precise`] has no pixel, and an
    /// adjustment that has no residual for it must reject the step (a wall in its path to the
    /// unit). Beyond the limits the quadrics and the lens model continue smoothly, so the
    /// residual does too. [`Solved::Unseen`] only where neither section's
    /// quadric has a solution on its side of the seam; the pixel may lie off the sensor.
    pub fn solve_target_unbounded(&self, target: Target) -> Solved {
        self.solve_posed_gated(target, &mut Warm::default(), PRECISE_TOL_PX, false)
    }

    /// The nominal solution's section and normalized camera coordinates, on the quadrics without
    /// the sections' bounds (a start near the rim still has one).
    fn nominal_guess(&self, target: Target) -> Option<(Section, [f64; 2])> {
        let (section, hit) = match target {
            Target::Direction(d) => self.quadric_hit_from_direction(d)?,
            Target::Point(p) => self.quadric_hit_from_point(p)?,
        };
        let dy = hit.y + self.mirror.c_mm();
        (dy > 0.0).then(|| (section, [hit.x / dy, -hit.z / dy]))
    }

    /// Both roots `t` of `section`'s quadric along `o + t·d` (mirror frame, any `d`):
    /// `k·(o + t·d)² + 1 = 0` with `k = (1/a², −1/b², 1/a² on the bowl or 0)`, in the cancellation-free
    /// form `q = −(b + sign(b)·√disc)/2`, roots `q/a` and `c/q`. Unfiltered (either may be negative,
    /// behind, or on the lower branch); `None` when the line misses the quadric.
    #[inline(always)]
    fn quadric_roots(&self, section: Section, o: Vec3, d: Vec3) -> Option<[f64; 2]> {
        let (ia2, ib2) = (self.inv_a2, self.inv_b2);
        let kz = if section == Section::Bowl { ia2 } else { 0.0 };
        let qa = ia2 * d.x * d.x - ib2 * d.y * d.y + kz * d.z * d.z;
        let qb = 2.0 * (ia2 * o.x * d.x - ib2 * o.y * d.y + kz * o.z * d.z);
        let qc = ia2 * o.x * o.x - ib2 * o.y * o.y + kz * o.z * o.z + 1.0;
        let disc = qb * qb - 4.0 * qa * qc;
        if !(disc >= 0.0) {
            return None;
        }
        let q = -0.5 * (qb + qb.signum() * disc.sqrt());
        // Both roots from one division (they are on the solver's critical path) where `q·qa` is
        // an ordinary number; `qa = 0` (a ray parallel to an asymptote) keeps `c/q` finite.
        let den = q * qa;
        if den.is_normal() && q.abs() < 1e150 && qa.abs() < 1e150 {
            let inv = 1.0 / den;
            Some([q * q * inv, qc * qa * inv])
        } else {
            Some([q / qa, qc / q])
        }
    }

    /// The camera ray through normalized camera coordinates `x` (ray `(x₀, 1, −x₁)`, nominal
    /// frame) off `section`'s quadric of the posed mirror, with no bounds (the solver moves
    /// freely across the rim and the seam; the bounds are checked on its answer), all in the
    /// mirror's own frame: `o = Rᵀ(F′ − d)`, `d_m = Rᵀ·ray`, the smallest positive root of
    /// `k·(o + t·d_m)² + 1 = 0` on the upper branch (`k = (1/a², −1/b², 1/a² or 0)`), and the
    /// reflection about the (unnormalized) gradient `g = k∘p`: `w = (g·g)·d_m − 2(d_m·g)·g`
    /// (the reflected direction times `g·g > 0`). Returns the hit and `w` (any length), mirror
    /// frame. No square root but the root's, one division (the root's).
    #[inline(always)]
    fn trace_on_quadric(&self, section: Section, x: [f64; 2]) -> Option<(Vec3, Vec3)> {
        let o = self.pinhole_in_mirror;
        let dm = self.pose.dir_to_mirror(Vec3::new(x[0], 1.0, -x[1]));
        let (ia2, ib2) = (self.inv_a2, self.inv_b2);
        let kz = if section == Section::Bowl { ia2 } else { 0.0 };
        let [t1, t2] = self.quadric_roots(section, o, dm)?;
        let ok = |t: f64| t.is_finite() && t > 1e-12 && o.y + t * dm.y > 0.0;
        let t = match (ok(t1), ok(t2)) {
            (true, true) => t1.min(t2),
            (true, false) => t1,
            (false, true) => t2,
            (false, false) => return None,
        };
        let p = o + dm * t;
        let g = Vec3::new(p.x * ia2, -p.y * ib2, p.z * kz);
        let gg = g.dot(g);
        if !(gg > 0.0) {
            return None;
        }
        // `gg·(d_m − 2(d_m·g)/(g·g)·g)`: the reflected direction scaled by `g·g > 0`, no division.
        Some((p, dm * gg - g * (2.0 * dm.dot(g))))
    }

    /// Residual of normalized camera coordinates `x` on `section`: two components of `w × t`,
    /// the world ray's direction `w` crossed with the target's (`t = n` for a direction, the way
    /// `v = p − hit` from the hit to a point `p`), those that do not hold the target's largest
    /// axis (so `|t_k| ≥ |t|/√3` multiplies both, and the residual is zero exactly when `w ∥ t`;
    /// the other half-space, `w·t ≤ 0`, is no solution) — no division, no basis: the solver's
    /// steps and stopping rule are in `x`, which a residual's scale does not change — and the
    /// hit, both in the mirror's frame.
    #[inline(always)]
    fn residual(&self, target: &PosedTarget, section: Section, x: [f64; 2]) -> Option<([f64; 2], Vec3, f64)> {
        let (hit_m, w) = self.trace_on_quadric(section, x)?;
        let t = match target.point_in_mirror {
            None => target.n,
            Some(p) => p - hit_m,
        };
        if !(w.dot(t) > 0.0) {
            return None;
        }
        let tk = match target.axis {
            Axis::X => t.x,
            Axis::Y => t.y,
            Axis::Z => t.z,
        };
        // A point's way from the hit is within a few degrees of `n` (the mirror is small against
        // its distance); should it leave 60° of `n`'s axis, the components would not pin it.
        if !(4.0 * tk * tk >= t.dot(t)) {
            return None;
        }
        let r = match target.axis {
            // (w × t)_z and (w × t)_x hold t_y; and so on.
            Axis::X => [w.y * t.x - w.x * t.y, w.z * t.x - w.x * t.z],
            Axis::Y => [w.x * t.y - w.y * t.x, w.z * t.y - w.y * t.z],
            Axis::Z => [w.x * t.z - w.z * t.x, w.y * t.z - w.z * t.y],
        };
        Some((r, hit_m, w.dot(w) * t.dot(t)))
    }

    fn solve_posed(&self, target: Target, warm: &mut Warm, tol_px: f64) -> Solved {
        self.solve_posed_gated(target, warm, tol_px, true)
    }

    /// The posed solve; `gated`: only pixels the unit sees (within the sections' bounds, the
    /// lens cone and the sensor), else any solution on a section's side of the seam.
    #[inline(always)]
    fn solve_posed_gated(&self, target: Target, warm: &mut Warm, tol_px: f64, gated: bool) -> Solved {
        let Some(posed) = PosedTarget::new(self, target) else { return Solved::Unseen };
        let first = match target {
            Target::Direction(d) if d.z < 0.0 => Section::Bowl,
            Target::Point(p) if p.z < 0.0 => Section::Bowl,
            _ => Section::Cylinder,
        };
        // The nominal closed form, computed only when the row's history is too short to
        // extrapolate (or a warm start failed); `None` inside: not computed yet.
        let mut nominal: Option<Option<[f64; 2]>> = None;
        // (The closed form's section is `first`; it is the start on the other one too, just
        // across the seam.)
        let mut closed_form = || -> Option<[f64; 2]> {
            *nominal.get_or_insert_with(|| self.nominal_guess(target).map(|(_, g)| g))
        };
        let mut not_converged = false;
        // The nominal section first; a posed unit may image the target just across the seam.
        // Only the nominal section's failure to converge counts: the other one often has no
        // solution at all (a target high above the seam seen in the bowl).
        for (k, section) in [first, first.other()].into_iter().enumerate() {
            let prev = warm.prev.filter(|p| p.section == section);
            // Four solutions before on this section: cubic extrapolation along the row (the
            // views' rows are smooth: on the 720p panorama of a unit 0.5° off the solves take
            // 1.1 residual evaluations per pixel, measured, so most starts are within 1e-6 px);
            // fewer: the last one's correction (solution − nominal guess) added to this target's
            // guess (the pose's and lens's effect, smoother than the image); none: the guess.
            let (start, guess) = match (prev, warm.before) {
                (Some(p), [Some(s2), Some(s3), Some(s4)]) => (
                    [
                        4.0 * (p.sol[0] + s3[0]) - 6.0 * s2[0] - s4[0],
                        4.0 * (p.sol[1] + s3[1]) - 6.0 * s2[1] - s4[1],
                    ],
                    None,
                ),
                (Some(p), _) => match (p.guess, closed_form()) {
                    (Some(pg), Some(g)) => ([g[0] + p.sol[0] - pg[0], g[1] + p.sol[1] - pg[1]], Some(g)),
                    _ => (p.sol, None),
                },
                (None, _) => match closed_form() {
                    Some(g) => (g, Some(g)),
                    None if k == 0 => return Solved::Unseen,
                    None => continue,
                },
            };
            let j0 = prev.map(|p| p.j);
            let found = self.newton(&posed, section, start, j0, tol_px).or_else(|| {
                let g = guess.or_else(&mut closed_form)?;
                j0.and_then(|_| self.newton(&posed, section, g, None, tol_px))
            });
            match found {
                None => not_converged |= k == 0,
                Some(Err(())) => {}
                Some(Ok((x, j, hit_m))) => {
                    // A solution on the quadric, in bounds or not, is the next target's start.
                    warm.before = match prev {
                        Some(p) => [Some(p.sol), warm.before[0], warm.before[1]],
                        None => [None; 3],
                    };
                    warm.prev = Some(WarmPoint { section, guess, sol: x, j });
                    let ray = Vec3::new(x[0], 1.0, -x[1]);
                    let this_side = match section {
                        Section::Cylinder => hit_m.z >= 0.0,
                        Section::Bowl => hit_m.z < 0.0,
                    };
                    if !gated {
                        if this_side {
                            return self.finish(section, x, false);
                        }
                        continue;
                    }
                    if self.mirror.in_bounds(section, hit_m) && self.in_lens(ray) {
                        return self.finish(section, x, true);
                    }
                    // Out of this section's bounds across the seam (a cylinder point below it,
                    // a bowl point above it): the other section may see it. Past the rim, the
                    // top edge or the lens: nothing does.
                    if this_side || !self.in_lens(ray) {
                        return Solved::Unseen;
                    }
                }
            }
        }
        if not_converged {
            warm.prev = None;
            warm.before = [None; 3];
            Solved::NotConverged
        } else {
            Solved::Unseen
        }
    }

    /// Newton's method on `section`'s unbounded quadric from `x`: `Some(Ok(solution, Jacobian,
    /// hit in the mirror frame))`, `Some(Err(()))` when the ray leaves the quadric altogether (no
    /// solution on it), `None` when it does not converge.
    #[allow(clippy::type_complexity)] // (solution, Jacobian, hit) or "none on this quadric"
    #[inline(always)]
    fn newton(
        &self,
        target: &PosedTarget,
        section: Section,
        mut x: [f64; 2],
        j0: Option<[[f64; 2]; 2]>,
        tol_px: f64,
    ) -> Option<Result<([f64; 2], [[f64; 2]; 2], Vec3), ()>> {
        // The tolerance in normalized coordinates along the longer focal length (the stricter).
        let tol = tol_px / self.camera.focal_px().max(self.camera.fy_px());
        let Some((mut r, mut hit_m, mut scale2)) = self.residual(target, section, x) else {
            return Some(Err(()));
        };
        let mut j = match j0 {
            Some(j) => j,
            None => match self.fd_jacobian(target, section, x, r) {
                Some(j) => j,
                None => return Some(Err(())),
            },
        };
        let mut fresh = j0.is_none();
        let norm = |r: [f64; 2]| r[0] * r[0] + r[1] * r[1];
        for _ in 0..FORWARD_MAX_ITERS {
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if !(det.abs() > 0.0 && det.is_finite()) {
                return None;
            }
            let idet = 1.0 / det;
            let step = [(j[0][1] * r[1] - j[1][1] * r[0]) * idet, (j[1][0] * r[0] - j[0][0] * r[1]) * idet];
            let size = step[0].abs().max(step[1].abs());
            // Converged: the step is below the tolerance — and the residual agrees, its miss
            // (sine of the angle between the world ray and the target's way, `|r|/(|w|·|t|)`
            // up to the omitted component) within MAX_MISS_PER_TOL tolerances: a drifted
            // Broyden Jacobian far too large makes a small step far from the answer, which the
            // step alone would accept. Then a fresh Jacobian once; a fresh one too: no answer.
            if size <= tol {
                if norm(r) <= (MAX_MISS_PER_TOL * tol).powi(2) * scale2 {
                    return Some(Ok(([x[0] + step[0], x[1] + step[1]], j, hit_m)));
                }
                if fresh {
                    return None;
                }
                j = self.fd_jacobian(target, section, x, r)?;
                fresh = true;
                continue;
            }
            // Backtracking: the step (or a half, a quarter, ...) must reduce |r| and stay on the
            // quadric. When none does, a drifted Broyden Jacobian is replaced by finite
            // differences once; a fresh one that still finds no descent means no convergence.
            let mut next = None;
            let mut alpha = 1.0;
            for _ in 0..12 {
                let xn = [x[0] + alpha * step[0], x[1] + alpha * step[1]];
                if let Some((rn, hn, sn)) = self.residual(target, section, xn) {
                    if norm(rn) < norm(r) {
                        next = Some((xn, rn, hn, sn));
                        break;
                    }
                }
                alpha *= 0.5;
            }
            let Some((xn, rn, hn, sn)) = next else {
                if fresh {
                    return None;
                }
                j = self.fd_jacobian(target, section, x, r)?;
                fresh = true;
                continue;
            };
            fresh = false;
            // Broyden: J += (Δr − J·Δx)·Δxᵀ / |Δx|².
            let dx = [xn[0] - x[0], xn[1] - x[1]];
            let dr = [rn[0] - r[0], rn[1] - r[1]];
            let n2 = dx[0] * dx[0] + dx[1] * dx[1];
            if n2 > 0.0 {
                for row in 0..2 {
                    let e = dr[row] - (j[row][0] * dx[0] + j[row][1] * dx[1]);
                    j[row][0] += e * dx[0] / n2;
                    j[row][1] += e * dx[1] / n2;
                }
            }
            (x, r, hit_m, scale2) = (xn, rn, hn, sn);
        }
        None
    }

    /// Forward-difference Jacobian of the residual at `x` (where it is `r`).
    fn fd_jacobian(
        &self,
        target: &PosedTarget,
        section: Section,
        x: [f64; 2],
        r: [f64; 2],
    ) -> Option<[[f64; 2]; 2]> {
        let mut j = [[0.0; 2]; 2];
        for k in 0..2 {
            // Toward the image centre: it stays on the quadric near its edge.
            let h = if x[k] > 0.0 { -FD_STEP } else { FD_STEP };
            let mut xk = x;
            xk[k] += h;
            let (rk, ..) = self.residual(target, section, xk)?;
            j[0][k] = (rk[0] - r[0]) / h;
            j[1][k] = (rk[1] - r[1]) / h;
        }
        Some(j)
    }

    /// Normalized undistorted camera coordinates → the sensor pixel (distortion applied), if on
    /// the sensor (or anywhere, `on_sensor` false).
    fn finish(&self, section: Section, x: [f64; 2], on_sensor: bool) -> Solved {
        let cam = &self.camera;
        let (xd, yd) = cam.distortion().distort(x[0], x[1]);
        let px = [cam.cx() + cam.focal_px() * xd, cam.cy() + cam.fy_px() * yd];
        if px[0].is_finite() && px[1].is_finite() && (!on_sensor || cam.on_sensor(px[0], px[1])) {
            Solved::Pixel(section, px)
        } else {
            Solved::Unseen
        }
    }
}

/// A target as the posed solver compares rays with it, in the mirror's own frame: `n` along
/// the target (a direction, or for a point the direction from the focus; any length), its
/// largest axis, and the point itself for a finite target.
struct PosedTarget {
    n: Vec3,
    axis: Axis,
    point_in_mirror: Option<Vec3>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Axis {
    X,
    Y,
    Z,
}

impl PosedTarget {
    fn new(rig: &Rig, target: Target) -> Option<Self> {
        let (n, point_in_mirror) = match target {
            Target::Direction(d) => (rig.pose.dir_to_mirror(d), None),
            Target::Point(p) => {
                let pm = rig.pose.point_to_mirror(p);
                (pm - rig.mirror.focus(), Some(pm))
            }
        };
        if !(n.is_finite() && n.dot(n) > 0.0) {
            return None;
        }
        let (ax, ay, az) = (n.x.abs(), n.y.abs(), n.z.abs());
        let axis = if ax >= ay && ax >= az {
            Axis::X
        } else if ay >= az {
            Axis::Y
        } else {
            Axis::Z
        };
        Some(PosedTarget { n, axis, point_in_mirror })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A Jacobian a million times too large makes the first step a millionth of the way: below
    /// the tolerance, so the step alone would accept a start 1 px off. The residual check
    /// refuses it, a fresh Jacobian takes over and the answer is the cold solve's.
    #[test]
    fn a_small_step_far_from_the_answer_is_not_accepted() {
        let rig = Rig::paper_table1().with_pose(MirrorPose::new([0.5, 0.3, 0.0], [0.5, 0.2, 0.3]).unwrap());
        let target = Target::Direction(dir_from_lon_lat(30f64.to_radians(), 10f64.to_radians()));
        let posed = PosedTarget::new(&rig, target).unwrap();
        let section = Section::Cylinder;
        let tol = FORWARD_TOL_PX;
        let Solved::Pixel(_, want) = rig.solve_target_precise(target) else { panic!("no answer") };
        // The answer in normalized coordinates, and a start 1 px off.
        let f = rig.camera().focal_px();
        let (x, ..) = rig.newton(&posed, section, [0.0, 0.0], None, tol).unwrap().unwrap();
        let start = [x[0] + 1.0 / f, x[1]];
        let (r, ..) = rig.residual(&posed, section, start).unwrap();
        let j = rig.fd_jacobian(&posed, section, start, r).unwrap();
        let huge = j.map(|row| row.map(|v| v * 1e6));
        let (got, ..) = rig.newton(&posed, section, start, Some(huge), tol).unwrap().unwrap();
        let Solved::Pixel(_, px) = rig.finish(section, got, true) else { panic!("off the sensor") };
        let e = (px[0] - want[0]).hypot(px[1] - want[1]);
        assert!(e < 10.0 * tol, "{e} px from the answer");
        // A drifted Jacobian whose step passes but whose residual does not: the step alone.
        let step_only = {
            let det = huge[0][0] * huge[1][1] - huge[0][1] * huge[1][0];
            let s = [
                (huge[0][1] * r[1] - huge[1][1] * r[0]) / det,
                (huge[1][0] * r[0] - huge[0][0] * r[1]) / det,
            ];
            s[0].abs().max(s[1].abs()) * f
        };
        assert!(
            step_only < tol,
            "the wrong Jacobian's step {step_only} px is not below the tolerance: no test"
        );
    }
}
