//! The unit a calibration estimates: its 14 parameters (names, order, indices by name), the
//! [`Unit`] itself — to and from a [`Rig`], a vector and the config's sections — and `--fix`'s
//! names.

use mirrorview_optics::{Camera, CameraConfig, Distortion, MirrorConfig, MirrorPose, PoseConfig, Rig};

use crate::error::{Error, Result};

/// The number of the unit's parameters.
pub const NPARAMS: usize = 14;

/// The unit's parameters, in this order in every vector: `focal_px, cx, cy, k1, k2, p1, p2,
/// rx, ry, rz` (mirror rotation, degrees), `dx, dy, dz` (mirror decentre, mm), `aspect`
/// (`fy_px / focal_px`: 1 for square pixels, held unless freed — [`DEFAULT_FIXED`]).
pub const PARAMS: [&str; NPARAMS] =
    ["focal_px", "cx", "cy", "k1", "k2", "p1", "p2", "rx", "ry", "rz", "dx", "dy", "dz", "aspect"];

/// What a calibration holds unless told otherwise: the pixel aspect (real sensors' pixels are
/// square to a fraction of a percent, and a free aspect costs the focal length precision: free
/// it — `--free aspect` — for a sensor known to have non-square pixels or to measure them).
pub const DEFAULT_FIXED: [bool; NPARAMS] = {
    let mut f = [false; NPARAMS];
    f[param::ASPECT] = true;
    f
};

/// A parameter's index in [`PARAMS`].
pub type Param = usize;
/// Each parameter's index, by name (the order of [`PARAMS`]).
pub mod param {
    use super::Param;
    /// Focal length (px).
    pub const FOCAL: Param = 0;
    /// Principal point, u (px).
    pub const CX: Param = 1;
    /// Principal point, v (px).
    pub const CY: Param = 2;
    /// Radial distortion, r².
    pub const K1: Param = 3;
    /// Radial distortion, r⁴.
    pub const K2: Param = 4;
    /// Tangential distortion.
    pub const P1: Param = 5;
    /// Tangential distortion.
    pub const P2: Param = 6;
    /// The mirror's rotation about its x axis (degrees).
    pub const RX: Param = 7;
    /// The mirror's rotation about its y axis, the bowl's axis of revolution (degrees).
    pub const RY: Param = 8;
    /// The mirror's rotation about its z axis, the cylinder's (degrees).
    pub const RZ: Param = 9;
    /// The mirror's decentre along x (mm).
    pub const DX: Param = 10;
    /// The mirror's decentre along y, the camera's axis (mm).
    pub const DY: Param = 11;
    /// The mirror's decentre along z, the cylinder's axis (mm).
    pub const DZ: Param = 12;
    /// The pixel aspect `fy_px / focal_px`.
    pub const ASPECT: Param = 13;
    /// The lens: focal length, principal point and pixel aspect.
    pub const INTRINSICS: [Param; 4] = [FOCAL, CX, CY, ASPECT];
    /// The lens distortion.
    pub const DISTORTION: [Param; 4] = [K1, K2, P1, P2];
    /// The mirror's rotation.
    pub const ROTATION: [Param; 3] = [RX, RY, RZ];
    /// The mirror's decentre.
    pub const DECENTER: [Param; 3] = [DX, DY, DZ];
}

/// The parameters a calibration estimates (see [`PARAMS`] for the vector order).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Unit {
    /// Focal length (px).
    pub focal_px: f64,
    /// Principal point (px).
    pub cx: f64,
    /// Principal point (px).
    pub cy: f64,
    /// Radial distortion.
    pub k1: f64,
    /// Radial distortion.
    pub k2: f64,
    /// Tangential distortion.
    pub p1: f64,
    /// Tangential distortion.
    pub p2: f64,
    /// Mirror rotation `[rx, ry, rz]` (degrees).
    pub rotation_deg: [f64; 3],
    /// Mirror decentre `[dx, dy, dz]` (mm).
    pub decenter_mm: [f64; 3],
    /// Pixel aspect `fy_px / focal_px` (1: square pixels).
    pub aspect: f64,
}

impl Unit {
    /// The unit `rig` models.
    pub fn of_rig(rig: &Rig) -> Unit {
        let (c, d, p) = (rig.camera(), rig.camera().distortion(), rig.pose());
        let r = p.rotation_rad();
        let t = p.decenter_mm();
        Unit {
            focal_px: c.focal_px(),
            cx: c.cx(),
            cy: c.cy(),
            k1: d.k1,
            k2: d.k2,
            p1: d.p1,
            p2: d.p2,
            rotation_deg: r.map(f64::to_degrees),
            decenter_mm: [t.x, t.y, t.z],
            aspect: c.aspect(),
        }
    }

    /// As a vector in [`PARAMS`] order.
    pub fn to_vec(&self) -> [f64; NPARAMS] {
        let (r, d) = (self.rotation_deg, self.decenter_mm);
        [
            self.focal_px,
            self.cx,
            self.cy,
            self.k1,
            self.k2,
            self.p1,
            self.p2,
            r[0],
            r[1],
            r[2],
            d[0],
            d[1],
            d[2],
            self.aspect,
        ]
    }

    /// From a vector in [`PARAMS`] order.
    pub fn from_vec(v: &[f64; NPARAMS]) -> Unit {
        Unit {
            focal_px: v[0],
            cx: v[1],
            cy: v[2],
            k1: v[3],
            k2: v[4],
            p1: v[5],
            p2: v[6],
            rotation_deg: [v[7], v[8], v[9]],
            decenter_mm: [v[10], v[11], v[12]],
            aspect: v[13],
        }
    }

    /// Writes this unit into the config tables it comes from: `[camera]`'s intrinsics and
    /// distortion (`fy_px` only for non-square pixels), `[mirror.pose]`.
    pub fn set_in(&self, mirror: &mut MirrorConfig, camera: &mut CameraConfig) {
        (camera.focal_px, camera.cx, camera.cy) = (self.focal_px, self.cx, self.cy);
        camera.fy_px = (self.aspect != 1.0).then(|| self.fy_px());
        (camera.k1, camera.k2, camera.p1, camera.p2) = (self.k1, self.k2, self.p1, self.p2);
        mirror.pose = Some(PoseConfig { rotation_deg: self.rotation_deg, decenter_mm: self.decenter_mm });
    }

    /// The focal length along v (px): `aspect · focal_px`.
    pub fn fy_px(&self) -> f64 {
        self.aspect * self.focal_px
    }

    /// The rig of this unit: `base`'s mirror, sensor size and lens cone with these parameters
    /// (validated: a pose beyond ±5°/±5 mm, an aspect outside `Camera::ASPECT_RANGE` or a folding
    /// lens is an error).
    pub fn rig(&self, base: &Rig) -> Result<Rig> {
        let c = base.camera();
        let cam = Camera::new(
            self.focal_px,
            self.cx,
            self.cy,
            c.width(),
            c.height(),
            c.lens_half_fov().map(f64::to_degrees),
        )?;
        let cam = if self.aspect == 1.0 { cam } else { cam.with_fy(self.fy_px())? };
        let d = Distortion::new(self.k1, self.k2, self.p1, self.p2)?;
        let cam = if d.is_none() { cam } else { cam.with_distortion(d)? };
        let pose = MirrorPose::new(self.rotation_deg, self.decenter_mm)?;
        Ok(Rig::new(*base.mirror(), cam).with_pose(pose))
    }
}

/// `Err(Undetermined)` naming each free parameter (not `fixed`) whose σ in `stddev` is not
/// finite — the half of a result's `check` that does not depend on how it was solved; `matrix`
/// says whose normal matrix is singular.
pub(crate) fn undetermined(fixed: &[bool; NPARAMS], stddev: &Unit, matrix: &str) -> Result<()> {
    let sd = stddev.to_vec();
    let bad: Vec<&str> = PARAMS
        .iter()
        .enumerate()
        .filter(|&(p, _)| !fixed[p] && !sd[p].is_finite())
        .map(|(_, n)| *n)
        .collect();
    if bad.is_empty() {
        return Ok(());
    }
    Err(Error::Undetermined {
        why: format!("σ of {} is not finite ({matrix} is singular)", bad.join(", ")),
        params: bad.join(", "),
    })
}

/// Parses `--fix` names (comma-separated [`PARAMS`], or `rotation`, `decenter`, `distortion`,
/// `tangential`, `intrinsics`) into flags.
pub fn parse_fixed(list: &str, fixed: &mut [bool; NPARAMS]) -> Result<()> {
    for name in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let one;
        let idx: &[Param] = match name {
            "rotation" | "rotation_deg" => &param::ROTATION,
            "decenter" | "decenter_mm" => &param::DECENTER,
            "distortion" => &param::DISTORTION,
            "tangential" => &[param::P1, param::P2],
            "intrinsics" => &param::INTRINSICS,
            other => match PARAMS.iter().position(|p| *p == other) {
                Some(i) => {
                    one = [i];
                    &one
                }
                None => {
                    return Err(Error::BadParam {
                        name: other.to_owned(),
                        allowed: format!(
                            "{}, rotation, decenter, distortion, tangential, intrinsics",
                            PARAMS.join(", ")
                        ),
                    })
                }
            },
        };
        for &i in idx {
            fixed[i] = true;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The aspect reaches the rig and the config: `fy_px = aspect · focal_px`, written only for
    /// non-square pixels, and read back as the same unit.
    #[test]
    fn the_aspect_is_fy_over_fx_in_the_rig_and_the_config() {
        let base = Rig::paper_table1();
        let mut u = Unit::of_rig(&base);
        assert_eq!(u.aspect, 1.0);
        let mut cfg = mirrorview_optics::OpticsConfig::paper_table1();
        u.set_in(&mut cfg.mirror, &mut cfg.camera);
        assert_eq!(cfg.camera.fy_px, None);
        u.aspect = 1.002;
        let rig = u.rig(&base).unwrap();
        assert_eq!(rig.camera().fy_px(), 1.002 * 497.0);
        u.set_in(&mut cfg.mirror, &mut cfg.camera);
        assert_eq!(cfg.camera.fy_px, Some(1.002 * 497.0));
        let back = Unit::of_rig(&Rig::new(cfg.mirror.build().unwrap(), cfg.camera.build().unwrap()));
        assert!((back.aspect - 1.002).abs() < 1e-15, "{}", back.aspect);
        u.aspect = 3.0;
        assert!(u.rig(&base).unwrap_err().to_string().contains("camera.fy_px"));
    }

    #[test]
    fn fix_names_are_checked() {
        let mut f = [false; NPARAMS];
        parse_fixed("k2,rotation", &mut f).unwrap();
        assert!(f[4] && f[7] && f[8] && f[9] && !f[3]);
        let e = parse_fixed("k3", &mut f).unwrap_err().to_string();
        assert!(e.contains("k3") && e.contains("focal_px"), "{e}");
        // Every name is its own index, and each group its members.
        for (i, name) in PARAMS.iter().enumerate() {
            let mut g = [false; NPARAMS];
            parse_fixed(name, &mut g).unwrap();
            assert_eq!(g.iter().filter(|x| **x).count(), 1);
            assert!(g[i], "{name}");
        }
        let mut g = [false; NPARAMS];
        parse_fixed("intrinsics,decenter", &mut g).unwrap();
        let set: Vec<usize> = (0..NPARAMS).filter(|&i| g[i]).collect();
        assert_eq!(set, [0, 1, 2, 10, 11, 12, 13]);
        assert_eq!(
            [param::FOCAL, param::CX, param::K2, param::RY, param::DZ, param::ASPECT].map(|p| PARAMS[p]),
            ["focal_px", "cx", "k2", "ry", "dz", "aspect"]
        );
        // Held by default: the aspect alone; "aspect" frees it (as --free does).
        let mut h = DEFAULT_FIXED;
        let mut freed = [false; NPARAMS];
        parse_fixed("aspect", &mut freed).unwrap();
        h.iter_mut().zip(freed).for_each(|(h, f)| *h &= !f);
        assert!(!h.contains(&true));
        assert_eq!((0..NPARAMS).filter(|&i| DEFAULT_FIXED[i]).collect::<Vec<_>>(), [param::ASPECT]);
    }
}
