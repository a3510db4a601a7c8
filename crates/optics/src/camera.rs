//! The conventional camera at the pinhole `F'`, looking along +y at the mirror.
//!
//! Pixel `(u, v)`: u to the right (+x), v down (−z), pixel centres at integer coordinates (OpenCV's
//! convention), so the sensor covers `[−0.5, width − 0.5] × [−0.5, height − 0.5]`. The camera ray
//! of a pixel is `d = ((u − cx)/focal_px, 1, −(v − cy)/fy_px)` in the mirror frame, where `fy_px`
//! (the focal length along the sensor's columns) is `focal_px` unless the camera's pixels are not
//! square ([`Camera::with_fy`]). No skew: the sensor's rows and columns are perpendicular.

use crate::distortion::Distortion;
use crate::error::{Error, Result};
use crate::vec3::Vec3;

/// Largest accepted sensor side in pixels.
pub const MAX_SENSOR_PX: u32 = 16384;

/// Validated pinhole intrinsics and the lens circle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    focal_px: f64,
    /// Focal length along v (px): `focal_px` for square pixels.
    fy_px: f64,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
    /// Half-angle of the lens cone (radians); `None` = the lens the mirror needs (see [`crate::Rig`]).
    lens_half_fov: Option<f64>,
    /// Lens distortion (none for the nominal pinhole).
    distortion: Distortion,
}

impl Camera {
    /// Validates and builds intrinsics.
    ///
    /// `focal_px` finite and `> 0`; `width`, `height` in `1..=16384`; the principal point inside
    /// the sensor (`cx ∈ [−0.5, width − 0.5]`, likewise `cy`); `lens_half_fov_deg`, when given, in
    /// `(0, 90)`.
    pub fn new(
        focal_px: f64,
        cx: f64,
        cy: f64,
        width: u32,
        height: u32,
        lens_half_fov_deg: Option<f64>,
    ) -> Result<Self> {
        if !(focal_px.is_finite() && focal_px > 0.0) {
            return Err(Error::OutOfRange {
                field: "camera.focal_px",
                value: focal_px,
                allowed: "finite and > 0".into(),
            });
        }
        for (field, v) in [("camera.width", width), ("camera.height", height)] {
            if v == 0 || v > MAX_SENSOR_PX {
                return Err(Error::OutOfRange {
                    field,
                    value: f64::from(v),
                    allowed: format!("an integer in [1, {MAX_SENSOR_PX}]"),
                });
            }
        }
        for (field, v, side) in [("camera.cx", cx, width), ("camera.cy", cy, height)] {
            let hi = f64::from(side) - 0.5;
            if !(v.is_finite() && (-0.5..=hi).contains(&v)) {
                return Err(Error::OutOfRange {
                    field,
                    value: v,
                    allowed: format!("inside the sensor, in [-0.5, {hi}]"),
                });
            }
        }
        if let Some(deg) = lens_half_fov_deg {
            if !(deg.is_finite() && deg > 0.0 && deg < 90.0) {
                return Err(Error::OutOfRange {
                    field: "camera.lens_half_fov_deg",
                    value: deg,
                    allowed: "in (0, 90) degrees".into(),
                });
            }
        }
        Ok(Camera {
            focal_px,
            fy_px: focal_px,
            cx,
            cy,
            width,
            height,
            lens_half_fov: lens_half_fov_deg.map(f64::to_radians),
            distortion: Distortion::NONE,
        })
    }

    /// This camera with lens `distortion`, rejected when it folds the image over the sensor
    /// ([`Distortion::check_no_fold`] on the sensor's normalized extent).
    pub fn with_distortion(mut self, distortion: Distortion) -> Result<Self> {
        let (fx, fy) = (self.focal_px, self.fy_px);
        let x = [(-0.5 - self.cx) / fx, (f64::from(self.width) - 0.5 - self.cx) / fx];
        let y = [(-0.5 - self.cy) / fy, (f64::from(self.height) - 0.5 - self.cy) / fy];
        distortion.check_no_fold(x, y)?;
        self.distortion = distortion;
        Ok(self)
    }

    /// Allowed `fy_px / focal_px`: pixels no more than twice as tall as wide or the reverse
    /// (real sensors are within a fraction of a percent of square).
    pub const ASPECT_RANGE: [f64; 2] = [0.5, 2.0];

    /// This camera with focal length `fy_px` along v (non-square pixels; `focal_px` stays the
    /// focal length along u). `fy_px / focal_px` in [`Self::ASPECT_RANGE`]; the lens
    /// distortion, if any, is checked again for folding over the sensor's new normalized extent.
    pub fn with_fy(mut self, fy_px: f64) -> Result<Self> {
        let [lo, hi] = Self::ASPECT_RANGE;
        let aspect = fy_px / self.focal_px;
        if !(fy_px.is_finite() && (lo..=hi).contains(&aspect)) {
            return Err(Error::OutOfRange {
                field: "camera.fy_px",
                value: fy_px,
                allowed: format!(
                    "finite, with fy_px / focal_px in [{lo}, {hi}] (here [{}, {}] px)",
                    lo * self.focal_px,
                    hi * self.focal_px
                ),
            });
        }
        self.fy_px = fy_px;
        let d = self.distortion;
        if d.is_none() {
            Ok(self)
        } else {
            self.with_distortion(d)
        }
    }

    /// The lens distortion.
    pub fn distortion(&self) -> &Distortion {
        &self.distortion
    }

    /// The camera ray of pixel `(u, v)` with the lens distortion undone:
    /// `(x_u, 1, −y_u)` where `(x_u, y_u)` undistorts `((u − cx)/fx, (v − cy)/fy)`. The same as
    /// [`Self::ray_from_pixel`] without distortion; `None` where undistortion does not converge.
    #[inline]
    pub fn undistorted_ray(&self, u: f64, v: f64) -> Option<Vec3> {
        if self.distortion.is_none() {
            return Some(self.ray_from_pixel(u, v));
        }
        // Reciprocals, as before fy_px existed: square pixels give the same bits.
        let (inv_fx, inv_fy) = (1.0 / self.focal_px, 1.0 / self.fy_px);
        let (x, y) = self.distortion.undistort((u - self.cx) * inv_fx, (v - self.cy) * inv_fy)?;
        Some(Vec3::new(x, 1.0, -y))
    }

    /// The paper's sensor: 640×480, λ = 497 read as the focal length in pixels, principal point at
    /// the image centre `(319.5, 239.5)`, the lens the mirror needs.
    pub fn paper_table1() -> Self {
        Camera {
            focal_px: 497.0,
            fy_px: 497.0,
            cx: 319.5,
            cy: 239.5,
            width: 640,
            height: 480,
            lens_half_fov: None,
            distortion: Distortion::NONE,
        }
    }

    /// Focal length in pixels (along u; along v too unless [`Self::with_fy`] made it differ).
    pub fn focal_px(&self) -> f64 {
        self.focal_px
    }
    /// Focal length along v (px): [`Self::focal_px`] for square pixels.
    pub fn fy_px(&self) -> f64 {
        self.fy_px
    }
    /// The pixel aspect `fy_px / focal_px` (1 for square pixels).
    pub fn aspect(&self) -> f64 {
        self.fy_px / self.focal_px
    }
    /// Principal point, column (px).
    pub fn cx(&self) -> f64 {
        self.cx
    }
    /// Principal point, row (px).
    pub fn cy(&self) -> f64 {
        self.cy
    }
    /// Sensor width (px).
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Sensor height (px).
    pub fn height(&self) -> u32 {
        self.height
    }
    /// The configured lens half-angle (radians), if any.
    pub fn lens_half_fov(&self) -> Option<f64> {
        self.lens_half_fov
    }

    /// Pinhole camera ray of pixel `(u, v)`: `((u − cx)/focal_px, 1, −(v − cy)/fy_px)`, mirror
    /// frame (no distortion: [`Self::undistorted_ray`] undoes the lens's).
    #[inline]
    pub fn ray_from_pixel(&self, u: f64, v: f64) -> Vec3 {
        // One reciprocal each (for square pixels the same one): the closed forms' arithmetic.
        let (inv_fx, inv_fy) = (1.0 / self.focal_px, 1.0 / self.fy_px);
        Vec3::new((u - self.cx) * inv_fx, 1.0, -(v - self.cy) * inv_fy)
    }

    /// Pixel of the camera ray `d` (from `F'`): `u = cx + fx·d_x/d_y`, `v = cy − fy·d_z/d_y`, with
    /// the lens distortion applied to `(d_x/d_y, −d_z/d_y)` when there is one. `None` for
    /// `d_y ≤ 0` (behind the camera). The pixel may lie outside the sensor.
    #[inline(always)]
    pub fn pixel_from_ray(&self, d: Vec3) -> Option<[f64; 2]> {
        if !(d.y > 0.0) {
            return None;
        }
        let px = if self.distortion.is_none() {
            let (sx, sy) = (self.focal_px / d.y, self.fy_px / d.y);
            [self.cx + sx * d.x, self.cy - sy * d.z]
        } else {
            let (x, y) = self.distortion.distort(d.x / d.y, -d.z / d.y);
            [self.cx + self.focal_px * x, self.cy + self.fy_px * y]
        };
        (px[0].is_finite() && px[1].is_finite()).then_some(px)
    }

    /// `true` when `(u, v)` lies on the sensor, `[−0.5, width − 0.5] × [−0.5, height − 0.5]`.
    #[inline(always)]
    pub fn on_sensor(&self, u: f64, v: f64) -> bool {
        u >= -0.5 && u <= f64::from(self.width) - 0.5 && v >= -0.5 && v <= f64::from(self.height) - 0.5
    }
}
