//! Design figures of the paper's Section V: lens FOV, horizontal and vertical FOV, and the image
//! footprint of each section.

use crate::mirror::Section;
use crate::rig::Rig;

/// Field-of-view and footprint figures of a [`Rig`].
///
/// Angles are degrees. Vertical angles are measured in the mirror's y–z symmetry plane from the
/// −y direction (the paper's Fig. 11(b)): positive up, negative down; past the nadir they go beyond
/// −90° (the paper's −106.9°).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct DesignFigures {
    /// `2α`: the lens angle the mirror needs, `α = atan((w/2)/(y_rim + c))`.
    pub lens_fov_deg: f64,
    /// Full angle of the lens cone in use (configured, or `2α`).
    pub lens_in_use_fov_deg: f64,
    /// `2β`: twice the longitude of the widest seam ray the lens admits (the rim's, when the lens
    /// is at least `2α`).
    pub horizontal_fov_deg: f64,
    /// Highest elevation seen: the cylinder at the centre column, limited by the lens or by the
    /// cylinder's top edge, `min(lens, atan(h1/(b + c)))`.
    pub vertical_up_deg: f64,
    /// Lowest direction seen (negative), through the bowl at the centre column.
    pub vertical_down_deg: f64,
    /// `vertical_up_deg − vertical_down_deg`.
    pub vertical_fov_deg: f64,
    /// Focal distance `c` (mm).
    pub c_mm: f64,
    /// y of the rim at the seam (mm).
    pub y_rim_mm: f64,
    /// Radius of the rim's image circle, `focal_px·tan α` (px; along v it is `fy_px·tan α`).
    pub image_circle_radius_px: f64,
    /// Radius of the lens circle in use (px, along u; along v × `fy_px / focal_px`).
    pub lens_circle_radius_px: f64,
    /// `true` when the lens circle fits on the sensor.
    pub lens_circle_on_sensor: bool,
    /// Footprint of the cylinder on the sensor (this unit's: through its pose and distortion).
    pub cylinder: Footprint,
    /// Footprint of the bowl on the sensor (this unit's).
    pub bowl: Footprint,
    /// The unit's pose and distortion when it is not the nominal design (the angular figures
    /// above are the design's; the footprints are the unit's); `None` for a nominal rig.
    pub unit: Option<UnitFigures>,
}

/// A calibrated unit's deviation from the design.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct UnitFigures {
    /// `[rx, ry, rz]` (degrees).
    pub rotation_deg: [f64; 3],
    /// `[dx, dy, dz]` (mm).
    pub decenter_mm: [f64; 3],
    /// Distortion `k1`.
    pub k1: f64,
    /// Distortion `k2`.
    pub k2: f64,
    /// Distortion `p1`.
    pub p1: f64,
    /// Distortion `p2`.
    pub p2: f64,
}

/// Pixels of the sensor (pixel centres) whose ray reaches one section, from a full scan with the
/// backward model.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Footprint {
    /// Number of pixel centres that see the world through the section.
    pub pixels: u64,
    /// Fraction of the sensor's pixels.
    pub sensor_fraction: f64,
    /// Bounding box `[u_min, v_min, u_max, v_max]` of those pixel centres; `None` when empty.
    pub bounds_px: Option<[u32; 4]>,
}

impl Rig {
    /// Computes the design figures. The angular figures use the exact meridian intersections; the
    /// footprints scan every pixel centre of the lens circle's bounding box (`O(pixels)`).
    pub fn design_figures(&self) -> DesignFigures {
        let m = self.mirror();
        let cam = self.camera();
        let (b, c, h1, h2) = (m.b_mm(), m.c_mm(), m.h1_mm(), m.h2_mm());
        let half_w = 0.5 * m.w_mm();
        let lens = self.lens_half_fov();
        let alpha = half_w.atan2(m.y_rim_mm() + c);

        // Horizontal: the seam ray at the lens edge or at the rim, whichever comes first.
        let theta_h = lens.min(alpha);
        let (r, y) = meridian_hit(m.a_mm(), b, c, theta_h);
        let beta = r.atan2(c - y);

        // Up: the cylinder at x = 0 keeps the camera ray's elevation.
        let up = lens.min(h1.atan2(b + c));

        // Down: the bowl at x = 0, to its bottom z = −h2 (the rim when h2 = w/2) or the lens edge.
        let y_bottom = b * 1.0_f64.hypot(h2 / m.a_mm());
        let theta_d = lens.min(h2.atan2(y_bottom + c));
        let (r, y) = meridian_hit(m.a_mm(), b, c, theta_d);
        let down = (-r).atan2(c - y);

        let f = cam.focal_px();
        let lens_r = f * self.tan_lens();
        // Non-square pixels make the circle an ellipse: its half-height is lens_r · fy/fx.
        let lens_rv = lens_r * cam.aspect();
        let on_sensor = cam.on_sensor(cam.cx() - lens_r, cam.cy() - lens_rv)
            && cam.on_sensor(cam.cx() + lens_r, cam.cy() + lens_rv);
        let (cylinder, bowl) = self.footprints(lens_r, lens_rv);
        DesignFigures {
            lens_fov_deg: 2.0 * alpha.to_degrees(),
            lens_in_use_fov_deg: 2.0 * lens.to_degrees(),
            horizontal_fov_deg: 2.0 * beta.to_degrees(),
            vertical_up_deg: up.to_degrees(),
            vertical_down_deg: down.to_degrees(),
            vertical_fov_deg: (up - down).to_degrees(),
            c_mm: c,
            y_rim_mm: m.y_rim_mm(),
            image_circle_radius_px: f * alpha.tan(),
            lens_circle_radius_px: lens_r,
            lens_circle_on_sensor: on_sensor,
            cylinder,
            bowl,
            unit: (!self.is_nominal()).then(|| {
                let d = self.camera().distortion();
                let r = self.pose().rotation_rad().map(f64::to_degrees);
                let t = self.pose().decenter_mm();
                UnitFigures {
                    rotation_deg: r,
                    decenter_mm: [t.x, t.y, t.z],
                    k1: d.k1,
                    k2: d.k2,
                    p1: d.p1,
                    p2: d.p2,
                }
            }),
        }
    }

    fn footprints(&self, lens_r: f64, lens_rv: f64) -> (Footprint, Footprint) {
        let cam = self.camera();
        let clamp = |x: f64, n: u32| x.clamp(0.0, f64::from(n - 1)) as u32;
        let (u0, u1) =
            (clamp((cam.cx() - lens_r).floor(), cam.width()), clamp((cam.cx() + lens_r).ceil(), cam.width()));
        let (v0, v1) = (
            clamp((cam.cy() - lens_rv).floor(), cam.height()),
            clamp((cam.cy() + lens_rv).ceil(), cam.height()),
        );
        let mut acc = [Acc::default(), Acc::default()];
        for v in v0..=v1 {
            for u in u0..=u1 {
                if let Some(t) = self.trace_pixel(f64::from(u), f64::from(v)) {
                    let i = usize::from(t.section == Section::Bowl);
                    acc[i].add(u, v);
                }
            }
        }
        let total = f64::from(cam.width()) * f64::from(cam.height());
        let [cyl, bowl] = acc;
        (cyl.finish(total), bowl.finish(total))
    }
}

#[derive(Default)]
struct Acc {
    n: u64,
    b: Option<[u32; 4]>,
}

impl Acc {
    fn add(&mut self, u: u32, v: u32) {
        self.n += 1;
        self.b = Some(match self.b {
            None => [u, v, u, v],
            Some([a, b, c, d]) => [a.min(u), b.min(v), c.max(u), d.max(v)],
        });
    }
    fn finish(self, total: f64) -> Footprint {
        Footprint { pixels: self.n, sensor_fraction: self.n as f64 / total, bounds_px: self.b }
    }
}

/// Meridian-plane intersection of the camera ray at angle `theta` from the optical axis with the
/// upper branch `r²/a² − y²/b² = −1`, without bounds: returns `(r, y)` in mm.
/// `d = (sin θ, cos θ)`, `t = a²(c·d_y + b)/((a·d_y − b·d_r)(a·d_y + b·d_r))` (unit `d`, so `ρ = 1`).
fn meridian_hit(a: f64, b: f64, c: f64, theta: f64) -> (f64, f64) {
    let (dr, dy) = theta.sin_cos();
    let den = (a * dy - b * dr) * (a * dy + b * dr);
    let t = a * a * (c * dy + b) / den;
    let y = b * (a * a * dy + b * c * dr * dr) / den;
    (t * dr, y)
}
