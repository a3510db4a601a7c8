//! The combined hyperbolic mirror: a hyperbolic cylinder above the seam (`z ≥ 0`) and half a
//! hyperboloid of revolution (the "bowl") below it, sharing the focus `F = (0, c, 0)`.
//!
//! All lengths are millimetres in the mirror frame (x across, y along the camera's optical axis
//! from the camera to the mirror, z up). The mirror is the upper branch `y > 0` of
//! `x²/a² − y²/b² = −1` (cylinder) and `(x² + z²)/a² − y²/b² = −1` (bowl).

use crate::compensated::diff_of_squares;
use crate::error::{Error, Result};
use crate::vec3::{norm2, Vec3};

/// Smallest relative margin `(a·d_y − b·r)/(a·d_y + b·r)` allowed for the camera ray to the rim:
/// 4 ulp. Below it the rim's direction cannot be told apart from the asymptote's in `f64`. (The hit
/// itself keeps full precision at any margin: the cancelling factor is evaluated exactly, see
/// [`Mirror::hit_from_pinhole`]; the margin only measures how close to parallel the ray is.)
/// Real designs sit near 0.3 (the paper's: 0.34).
pub const MIN_RIM_MARGIN: f64 = 4.0 * f64::EPSILON;

/// Largest accepted mirror width: squares of every coordinate of a mirror point stay finite.
pub const MAX_LENGTH_MM: f64 = 1e100;

/// Which part of the combined mirror a ray meets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Section {
    /// The hyperbolic cylinder, `z ≥ 0`: not single-viewpoint, vertically rectilinear.
    Cylinder,
    /// The half hyperboloid of revolution, `z < 0`: single viewpoint at `F`.
    Bowl,
}

impl Section {
    /// The other section.
    pub fn other(self) -> Section {
        match self {
            Section::Cylinder => Section::Bowl,
            Section::Bowl => Section::Cylinder,
        }
    }

    /// The lowercase name used in JSON and config (`"cylinder"`, `"bowl"`).
    pub fn as_str(self) -> &'static str {
        match self {
            Section::Cylinder => "cylinder",
            Section::Bowl => "bowl",
        }
    }

    /// The section that handles a ray whose z component is `z`: the seam `z = 0` belongs to the
    /// cylinder, where both sections give the same point.
    #[inline]
    pub fn for_z(z: f64) -> Section {
        if z >= 0.0 {
            Section::Cylinder
        } else {
            Section::Bowl
        }
    }
}

/// Validated mirror parameters (paper Table 1) and the derived constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mirror {
    a_mm: f64,
    b_mm: f64,
    h1_mm: f64,
    h2_mm: f64,
    w_mm: f64,
    c_mm: f64,
    half_w_mm: f64,
    y_rim_mm: f64,
}

fn positive(field: &'static str, value: f64) -> Result<f64> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(Error::OutOfRange { field, value, allowed: "finite and > 0".into() })
    }
}

impl Mirror {
    /// Validates and builds a mirror.
    ///
    /// Each length must be finite and `> 0`; `h2 ≤ w/2` (the bowl cannot be deeper than its rim
    /// radius); and the rim must be reachable before the asymptote ([`MIN_RIM_MARGIN`]).
    pub fn new(a_mm: f64, b_mm: f64, h1_mm: f64, h2_mm: f64, w_mm: f64) -> Result<Self> {
        let a_mm = positive("mirror.a_mm", a_mm)?;
        let b_mm = positive("mirror.b_mm", b_mm)?;
        let h1_mm = positive("mirror.h1_mm", h1_mm)?;
        let h2_mm = positive("mirror.h2_mm", h2_mm)?;
        let w_mm = positive("mirror.w_mm", w_mm)?;
        if w_mm > MAX_LENGTH_MM {
            return Err(Error::OutOfRange {
                field: "mirror.w_mm",
                value: w_mm,
                allowed: format!("≤ {MAX_LENGTH_MM:e} mm (squares of every length stay finite)"),
            });
        }
        let half_w_mm = 0.5 * w_mm;
        if h2_mm > half_w_mm {
            return Err(Error::OutOfRange {
                field: "mirror.h2_mm",
                value: h2_mm,
                allowed: format!("in (0, w_mm/2 = {half_w_mm}]"),
            });
        }
        let c_mm = a_mm.hypot(b_mm);
        let q = half_w_mm / a_mm;
        // y_rim = b·sqrt(1 + (w/2a)²), via hypot so a huge w/a does not overflow the square.
        let y_rim_mm = b_mm * 1.0_f64.hypot(q);
        // Margin of the rim ray d = (w/2, y_rim + c): a·d_y − b·d_x = ab/(√(1+q²)+q) + ac > 0
        // (written without cancellation), relative to a·d_y + b·d_x.
        let margin_num = a_mm * b_mm / (1.0_f64.hypot(q) + q) + a_mm * c_mm;
        let margin_den = a_mm * (y_rim_mm + c_mm) + b_mm * half_w_mm;
        let margin = margin_num / margin_den;
        if !(y_rim_mm.is_finite() && margin_den.is_finite() && margin >= MIN_RIM_MARGIN) {
            return Err(Error::RimBeyondAsymptote {
                w_mm,
                ratio: q,
                max_ratio: c_mm / (2.0 * b_mm * MIN_RIM_MARGIN),
            });
        }
        Ok(Mirror { a_mm, b_mm, h1_mm, h2_mm, w_mm, c_mm, half_w_mm, y_rim_mm })
    }

    /// The paper's Table 1: a = 23.4125, b = 28.0950, h1 = 50, h2 = 30, w = 60 mm.
    pub fn paper_table1() -> Self {
        // The constants satisfy every check in `new` (tested), so build directly.
        let (a_mm, b_mm, h1_mm, h2_mm, w_mm) = (23.4125, 28.0950, 50.0, 30.0, 60.0);
        let half_w_mm = 0.5 * w_mm;
        Mirror {
            a_mm,
            b_mm,
            h1_mm,
            h2_mm,
            w_mm,
            c_mm: f64::hypot(a_mm, b_mm),
            half_w_mm,
            y_rim_mm: b_mm * 1.0_f64.hypot(half_w_mm / a_mm),
        }
    }

    /// Semi-axis `a` across the mirror (mm).
    pub fn a_mm(&self) -> f64 {
        self.a_mm
    }
    /// Semi-axis `b` along the optical axis (mm).
    pub fn b_mm(&self) -> f64 {
        self.b_mm
    }
    /// Height of the cylinder above the seam (mm).
    pub fn h1_mm(&self) -> f64 {
        self.h1_mm
    }
    /// Depth of the bowl below the seam (mm).
    pub fn h2_mm(&self) -> f64 {
        self.h2_mm
    }
    /// Width of the mirror across x (mm).
    pub fn w_mm(&self) -> f64 {
        self.w_mm
    }
    /// Focal distance `c = sqrt(a² + b²)` (mm).
    pub fn c_mm(&self) -> f64 {
        self.c_mm
    }
    /// y of the rim at the seam, `b·sqrt(1 + (w/2)²/a²)` (mm).
    pub fn y_rim_mm(&self) -> f64 {
        self.y_rim_mm
    }
    /// The mirror's focus `F = (0, c, 0)` (mm): the bowl's single viewpoint.
    pub fn focus(&self) -> Vec3 {
        Vec3::new(0.0, self.c_mm, 0.0)
    }
    /// The camera's pinhole `F' = (0, −c, 0)` (mm).
    pub fn pinhole(&self) -> Vec3 {
        Vec3::new(0.0, -self.c_mm, 0.0)
    }

    /// `true` when the point `p` (on the mirror's surface, mm) lies within `section`'s bounds:
    /// cylinder `|x| ≤ w/2, 0 ≤ z ≤ h1`; bowl `sqrt(x² + z²) ≤ w/2, −h2 ≤ z < 0`.
    #[inline(always)]
    pub fn in_bounds(&self, section: Section, p: Vec3) -> bool {
        match section {
            Section::Cylinder => p.x.abs() <= self.half_w_mm && p.z >= 0.0 && p.z <= self.h1_mm,
            // Squares: a point too far to square finitely is outside anyway (w is validated ≤ 1e100).
            Section::Bowl => {
                p.x * p.x + p.z * p.z <= self.half_w_mm * self.half_w_mm && p.z < 0.0 && -p.z <= self.h2_mm
            }
        }
    }

    /// Point where the camera ray `dir_in_mirror` (from `F'`, any positive length) meets the
    /// mirror's upper branch:
    ///
    /// ```text
    /// t   = a² / (c·d_y − b·ρ) = a²·(c·d_y + b·ρ) / D,      D = a²d_y² − b²r²
    /// y_C = −c + t·d_y        = b·(a²·ρ·d_y + b·c·r²) / D
    /// C   = (t·d_x, y_C, t·d_z)
    /// ```
    ///
    /// Cylinder (`d_z ≥ 0`): `ρ = hypot(d_x, d_y)`, `r = |d_x|`; bowl (`d_z < 0`): `ρ = |d|`,
    /// `r = hypot(d_x, d_z)`. The product form uses `c²d_y² − b²ρ² = a²d_y² − b²r²`; `D` is the only
    /// cancelling quantity (it vanishes for a ray parallel to an asymptote) and is evaluated with
    /// error-free transformations when it cancels, so `t` keeps full precision up to the asymptote;
    /// `y_C` is a sum of positive terms. Millimetres. `None` when the ray misses the branch
    /// (`D ≤ 0` or `d_y ≤ 0`), is not finite, or the hit leaves the section's bounds.
    #[inline]
    pub fn hit_from_pinhole(&self, dir_in_mirror: Vec3) -> Option<(Section, Vec3)> {
        let d = dir_in_mirror;
        let (a, b, c) = (self.a_mm, self.b_mm, self.c_mm);
        let section = Section::for_z(d.z);
        let dz = match section {
            Section::Cylinder => 0.0,
            Section::Bowl => d.z,
        };
        let den = diff_of_squares(a, d.y, b, d.x, b, dz);
        if !(den > 0.0 && d.y > 0.0) {
            // Also rejects NaN components.
            return None;
        }
        let r2 = d.x * d.x + dz * dz;
        let rho = match section {
            Section::Cylinder => norm2(d.x, d.y),
            Section::Bowl => d.length(),
        };
        let t = a * a * (c * d.y + b * rho) / den;
        let y = b * (a * a * rho * d.y + b * c * r2) / den;
        let p = Vec3::new(t * d.x, y, t * d.z);
        if !p.is_finite() || !self.in_bounds(section, p) {
            return None;
        }
        Some((section, p))
    }

    /// Point where the ray from `F` along `e` (any positive length; `e_z = 0` for the cylinder's
    /// plan) meets the section's quadric, with no bounds check: [`Self::point_from_focus`]'s
    /// formula. Millimetres. `None` when the quadric is not met.
    #[inline(always)]
    pub(crate) fn quadric_point_from_focus(&self, e: Vec3) -> Option<Vec3> {
        self.point_from_focus(e, e.length())
    }

    /// [`Self::quadric_point_from_focus`] when `|e|` is already known (`n = |e|`).
    #[inline(always)]
    pub(crate) fn quadric_point_from_focus_norm(&self, e: Vec3, n: f64) -> Option<Vec3> {
        self.point_from_focus(e, n)
    }

    /// Point where the ray from the focus `F` along `e = (e_x, e_y, e_z)` (any positive length)
    /// meets the upper branch, in a meridian form shared by both sections: with `e_r² = e_x² + e_z²`
    /// (bowl) or `e_x²` (cylinder, `e_z = 0`) and `n = |e|`,
    ///
    /// ```text
    /// s = a² / (b·n − c·e_y)                              e_y ≤ 0   (no cancellation)
    /// s = a²·(b·n + c·e_y) / D',   D' = b²e_r² − a²e_y²    e_y > 0
    /// y_C = b·(c·n − b·e_y)/(b·n − c·e_y)   (e_y ≤ 0),   c + s·e_y   (e_y > 0)
    /// ```
    ///
    /// so `C = (s·e_x, y_C, s·e_z)` (mm). `D'` is evaluated like `D` in
    /// [`Self::hit_from_pinhole`]. `None` when the ray never meets the branch (`D' ≤ 0`).
    #[inline(always)]
    fn point_from_focus(&self, e: Vec3, n: f64) -> Option<Vec3> {
        let (a, b, c) = (self.a_mm, self.b_mm, self.c_mm);
        let (s, y) = if e.y <= 0.0 {
            let den = b * n - c * e.y;
            (a * a / den, b * (c * n - b * e.y) / den)
        } else {
            let den = -diff_of_squares(a, e.y, b, e.x, b, e.z);
            if !(den > 0.0) {
                return None;
            }
            let s = a * a * (b * n + c * e.y) / den;
            (s, c + s * e.y)
        };
        let p = Vec3::new(s * e.x, y, s * e.z);
        p.is_finite().then_some(p)
    }

    /// Horizontal position `C_xy` where the cylinder is met by the horizontal direction
    /// `(e_x, e_y)` from the focus (any positive length), as [`Self::point_from_focus`] with
    /// `e_z = 0`. Returns `(x_C, y_C)` in mm; `None` when it misses the branch or `|x_C| > w/2`.
    #[inline(always)]
    pub fn cylinder_xy_toward(&self, e_x: f64, e_y: f64) -> Option<(f64, f64)> {
        let p = self.point_from_focus(Vec3::new(e_x, e_y, 0.0), norm2(e_x, e_y))?;
        (p.x.abs() <= self.half_w_mm).then_some((p.x, p.y))
    }

    /// Outward unit normal of the mirror surface at a point `p` on `section`: the normalized
    /// gradient of the surface equation, pointing away from the focus region (−y side of the
    /// surface faces the camera, so the normal points toward −y).
    pub fn normal_at(&self, section: Section, p: Vec3) -> Option<Vec3> {
        let (a2, b2) = (self.a_mm * self.a_mm, self.b_mm * self.b_mm);
        let g = match section {
            Section::Cylinder => Vec3::new(p.x / a2, -p.y / b2, 0.0),
            Section::Bowl => Vec3::new(p.x / a2, -p.y / b2, p.z / a2),
        };
        g.normalized()
    }
}
