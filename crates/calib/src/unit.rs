//! The unit a calibration estimates: its 14 parameters (the [`Param`] enum: names, order, groups), the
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
    f[Param::Aspect as usize] = true;
    f
};

/// One of the unit's parameters; its discriminant is its index in every vector ([`PARAMS`]
/// order), and a `[T; NPARAMS]` is indexed by it directly (`fixed[Param::Aspect]`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Param {
    /// Focal length (px).
    Focal = 0,
    /// Principal point, u (px).
    Cx,
    /// Principal point, v (px).
    Cy,
    /// Radial distortion, r².
    K1,
    /// Radial distortion, r⁴.
    K2,
    /// Tangential distortion.
    P1,
    /// Tangential distortion.
    P2,
    /// The mirror's rotation about its x axis (degrees).
    Rx,
    /// The mirror's rotation about its y axis, the bowl's axis of revolution (degrees).
    Ry,
    /// The mirror's rotation about its z axis, the cylinder's (degrees).
    Rz,
    /// The mirror's decentre along x (mm).
    Dx,
    /// The mirror's decentre along y, the camera's axis (mm).
    Dy,
    /// The mirror's decentre along z, the cylinder's axis (mm).
    Dz,
    /// The pixel aspect `fy_px / focal_px`.
    Aspect,
}

impl Param {
    /// Every parameter, in vector order (`ALL[i].index() == i`).
    pub const ALL: [Param; NPARAMS] = {
        use Param::*;
        [Focal, Cx, Cy, K1, K2, P1, P2, Rx, Ry, Rz, Dx, Dy, Dz, Aspect]
    };
    /// The lens: focal length, principal point and pixel aspect.
    pub const INTRINSICS: [Param; 4] = [Param::Focal, Param::Cx, Param::Cy, Param::Aspect];
    /// The lens distortion.
    pub const DISTORTION: [Param; 4] = [Param::K1, Param::K2, Param::P1, Param::P2];
    /// The mirror's rotation.
    pub const ROTATION: [Param; 3] = [Param::Rx, Param::Ry, Param::Rz];
    /// The mirror's decentre.
    pub const DECENTER: [Param; 3] = [Param::Dx, Param::Dy, Param::Dz];
    /// The mirror's pose: its rotation, then its decentre.
    pub const POSE: [Param; 6] = [Param::Rx, Param::Ry, Param::Rz, Param::Dx, Param::Dy, Param::Dz];

    /// Its index in every vector of the unit's parameters.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Its name in [`PARAMS`] (as `--fix`, the JSON and the reports spell it).
    pub const fn name(self) -> &'static str {
        PARAMS[self as usize]
    }

    /// Its unit as the reports print it: px, ° (the rotation), mm (the decentre), nothing for
    /// the distortion's coefficients, "(fy/fx)" for the aspect.
    pub const fn unit(self) -> &'static str {
        use Param::*;
        match self {
            Focal | Cx | Cy => "px",
            K1 | K2 | P1 | P2 => "",
            Rx | Ry | Rz => "°",
            Dx | Dy | Dz => "mm",
            Aspect => "(fy/fx)",
        }
    }

    /// The parameter called `name` in [`PARAMS`].
    pub fn from_name(name: &str) -> Option<Param> {
        Param::ALL.into_iter().find(|p| p.name() == name)
    }

    /// The parameters `fixed` does not hold, in vector order.
    pub fn free(fixed: &[bool; NPARAMS]) -> Vec<Param> {
        Param::ALL.into_iter().filter(|&p| !fixed[p]).collect()
    }
}

impl std::fmt::Display for Param {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl<T> std::ops::Index<Param> for [T; NPARAMS] {
    type Output = T;
    fn index(&self, p: Param) -> &T {
        &self[p as usize]
    }
}

impl<T> std::ops::IndexMut<Param> for [T; NPARAMS] {
    fn index_mut(&mut self, p: Param) -> &mut T {
        &mut self[p as usize]
    }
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
        Param::ALL.map(|p| match p {
            Param::Focal => self.focal_px,
            Param::Cx => self.cx,
            Param::Cy => self.cy,
            Param::K1 => self.k1,
            Param::K2 => self.k2,
            Param::P1 => self.p1,
            Param::P2 => self.p2,
            Param::Rx => r[0],
            Param::Ry => r[1],
            Param::Rz => r[2],
            Param::Dx => d[0],
            Param::Dy => d[1],
            Param::Dz => d[2],
            Param::Aspect => self.aspect,
        })
    }

    /// From a vector in [`PARAMS`] order.
    pub fn from_vec(v: &[f64; NPARAMS]) -> Unit {
        use Param::*;
        Unit {
            focal_px: v[Focal],
            cx: v[Cx],
            cy: v[Cy],
            k1: v[K1],
            k2: v[K2],
            p1: v[P1],
            p2: v[P2],
            rotation_deg: [v[Rx], v[Ry], v[Rz]],
            decenter_mm: [v[Dx], v[Dy], v[Dz]],
            aspect: v[Aspect],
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
    let bad: Vec<&str> =
        Param::free(fixed).into_iter().filter(|&p| !sd[p].is_finite()).map(Param::name).collect();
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
            "rotation" | "rotation_deg" => &Param::ROTATION,
            "decenter" | "decenter_mm" => &Param::DECENTER,
            "distortion" => &Param::DISTORTION,
            "tangential" => &[Param::P1, Param::P2],
            "intrinsics" => &Param::INTRINSICS,
            other => match Param::from_name(other) {
                Some(p) => {
                    one = [p];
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
        for &p in idx {
            fixed[p] = true;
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
        // The enum's order is the vectors' order, and its names PARAMS'.
        for (i, p) in Param::ALL.into_iter().enumerate() {
            assert_eq!((p.index(), p.name(), Param::from_name(PARAMS[i])), (i, PARAMS[i], Some(p)));
        }
        assert_eq!(Param::from_name("k3"), None);
        assert_eq!(
            [Param::Focal, Param::Cx, Param::K2, Param::Ry, Param::Dz, Param::Aspect].map(Param::name),
            ["focal_px", "cx", "k2", "ry", "dz", "aspect"]
        );
        let v: [usize; NPARAMS] = std::array::from_fn(|i| 100 + i);
        assert_eq!((v[Param::Focal], v[Param::Rx], v[Param::Aspect]), (100, 107, 113));
        // Held by default: the aspect alone; "aspect" frees it (as --free does).
        let mut h = DEFAULT_FIXED;
        let mut freed = [false; NPARAMS];
        parse_fixed("aspect", &mut freed).unwrap();
        h.iter_mut().zip(freed).for_each(|(h, f)| *h &= !f);
        assert!(!h.contains(&true));
        assert_eq!(Param::ALL.into_iter().filter(|&p| DEFAULT_FIXED[p]).collect::<Vec<_>>(), [Param::Aspect]);
    }
}
