//! Rotations and the mount: where the mirror frame sits in the vehicle frame (ISO 8855: x forward,
//! y left, z up, metres, origin on the ground plane).

use mirrorview_optics::Vec3;

use crate::error::{Error, Result};

pub use mirrorview_optics::Rot3;

/// `[mount]`: rotation and position of the mirror frame in the vehicle frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MountConfig {
    /// Position of the mirror frame's origin (metres, vehicle frame); `z` is its height above the
    /// ground plane.
    pub position_m: [f64; 3],
    /// Yaw of the mirror frame (degrees, about vehicle z).
    #[serde(default)]
    pub yaw_deg: f64,
    /// Pitch (degrees, about the once-yawed y axis).
    #[serde(default)]
    pub pitch_deg: f64,
    /// Roll (degrees, about the twice-rotated x axis).
    #[serde(default)]
    pub roll_deg: f64,
}

impl Default for MountConfig {
    /// A mirror frame aligned with the vehicle frame, 1 m above the ground.
    fn default() -> Self {
        MountConfig { position_m: [0.0, 0.0, 1.0], yaw_deg: 0.0, pitch_deg: 0.0, roll_deg: 0.0 }
    }
}

/// A validated mount: `point_in_vehicle = vehicle_from_mirror · point_in_mirror + position`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mount {
    /// Rotation taking mirror-frame vectors to vehicle-frame vectors.
    pub vehicle_from_mirror: Rot3,
    /// The inverse rotation.
    pub mirror_from_vehicle: Rot3,
    /// Position of the mirror frame's origin in the vehicle frame (metres).
    pub position_m: Vec3,
}

impl MountConfig {
    /// Validates: finite angles within ±360°, a finite position.
    pub fn build(&self) -> Result<Mount> {
        for (field, v) in
            [("yaw_deg", self.yaw_deg), ("pitch_deg", self.pitch_deg), ("roll_deg", self.roll_deg)]
        {
            if !(v.is_finite() && v.abs() <= 360.0) {
                return Err(Error::BadMount { field, value: v, allowed: "finite, in [-360, 360]".into() });
            }
        }
        for v in self.position_m {
            if !v.is_finite() {
                return Err(Error::BadMount { field: "position_m", value: v, allowed: "finite".into() });
            }
        }
        let r = Rot3::from_yaw_pitch_roll(
            self.yaw_deg.to_radians(),
            self.pitch_deg.to_radians(),
            self.roll_deg.to_radians(),
        );
        Ok(Mount {
            vehicle_from_mirror: r,
            mirror_from_vehicle: r.transpose(),
            position_m: Vec3::from(self.position_m),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_turns_forward_to_left() {
        let r = Rot3::from_yaw_pitch_roll(90f64.to_radians(), 0.0, 0.0);
        let v = r.apply(Vec3::new(1.0, 0.0, 0.0));
        assert!(v.max_abs_diff(Vec3::new(0.0, 1.0, 0.0)) < 1e-15);
        let r = Rot3::from_yaw_pitch_roll(0.0, 90f64.to_radians(), 0.0);
        assert!(r.apply(Vec3::new(1.0, 0.0, 0.0)).max_abs_diff(Vec3::new(0.0, 0.0, -1.0)) < 1e-15);
    }

    #[test]
    fn transpose_inverts() {
        let r = Rot3::from_yaw_pitch_roll(0.3, -0.2, 1.1);
        let v = Vec3::new(0.3, -2.0, 5.0);
        assert!(r.transpose().apply(r.apply(v)).max_abs_diff(v) < 1e-14);
    }

    #[test]
    fn bad_mount_fields_are_named() {
        let m = MountConfig { yaw_deg: f64::NAN, ..MountConfig::default() };
        assert!(m.build().unwrap_err().to_string().starts_with("mount.yaw_deg = NaN"));
        let m = MountConfig { position_m: [0.0, f64::INFINITY, 0.0], ..MountConfig::default() };
        assert!(m.build().unwrap_err().to_string().contains("mount.position_m"));
    }
}
