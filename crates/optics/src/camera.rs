//! The conventional camera at the pinhole `F'`, looking along +y at the mirror.
//!
//! Pixel `(u, v)`: u to the right (+x), v down (−z), pixel centres at integer coordinates (OpenCV's
//! convention), so the sensor covers `[−0.5, width − 0.5] × [−0.5, height − 0.5]`. The camera ray
//! of a pixel is `d = ((u − cx)/focal_px, 1, −(v − cy)/focal_px)` in the mirror frame.

use crate::error::{Error, Result};
use crate::vec3::Vec3;

/// Largest accepted sensor side in pixels.
pub const MAX_SENSOR_PX: u32 = 16384;

/// Validated pinhole intrinsics and the lens circle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    focal_px: f64,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
    /// Half-angle of the lens cone (radians); `None` = the lens the mirror needs (see [`crate::Rig`]).
    lens_half_fov: Option<f64>,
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
        Ok(Camera { focal_px, cx, cy, width, height, lens_half_fov: lens_half_fov_deg.map(f64::to_radians) })
    }

    /// The paper's sensor: 640×480, λ = 497 read as the focal length in pixels, principal point at
    /// the image centre `(319.5, 239.5)`, the lens the mirror needs.
    pub fn paper_table1() -> Self {
        Camera { focal_px: 497.0, cx: 319.5, cy: 239.5, width: 640, height: 480, lens_half_fov: None }
    }

    /// Focal length in pixels.
    pub fn focal_px(&self) -> f64 {
        self.focal_px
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

    /// Camera ray of pixel `(u, v)`: `((u − cx)/focal_px, 1, −(v − cy)/focal_px)`, mirror frame.
    #[inline]
    pub fn ray_from_pixel(&self, u: f64, v: f64) -> Vec3 {
        let inv_f = 1.0 / self.focal_px;
        Vec3::new((u - self.cx) * inv_f, 1.0, -(v - self.cy) * inv_f)
    }

    /// Pixel of the camera ray `d` (from `F'`): `u = cx + f·d_x/d_y`, `v = cy − f·d_z/d_y`.
    /// `None` for `d_y ≤ 0` (behind the camera). The pixel may lie outside the sensor.
    #[inline(always)]
    pub fn pixel_from_ray(&self, d: Vec3) -> Option<[f64; 2]> {
        if !(d.y > 0.0) {
            return None;
        }
        let s = self.focal_px / d.y;
        let px = [self.cx + s * d.x, self.cy - s * d.z];
        (px[0].is_finite() && px[1].is_finite()).then_some(px)
    }

    /// `true` when `(u, v)` lies on the sensor, `[−0.5, width − 0.5] × [−0.5, height − 0.5]`.
    #[inline(always)]
    pub fn on_sensor(&self, u: f64, v: f64) -> bool {
        u >= -0.5 && u <= f64::from(self.width) - 0.5 && v >= -0.5 && v <= f64::from(self.height) - 0.5
    }
}
