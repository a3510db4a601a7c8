//! Rotations: 3×3 matrices in `f64`, built from Tait–Bryan angles.

use crate::vec3::Vec3;

/// A 3×3 rotation matrix (row-major), `f64`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rot3 {
    /// Rows of the matrix.
    pub m: [[f64; 3]; 3],
}

impl Rot3 {
    /// The identity.
    pub const IDENTITY: Rot3 = Rot3 { m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]] };

    /// Tait–Bryan z-y'-x'' (yaw, then pitch, then roll; radians) as in ISO 8855:
    /// `R = Rz(yaw)·Ry(pitch)·Rx(roll)`. Positive yaw turns +x toward +y (left), positive pitch
    /// turns +x toward −z (nose down), positive roll turns +y toward +z.
    pub fn from_yaw_pitch_roll(yaw: f64, pitch: f64, roll: f64) -> Rot3 {
        let (sy, cy) = yaw.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let (sr, cr) = roll.sin_cos();
        Rot3 {
            m: [
                [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                [-sp, cp * sr, cp * cr],
            ],
        }
    }

    /// `self · v`.
    #[inline]
    pub fn apply(&self, v: Vec3) -> Vec3 {
        let m = &self.m;
        Vec3::new(
            m[0][0] * v.x + m[0][1] * v.y + m[0][2] * v.z,
            m[1][0] * v.x + m[1][1] * v.y + m[1][2] * v.z,
            m[2][0] * v.x + m[2][1] * v.y + m[2][2] * v.z,
        )
    }

    /// The inverse rotation (the transpose).
    pub fn transpose(&self) -> Rot3 {
        let m = &self.m;
        Rot3 { m: [[m[0][0], m[1][0], m[2][0]], [m[0][1], m[1][1], m[2][1]], [m[0][2], m[1][2], m[2][2]]] }
    }
}
