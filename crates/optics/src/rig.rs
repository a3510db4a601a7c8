//! The whole imaging system: mirror + camera at its pinhole. Backward (pixel → world) and forward
//! (world → pixel) models, in the stable direction-vector forms of DESIGN.md §3.

use crate::camera::Camera;
use crate::mirror::{Mirror, Section};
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
        Rig { mirror, camera, tan_lens }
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
        let (ia2, ib2) = (
            1.0 / (self.mirror.a_mm() * self.mirror.a_mm()),
            1.0 / (self.mirror.b_mm() * self.mirror.b_mm()),
        );
        let mut best: Option<(f64, Section, Vec3)> = None;
        for (section, kz) in [(Section::Cylinder, 0.0), (Section::Bowl, ia2)] {
            let k = [ia2, -ib2, kz];
            let o = origin_mm;
            let qa = k[0] * d.x * d.x + k[1] * d.y * d.y + k[2] * d.z * d.z;
            let qb = 2.0 * (k[0] * o.x * d.x + k[1] * o.y * d.y + k[2] * o.z * d.z);
            let qc = k[0] * o.x * o.x + k[1] * o.y * o.y + k[2] * o.z * o.z + 1.0;
            let disc = qb * qb - 4.0 * qa * qc;
            if !(disc >= 0.0) {
                continue;
            }
            let q = -0.5 * (qb + qb.signum() * disc.sqrt());
            for t in [q / qa, qc / q] {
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

    /// Traces pixel `(u, v)` to the world: [`Camera::ray_from_pixel`], then
    /// [`Self::trace_camera_ray`]. `None` off the sensor, outside the lens, or off the mirror.
    #[inline]
    pub fn trace_pixel(&self, u: f64, v: f64) -> Option<BackwardTrace> {
        if !self.camera.on_sensor(u, v) {
            return None;
        }
        self.trace_camera_ray(self.camera.ray_from_pixel(u, v))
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
    pub fn hit_for_direction(&self, dir: Vec3) -> Option<(Section, Vec3)> {
        let (section, p) = self.quadric_hit_for_direction(dir)?;
        self.mirror.in_bounds(section, p).then_some((section, p))
    }

    /// As [`Self::hit_for_direction`] on the section's quadric, before the bounds check.
    #[inline(always)]
    fn quadric_hit_for_direction(&self, dir: Vec3) -> Option<(Section, Vec3)> {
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
    /// Bowl (`O_z < 0`): single viewpoint, as [`Self::hit_for_direction`] with `e = O − F`.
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
    pub fn hit_for_point(&self, o_mm: Vec3) -> Option<(Section, Vec3)> {
        let (section, p) = self.quadric_hit_for_point(o_mm)?;
        self.mirror.in_bounds(section, p).then_some((section, p))
    }

    /// As [`Self::hit_for_point`] on the section's quadric, before the bounds check.
    #[inline(always)]
    fn quadric_hit_for_point(&self, o_mm: Vec3) -> Option<(Section, Vec3)> {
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

    /// Pixel seeing the world direction `dir` (object at infinity): the map builder's hot path.
    #[inline(always)]
    pub fn pixel_for_direction(&self, dir: Vec3) -> Option<[f64; 2]> {
        let (_, hit) = self.hit_for_direction(dir)?;
        self.pixel_of_hit(hit)
    }

    /// Full forward trace of a world direction (object at infinity).
    pub fn project_direction(&self, dir: Vec3) -> Option<ForwardTrace> {
        let (section, hit) = self.hit_for_direction(dir)?;
        Some(self.forward_trace(section, hit))
    }

    /// Full forward trace of a finite world point (mm, mirror frame).
    pub fn project_point(&self, o_mm: Vec3) -> Option<ForwardTrace> {
        let (section, hit) = self.hit_for_point(o_mm)?;
        Some(self.forward_trace(section, hit))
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

/// Longitude and latitude of a direction (radians), DESIGN.md §2:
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
