//! Serde forms of the `[mirror]` and `[camera]` config tables, validated into [`Mirror`],
//! [`Camera`] and [`Rig`]. Unknown keys are rejected by the deserializer (they name the key).

use crate::camera::Camera;
use crate::distortion::Distortion;
use crate::error::Result;
use crate::mirror::Mirror;
use crate::pose::MirrorPose;
use crate::rig::Rig;

/// `[mirror]`: the paper's Table 1 parameters, millimetres.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MirrorConfig {
    /// Semi-axis across the mirror.
    pub a_mm: f64,
    /// Semi-axis along the optical axis.
    pub b_mm: f64,
    /// Cylinder height above the seam.
    pub h1_mm: f64,
    /// Bowl depth below the seam (≤ w/2).
    pub h2_mm: f64,
    /// Mirror width.
    pub w_mm: f64,
    /// `[mirror.pose]`: the mirror's pose relative to the camera (a real unit; absent = nominal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<PoseConfig>,
}

/// `[mirror.pose]`: `p_nominal = R·p_mirror + decenter_mm`, `R = Rz(rz)·Ry(ry)·Rx(rx)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    /// `[rx, ry, rz]` (degrees, each within ±5).
    #[serde(default)]
    pub rotation_deg: [f64; 3],
    /// `[dx, dy, dz]` (mm, each within ±5).
    #[serde(default)]
    pub decenter_mm: [f64; 3],
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// `[camera]`: pinhole intrinsics (pixels) and the optional lens cone.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Focal length in pixels (along u, and along v unless `fy_px` is given).
    pub focal_px: f64,
    /// Focal length along v (px) for a sensor whose pixels are not square; absent = `focal_px`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fy_px: Option<f64>,
    /// Principal point column.
    pub cx: f64,
    /// Principal point row.
    pub cy: f64,
    /// Sensor width.
    pub width: u32,
    /// Sensor height.
    pub height: u32,
    /// Lens half-angle (degrees); absent = the lens the mirror needs (half-angle α).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lens_half_fov_deg: Option<f64>,
    /// Radial distortion `k1` (`x_d = x_u (1 + k1 r² + k2 r⁴)`, normalized coordinates; 0 = none).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub k1: f64,
    /// Radial distortion `k2`.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub k2: f64,
    /// Tangential distortion `p1`.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub p1: f64,
    /// Tangential distortion `p2`.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub p2: f64,
}

/// The optics part of a config file: `[mirror]` and `[camera]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpticsConfig {
    /// The mirror.
    pub mirror: MirrorConfig,
    /// The camera.
    pub camera: CameraConfig,
}

impl MirrorConfig {
    /// Validates into a [`Mirror`].
    pub fn build(&self) -> Result<Mirror> {
        Mirror::new(self.a_mm, self.b_mm, self.h1_mm, self.h2_mm, self.w_mm)
    }
}

impl CameraConfig {
    /// Validates into a [`Camera`], with its distortion (rejected when it folds the image).
    pub fn build(&self) -> Result<Camera> {
        let cam =
            Camera::new(self.focal_px, self.cx, self.cy, self.width, self.height, self.lens_half_fov_deg)?;
        let cam = match self.fy_px {
            Some(fy) => cam.with_fy(fy)?,
            None => cam,
        };
        let d = Distortion::new(self.k1, self.k2, self.p1, self.p2)?;
        if d.is_none() {
            Ok(cam)
        } else {
            cam.with_distortion(d)
        }
    }
}

impl PoseConfig {
    /// Validates into a [`MirrorPose`].
    pub fn build(&self) -> Result<MirrorPose> {
        MirrorPose::new(self.rotation_deg, self.decenter_mm)
    }
}

impl OpticsConfig {
    /// The paper's Table 1 with its 640×480 camera (λ = 497 px, principal point at the centre).
    pub fn paper_table1() -> Self {
        OpticsConfig {
            mirror: MirrorConfig {
                a_mm: 23.4125,
                b_mm: 28.0950,
                h1_mm: 50.0,
                h2_mm: 30.0,
                w_mm: 60.0,
                pose: None,
            },
            camera: CameraConfig {
                focal_px: 497.0,
                fy_px: None,
                cx: 319.5,
                cy: 239.5,
                width: 640,
                height: 480,
                lens_half_fov_deg: None,
                k1: 0.0,
                k2: 0.0,
                p1: 0.0,
                p2: 0.0,
            },
        }
    }

    /// Validates both tables into a [`Rig`]: the unit's pose and distortion included.
    pub fn build(&self) -> Result<Rig> {
        let rig = Rig::new(self.mirror.build()?, self.camera.build()?);
        Ok(match &self.mirror.pose {
            Some(p) => rig.with_pose(p.build()?),
            None => rig,
        })
    }
}
