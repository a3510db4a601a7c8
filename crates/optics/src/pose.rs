//! The mirror's pose relative to the camera (a real unit's assembly error):
//!
//! ```text
//! p_nominal = R · p_mirror + decenter_mm,     R = Rz(rz) · Ry(ry) · Rx(rx)
//! ```
//!
//! where the nominal frame is the camera-attached frame of the design (pinhole at
//! `F′ = (0, −c, 0)`, looking along +y: the mirror frame of a perfect unit) and `p_mirror` is a
//! point in the mirror's own frame (where its surface equations hold). Rotations in radians inside,
//! `rotation_deg = [rx, ry, rz]` in the config; `decenter_mm = [dx, dy, dz]`. The zero pose is the
//! nominal unit exactly (the rig keeps its closed forms then).

use crate::error::{Error, Result};
use crate::rot3::Rot3;
use crate::vec3::Vec3;

/// Largest accepted rotation about each axis (degrees): beyond a few degrees the unit is broken,
/// not misaligned, and the forward model's start from the nominal solution is no longer close.
pub const MAX_ROTATION_DEG: f64 = 5.0;
/// Largest accepted decentre along each axis (mm).
pub const MAX_DECENTER_MM: f64 = 5.0;

/// A validated mirror pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MirrorPose {
    rotation_rad: [f64; 3],
    decenter_mm: Vec3,
    /// `nominal_from_mirror` rotation `R`.
    r: Rot3,
    /// `R^T`: `mirror_from_nominal`.
    rt: Rot3,
}

impl MirrorPose {
    /// Validates `rotation_deg = [rx, ry, rz]` (each within ±5°) and `decenter_mm` (each within
    /// ±5 mm), all finite.
    pub fn new(rotation_deg: [f64; 3], decenter_mm: [f64; 3]) -> Result<Self> {
        const ROT: [&str; 3] =
            ["mirror.pose.rotation_deg[0]", "mirror.pose.rotation_deg[1]", "mirror.pose.rotation_deg[2]"];
        const DEC: [&str; 3] =
            ["mirror.pose.decenter_mm[0]", "mirror.pose.decenter_mm[1]", "mirror.pose.decenter_mm[2]"];
        for (k, &v) in rotation_deg.iter().enumerate() {
            if !(v.is_finite() && v.abs() <= MAX_ROTATION_DEG) {
                return Err(Error::OutOfRange {
                    field: ROT[k],
                    value: v,
                    allowed: format!("in [-{MAX_ROTATION_DEG}, {MAX_ROTATION_DEG}] degrees"),
                });
            }
        }
        for (k, &v) in decenter_mm.iter().enumerate() {
            if !(v.is_finite() && v.abs() <= MAX_DECENTER_MM) {
                return Err(Error::OutOfRange {
                    field: DEC[k],
                    value: v,
                    allowed: format!("in [-{MAX_DECENTER_MM}, {MAX_DECENTER_MM}] mm"),
                });
            }
        }
        let rotation_rad = rotation_deg.map(f64::to_radians);
        let r = Rot3::from_yaw_pitch_roll(rotation_rad[2], rotation_rad[1], rotation_rad[0]);
        Ok(MirrorPose { rotation_rad, decenter_mm: Vec3::from(decenter_mm), r, rt: r.transpose() })
    }

    /// The identity pose (the nominal unit).
    pub fn identity() -> Self {
        MirrorPose {
            rotation_rad: [0.0; 3],
            decenter_mm: Vec3::new(0.0, 0.0, 0.0),
            r: Rot3::IDENTITY,
            rt: Rot3::IDENTITY,
        }
    }

    /// `true` for the exact zero pose.
    pub fn is_identity(&self) -> bool {
        self.rotation_rad == [0.0; 3] && self.decenter_mm == Vec3::new(0.0, 0.0, 0.0)
    }

    /// `[rx, ry, rz]`, radians.
    pub fn rotation_rad(&self) -> [f64; 3] {
        self.rotation_rad
    }

    /// The decentre (mm).
    pub fn decenter_mm(&self) -> Vec3 {
        self.decenter_mm
    }

    /// `R` (`nominal_from_mirror`).
    pub fn nominal_from_mirror(&self) -> Rot3 {
        self.r
    }

    /// A point of the mirror's frame in the nominal frame: `R·p + d`.
    #[inline(always)]
    pub fn point_to_nominal(&self, p_in_mirror: Vec3) -> Vec3 {
        self.r.apply(p_in_mirror) + self.decenter_mm
    }

    /// A point of the nominal frame in the mirror's frame: `Rᵀ·(p − d)`.
    #[inline(always)]
    pub fn point_to_mirror(&self, p_in_nominal: Vec3) -> Vec3 {
        self.rt.apply(p_in_nominal - self.decenter_mm)
    }

    /// A direction of the mirror's frame in the nominal frame: `R·v`.
    #[inline(always)]
    pub fn dir_to_nominal(&self, v_in_mirror: Vec3) -> Vec3 {
        self.r.apply(v_in_mirror)
    }

    /// A direction of the nominal frame in the mirror's frame: `Rᵀ·v`.
    #[inline(always)]
    pub fn dir_to_mirror(&self, v_in_nominal: Vec3) -> Vec3 {
        self.rt.apply(v_in_nominal)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn the_limits_are_named_and_the_transforms_invert() {
        let e = MirrorPose::new([5.5, 0.0, 0.0], [0.0; 3]).unwrap_err().to_string();
        assert!(e.contains("mirror.pose.rotation_deg[0] = 5.5: must be in [-5, 5] degrees"), "{e}");
        let e = MirrorPose::new([0.0; 3], [0.0, -6.0, 0.0]).unwrap_err().to_string();
        assert!(e.contains("mirror.pose.decenter_mm[1] = -6: must be in [-5, 5] mm"), "{e}");
        assert!(MirrorPose::new([f64::NAN, 0.0, 0.0], [0.0; 3]).is_err());
        let p = MirrorPose::new([5.0, -5.0, 5.0], [5.0, -5.0, 5.0]).unwrap();
        let q = Vec3::new(1.0, 30.0, -7.0);
        assert!(p.point_to_mirror(p.point_to_nominal(q)).max_abs_diff(q) < 1e-13);
        assert!(p.dir_to_mirror(p.dir_to_nominal(q)).max_abs_diff(q) < 1e-13);
        // R = Rz·Ry·Rx: a pure rx turns +y toward +z.
        let rx = MirrorPose::new([5.0, 0.0, 0.0], [0.0; 3]).unwrap();
        let v = rx.dir_to_nominal(Vec3::new(0.0, 1.0, 0.0));
        assert!((v.z - 5f64.to_radians().sin()).abs() < 1e-15 && v.z > 0.0);
    }
}
