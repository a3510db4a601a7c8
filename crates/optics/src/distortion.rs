//! Lens distortion of the conventional camera (Brown–Conrady, the simulator's and OpenCV's
//! convention), on normalized image coordinates `x = (u − cx)/f`, `y = (v − cy)/f` (v down):
//!
//! ```text
//! r² = x_u² + y_u²,   s = 1 + k1·r² + k2·r⁴
//! x_d = x_u·s + 2·p1·x_u·y_u + p2·(r² + 2·x_u²)
//! y_d = y_u·s + p1·(r² + 2·y_u²) + 2·p2·x_u·y_u
//! ```
//!
//! `d` = distorted = what the sensor records; `u` = undistorted = the pinhole ray
//! `(x_u, 1, −y_u)`. All zero is the pinhole camera, exactly (the nominal model's closed forms are
//! used then).

use crate::error::{Error, Result};

/// Largest accepted |k1|, |k2| (normalized units; k1 = ±1 bends a 40° field by tens of %).
pub const MAX_RADIAL: f64 = 1.0;
/// Largest accepted |p1|, |p2|.
pub const MAX_TANGENTIAL: f64 = 0.1;
/// Undistortion stops when the Newton step is below this (normalized units: 1e-13 of the focal
/// length, ~1e-10 px for f = 1000 px).
const UNDISTORT_TOL: f64 = 1e-13;
/// Undistortion gives up after this many Newton steps (it takes 2–4 inside the validated range).
const UNDISTORT_MAX_ITERS: usize = 30;

/// Radial (`k1`, `k2`) and tangential (`p1`, `p2`) distortion coefficients.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Distortion {
    /// r² coefficient.
    pub k1: f64,
    /// r⁴ coefficient.
    pub k2: f64,
    /// First tangential coefficient.
    pub p1: f64,
    /// Second tangential coefficient.
    pub p2: f64,
}

impl Distortion {
    /// No distortion.
    pub const NONE: Distortion = Distortion { k1: 0.0, k2: 0.0, p1: 0.0, p2: 0.0 };

    /// Validates the coefficients' ranges (`|k| ≤ 1`, `|p| ≤ 0.1`, finite). Whether they fold a
    /// given sensor is [`Self::check_no_fold`]'s business.
    pub fn new(k1: f64, k2: f64, p1: f64, p2: f64) -> Result<Self> {
        for (field, v, max) in [
            ("camera.k1", k1, MAX_RADIAL),
            ("camera.k2", k2, MAX_RADIAL),
            ("camera.p1", p1, MAX_TANGENTIAL),
            ("camera.p2", p2, MAX_TANGENTIAL),
        ] {
            if !(v.is_finite() && v.abs() <= max) {
                return Err(Error::OutOfRange { field, value: v, allowed: format!("in [-{max}, {max}]") });
            }
        }
        Ok(Distortion { k1, k2, p1, p2 })
    }

    /// `true` when every coefficient is zero: the pinhole camera.
    pub fn is_none(&self) -> bool {
        *self == Self::NONE
    }

    /// Distorted normalized coordinates of the undistorted `(x, y)` (the formula above).
    #[inline(always)]
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let s = 1.0 + r2 * (self.k1 + self.k2 * r2);
        (
            x * s + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * s + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// The Jacobian `∂(x_d, y_d)/∂(x_u, y_u)` at `(x, y)`, rows `[∂x_d, ∂y_d]`.
    #[inline]
    pub fn jacobian(&self, x: f64, y: f64) -> [[f64; 2]; 2] {
        let (k1, k2, p1, p2) = (self.k1, self.k2, self.p1, self.p2);
        let r2 = x * x + y * y;
        let s = 1.0 + r2 * (k1 + k2 * r2);
        // ∂s/∂x = (2k1 + 4k2·r²)·x, likewise y.
        let ds = 2.0 * k1 + 4.0 * k2 * r2;
        [
            [s + x * ds * x + 2.0 * p1 * y + 6.0 * p2 * x, x * ds * y + 2.0 * p1 * x + 2.0 * p2 * y],
            [y * ds * x + 2.0 * p1 * x + 2.0 * p2 * y, s + y * ds * y + 6.0 * p1 * y + 2.0 * p2 * x],
        ]
    }

    /// The undistorted `(x_u, y_u)` whose distortion is `(xd, yd)`: Newton's method from
    /// `(xd, yd)` with the analytic Jacobian, until the step is below 1e-13 (normalized). `None`
    /// when it does not converge (a folded or wildly extrapolated lens) or the Jacobian is
    /// singular: never a wrong point.
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        if self.is_none() {
            return Some((xd, yd));
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..UNDISTORT_MAX_ITERS {
            let (fx, fy) = self.distort(x, y);
            let (rx, ry) = (fx - xd, fy - yd);
            let j = self.jacobian(x, y);
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if !(det > 0.0) {
                return None;
            }
            let dx = (j[1][1] * rx - j[0][1] * ry) / det;
            let dy = (j[0][0] * ry - j[1][0] * rx) / det;
            x -= dx;
            y -= dy;
            if !(x.is_finite() && y.is_finite()) {
                return None;
            }
            if dx.abs().max(dy.abs()) <= UNDISTORT_TOL * (1.0 + x.abs().max(y.abs())) {
                return Some((x, y));
            }
        }
        None
    }

    /// Fails when the distortion folds the image over the normalized region
    /// `[x_min, x_max] × [y_min, y_max]` (the sensor seen through `1/f`): somewhere in it the
    /// distortion's Jacobian is not positive definite in orientation (`det ≤ 0`), so two
    /// directions would land on one pixel and undistortion has no unique answer. Checked on a
    /// 65 × 65 grid of undistorted points covering the region's preimage, plus the radial profile
    /// along the diagonals at 1/1024 steps (where a fold of radial distortion starts).
    pub fn check_no_fold(&self, x_range: [f64; 2], y_range: [f64; 2]) -> Result<()> {
        if self.is_none() {
            return Ok(());
        }
        let fold = |x: f64, y: f64| {
            let j = self.jacobian(x, y);
            !(j[0][0] * j[1][1] - j[0][1] * j[1][0] > 0.0)
        };
        let err = |x: f64, y: f64| Error::DistortionFolds {
            k1: self.k1,
            k2: self.k2,
            p1: self.p1,
            p2: self.p2,
            at: [x, y],
        };
        // The radial profile: r_d(r) = r·(1 + k1 r² + k2 r⁴) must increase up to the farthest
        // corner's distorted radius (it is reached first along the way if the lens is sane).
        let r_far = [x_range[0], x_range[1]]
            .iter()
            .flat_map(|&x| [y_range[0], y_range[1]].map(move |y| x.hypot(y)))
            .fold(0.0, f64::max);
        let mut r = 0.0;
        let step = r_far.max(1e-3) / 1024.0;
        let mut prev = 0.0;
        while prev < r_far {
            r += step;
            let r2 = r * r;
            let rd = r * (1.0 + r2 * (self.k1 + self.k2 * r2));
            if !(rd > prev) {
                return Err(err(r * std::f64::consts::FRAC_1_SQRT_2, r * std::f64::consts::FRAC_1_SQRT_2));
            }
            prev = rd;
            if r > 100.0 * r_far.max(1.0) {
                break;
            }
        }
        // The 2-D grid over the sensor: each distorted point must undistort, to a place where the
        // Jacobian keeps its orientation.
        const N: usize = 64;
        for a in 0..=N {
            for b in 0..=N {
                let xd = x_range[0] + (x_range[1] - x_range[0]) * a as f64 / N as f64;
                let yd = y_range[0] + (y_range[1] - y_range[0]) * b as f64 / N as f64;
                match self.undistort(xd, yd) {
                    Some((x, y)) if !fold(x, y) => {}
                    Some((x, y)) => return Err(err(x, y)),
                    None => return Err(err(xd, yd)),
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn undistort_inverts_distort_and_the_jacobian_is_the_derivative() {
        let d = Distortion::new(-0.1, 0.02, 0.001, -0.0015).unwrap();
        for (x, y) in [(0.0, 0.0), (0.3, -0.2), (-0.35, 0.35), (1e-9, -1e-9)] {
            let (xd, yd) = d.distort(x, y);
            let (xu, yu) = d.undistort(xd, yd).unwrap();
            assert!((xu - x).abs() < 1e-14 && (yu - y).abs() < 1e-14, "({x}, {y}) → ({xu}, {yu})");
            // Central differences, h = 1e-6: error ~h² · third derivative ≈ 1e-11.
            let h = 1e-6;
            let j = d.jacobian(x, y);
            let (ax, ay) = d.distort(x + h, y);
            let (bx, by) = d.distort(x - h, y);
            let (cx, cy) = d.distort(x, y + h);
            let (ex, ey) = d.distort(x, y - h);
            let fd = [
                [(ax - bx) / (2.0 * h), (cx - ex) / (2.0 * h)],
                [(ay - by) / (2.0 * h), (cy - ey) / (2.0 * h)],
            ];
            for r in 0..2 {
                for c in 0..2 {
                    assert!((j[r][c] - fd[r][c]).abs() < 1e-8, "J[{r}][{c}] {} vs {}", j[r][c], fd[r][c]);
                }
            }
        }
    }

    #[test]
    fn a_folding_lens_is_a_named_error_and_a_mild_one_is_not() {
        let range = ([-0.65, 0.65], [-0.5, 0.5]);
        assert!(Distortion::new(-0.1, 0.0, 0.0, 0.0).unwrap().check_no_fold(range.0, range.1).is_ok());
        // r_d = r(1 − r²) turns back at r = 1/√3 ≈ 0.58 < the corner's 0.82: folded.
        let e = Distortion::new(-1.0, 0.0, 0.0, 0.0).unwrap().check_no_fold(range.0, range.1).unwrap_err();
        assert!(e.to_string().contains("folds the image"), "{e}");
        let e = Distortion::new(2.0, 0.0, 0.0, 0.0).unwrap_err().to_string();
        assert!(e.contains("camera.k1 = 2: must be in [-1, 1]"), "{e}");
        assert!(Distortion::new(f64::NAN, 0.0, 0.0, 0.0).is_err());
    }
}
