//! Effects a scene may list. Each runs only when listed; an unlisted effect costs nothing.

use crate::error::{Error, Result};

/// One `effects = [...]` entry: `kind` and that kind's parameters (others are errors).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EffectConfig {
    /// `self_occlusion`, `vignetting`, `noise`, `defocus`, `motion_blur`, `exposure`,
    /// `lens_distortion`, `misalignment`, `antialias`, `contact_shadow`.
    pub kind: String,
    /// vignetting: darkening at the image circle's edge, [0, 1]; contact_shadow: darkening of
    /// the ground under a vehicle, [0, 1].
    #[serde(default)]
    pub strength: Option<f64>,
    /// noise: shot-noise gain (variance = gain · signal, in DN), ≥ 0.
    #[serde(default)]
    pub shot: Option<f64>,
    /// noise: read-noise standard deviation (DN), ≥ 0.
    #[serde(default)]
    pub read: Option<f64>,
    /// defocus: blur radius (px), (0, 16].
    #[serde(default)]
    pub radius_px: Option<f64>,
    /// motion_blur: time samples per pixel, [2, 64]; antialias: samples per side, [2, 8].
    #[serde(default)]
    pub samples: Option<u32>,
    /// motion_blur: exposure time (s), (0, 0.1].
    #[serde(default)]
    pub exposure_s: Option<f64>,
    /// exposure: gain (low light < 1), (0, 16].
    #[serde(default)]
    pub gain: Option<f64>,
    /// exposure: gamma, (0, 4].
    #[serde(default)]
    pub gamma: Option<f64>,
    /// lens_distortion: radial coefficients of `x_d = x_u (1 + k1 r² + k2 r⁴)` (normalized coords).
    #[serde(default)]
    pub k1: Option<f64>,
    /// lens_distortion: see `k1`.
    #[serde(default)]
    pub k2: Option<f64>,
    /// misalignment: mirror tilt about its x and z axes (degrees), each within ±5: the same as
    /// `rotation_deg = [a, 0, b]`.
    #[serde(default)]
    pub tilt_deg: Option<[f64; 2]>,
    /// misalignment: the mirror's rotation `[rx, ry, rz]` relative to the camera (degrees, each
    /// within ±5), as `[mirror.pose] rotation_deg` (`R = Rz·Ry·Rx`).
    #[serde(default)]
    pub rotation_deg: Option<[f64; 3]>,
    /// misalignment: mirror decentre (mm), each within ±5.
    #[serde(default)]
    pub decenter_mm: Option<[f64; 3]>,
    /// self_occlusion: camera body radius (mm) around the optical axis, (0, 100].
    #[serde(default)]
    pub body_radius_mm: Option<f64>,
    /// self_occlusion: body colour.
    #[serde(default)]
    pub color: Option<[u8; 3]>,
    /// intrinsics: the rendered camera's focal length along x (px), (0, 100000] (default: the
    /// optics'). With `k1`, `k2`, `p1`, `p2`: the true lens, where the optics file is the guess.
    #[serde(default)]
    pub focal_px: Option<f64>,
    /// intrinsics: the focal length along y (px; default `focal_px`): a sensor whose pixels are
    /// not square.
    #[serde(default)]
    pub fy_px: Option<f64>,
    /// intrinsics: the principal point (px; default the optics').
    #[serde(default)]
    pub cx: Option<f64>,
    /// intrinsics: see `cx`.
    #[serde(default)]
    pub cy: Option<f64>,
    /// intrinsics: tangential distortion (Brown–Conrady, as `[camera] p1`), [-0.1, 0.1].
    #[serde(default)]
    pub p1: Option<f64>,
    /// intrinsics: see `p1`.
    #[serde(default)]
    pub p2: Option<f64>,
    /// field_stop: the image circle's centre (px; default the rendered principal point): a real
    /// lens's field stop is not centred on its optical axis.
    #[serde(default)]
    pub center_px: Option<[f64; 2]>,
    /// field_stop: the width of its soft edge (px), [0, 200] (default 0: sharp).
    #[serde(default)]
    pub edge_px: Option<f64>,
}

/// A validated effect.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Effect {
    /// The camera body, a cylinder of `radius_mm` around the optical axis behind the pinhole,
    /// seen in the mirror (the paper's self-occlusion).
    SelfOcclusion {
        /// Body radius (mm).
        radius_mm: f64,
        /// Body colour.
        color: [u8; 3],
    },
    /// `1 − strength·(r/R)²` falloff from the principal point, R the image circle radius.
    Vignetting {
        /// Darkening at the rim.
        strength: f64,
    },
    /// Shot (signal-dependent) and read noise, seeded.
    Noise {
        /// Shot gain.
        shot: f64,
        /// Read sigma (DN).
        read: f64,
    },
    /// Disc-like defocus blur (two box passes).
    Defocus {
        /// Radius (px).
        radius_px: f64,
    },
    /// Time samples over the exposure, only for pixels whose ray can meet a moving object.
    MotionBlur {
        /// Samples.
        samples: u32,
        /// Exposure (s).
        exposure_s: f64,
    },
    /// Gain and gamma (low light: gain < 1).
    Exposure {
        /// Gain.
        gain: f64,
        /// Gamma.
        gamma: f64,
    },
    /// The rendered camera differs from the optics file's: focal lengths, principal point and
    /// the full distortion (`None` fields: the optics').
    Intrinsics {
        /// Focal length along x (px).
        fx: Option<f64>,
        /// Focal length along y (px; `None`: `fx`'s).
        fy: Option<f64>,
        /// Principal point (px).
        cx: Option<f64>,
        /// Principal point (px).
        cy: Option<f64>,
        /// Distortion `[k1, k2, p1, p2]` (as `[camera]`; `None`: the optics').
        k: [Option<f64>; 4],
    },
    /// The lens's image circle as a field stop: 1 inside `radius_px − edge_px/2` of
    /// `center_px`, 0 beyond `radius_px + edge_px/2`, a smoothstep between (vignetted).
    FieldStop {
        /// Centre (px; `None`: the rendered principal point).
        center_px: Option<[f64; 2]>,
        /// Radius at half transmission (px).
        radius_px: f64,
        /// Width of the soft edge (px).
        edge_px: f64,
    },
    /// Radial lens distortion of the camera.
    LensDistortion {
        /// k1.
        k1: f64,
        /// k2.
        k2: f64,
    },
    /// The mirror rotated and decentred relative to the camera: the optics' own unit type, so a
    /// rendered misalignment and a configured `[mirror.pose]` mean the same.
    Misalignment {
        /// The pose.
        pose: mirrorview_optics::MirrorPose,
    },
    /// Each vehicle darkens the ground under it: `1 − strength` inside its footprint, fading
    /// linearly to none [`SHADOW_FADE_M`] beyond it (ambient occlusion, no sun direction).
    ContactShadow {
        /// Darkening inside the footprint.
        strength: f64,
    },
    /// Supersampling, `samples × samples` per pixel, over every pixel the mirror's image reaches
    /// (those its outline crosses included).
    Antialias {
        /// Samples per side.
        samples: u32,
    },
}

impl Effect {
    /// The stage name in render reports.
    pub fn name(&self) -> &'static str {
        match self {
            Effect::SelfOcclusion { .. } => "self_occlusion",
            Effect::Vignetting { .. } => "vignetting",
            Effect::Noise { .. } => "noise",
            Effect::Defocus { .. } => "defocus",
            Effect::MotionBlur { .. } => "motion_blur",
            Effect::Exposure { .. } => "exposure",
            Effect::LensDistortion { .. } => "lens_distortion",
            Effect::Intrinsics { .. } => "intrinsics",
            Effect::FieldStop { .. } => "field_stop",
            Effect::Misalignment { .. } => "misalignment",
            Effect::Antialias { .. } => "antialias",
            Effect::ContactShadow { .. } => "contact_shadow",
        }
    }
}

/// Every effect kind, for messages.
pub const KINDS: &str =
    "self_occlusion, vignetting, noise, defocus, motion_blur, exposure, lens_distortion, intrinsics, field_stop, misalignment, antialias, contact_shadow";

/// How far a contact shadow reaches beyond a vehicle's footprint (m).
pub const SHADOW_FADE_M: f64 = 0.3;

impl EffectConfig {
    /// Validates entry `i`: its kind, its parameters in range, no parameter of another kind.
    pub fn build(&self, i: usize) -> Result<Effect> {
        let field = |name: &str| format!("effects[{i}].{name}");
        let bad = |name: &str, v: String, allowed: &str| Error::BadField {
            field: field(name),
            value: v,
            allowed: allowed.into(),
        };
        let range =
            |name: &str, v: Option<f64>, default: f64, lo: f64, hi: f64, lo_open: bool| -> Result<f64> {
                let x = v.unwrap_or(default);
                let ok = x.is_finite() && x <= hi && if lo_open { x > lo } else { x >= lo };
                if ok {
                    Ok(x)
                } else {
                    Err(bad(
                        name,
                        format!("{x}"),
                        &format!("in {}{lo}, {hi}]", if lo_open { "(" } else { "[" }),
                    ))
                }
            };
        let allowed: &[&str] = match self.kind.as_str() {
            "self_occlusion" => &["body_radius_mm", "color"],
            "vignetting" => &["strength"],
            "noise" => &["shot", "read"],
            "defocus" => &["radius_px"],
            "motion_blur" => &["samples", "exposure_s"],
            "exposure" => &["gain", "gamma"],
            "lens_distortion" => &["k1", "k2"],
            "intrinsics" => &["focal_px", "fy_px", "cx", "cy", "k1", "k2", "p1", "p2"],
            "field_stop" => &["center_px", "radius_px", "edge_px"],
            "misalignment" => &["tilt_deg", "rotation_deg", "decenter_mm"],
            "antialias" => &["samples"],
            "contact_shadow" => &["strength"],
            other => return Err(bad("kind", format!("{other:?}"), &format!("one of {KINDS}"))),
        };
        let given = [
            ("strength", self.strength.is_some()),
            ("shot", self.shot.is_some()),
            ("read", self.read.is_some()),
            ("radius_px", self.radius_px.is_some()),
            ("samples", self.samples.is_some()),
            ("exposure_s", self.exposure_s.is_some()),
            ("gain", self.gain.is_some()),
            ("gamma", self.gamma.is_some()),
            ("k1", self.k1.is_some()),
            ("k2", self.k2.is_some()),
            ("tilt_deg", self.tilt_deg.is_some()),
            ("rotation_deg", self.rotation_deg.is_some()),
            ("decenter_mm", self.decenter_mm.is_some()),
            ("body_radius_mm", self.body_radius_mm.is_some()),
            ("color", self.color.is_some()),
            ("focal_px", self.focal_px.is_some()),
            ("fy_px", self.fy_px.is_some()),
            ("cx", self.cx.is_some()),
            ("cy", self.cy.is_some()),
            ("p1", self.p1.is_some()),
            ("p2", self.p2.is_some()),
            ("center_px", self.center_px.is_some()),
            ("edge_px", self.edge_px.is_some()),
        ];
        for (name, set) in given {
            if set && !allowed.contains(&name) {
                return Err(bad(
                    name,
                    "(set)".into(),
                    &format!("absent: {} takes {}", self.kind, allowed.join(", ")),
                ));
            }
        }
        let samples = |lo: u32, hi: u32, default: u32| -> Result<u32> {
            let s = self.samples.unwrap_or(default);
            if (lo..=hi).contains(&s) {
                Ok(s)
            } else {
                Err(bad("samples", s.to_string(), &format!("in [{lo}, {hi}]")))
            }
        };
        Ok(match self.kind.as_str() {
            "self_occlusion" => Effect::SelfOcclusion {
                radius_mm: range("body_radius_mm", self.body_radius_mm, 18.0, 0.0, 100.0, true)?,
                color: self.color.unwrap_or([25, 25, 28]),
            },
            "vignetting" => {
                Effect::Vignetting { strength: range("strength", self.strength, 0.4, 0.0, 1.0, false)? }
            }
            "noise" => Effect::Noise {
                shot: range("shot", self.shot, 0.5, 0.0, 100.0, false)?,
                read: range("read", self.read, 2.0, 0.0, 100.0, false)?,
            },
            "defocus" => {
                Effect::Defocus { radius_px: range("radius_px", self.radius_px, 1.5, 0.0, 16.0, true)? }
            }
            "motion_blur" => Effect::MotionBlur {
                samples: samples(2, 64, 8)?,
                exposure_s: range("exposure_s", self.exposure_s, 1.0 / 60.0, 0.0, 0.1, true)?,
            },
            "exposure" => Effect::Exposure {
                gain: range("gain", self.gain, 1.0, 0.0, 16.0, true)?,
                gamma: range("gamma", self.gamma, 1.0, 0.0, 4.0, true)?,
            },
            "lens_distortion" => Effect::LensDistortion {
                k1: range("k1", self.k1, -0.05, -1.0, 1.0, false)?,
                k2: range("k2", self.k2, 0.0, -1.0, 1.0, false)?,
            },
            "intrinsics" => {
                let opt =
                    |name: &str, v: Option<f64>, lo: f64, hi: f64, lo_open: bool| -> Result<Option<f64>> {
                        v.map(|x| range(name, Some(x), x, lo, hi, lo_open)).transpose()
                    };
                Effect::Intrinsics {
                    fx: opt("focal_px", self.focal_px, 0.0, 100_000.0, true)?,
                    fy: opt("fy_px", self.fy_px, 0.0, 100_000.0, true)?,
                    cx: opt("cx", self.cx, -10_000.0, 10_000.0, false)?,
                    cy: opt("cy", self.cy, -10_000.0, 10_000.0, false)?,
                    k: [
                        opt("k1", self.k1, -1.0, 1.0, false)?,
                        opt("k2", self.k2, -1.0, 1.0, false)?,
                        opt("p1", self.p1, -0.1, 0.1, false)?,
                        opt("p2", self.p2, -0.1, 0.1, false)?,
                    ],
                }
            }
            "field_stop" => {
                if let Some(c) = self.center_px {
                    if !c.iter().all(|v| v.is_finite() && v.abs() <= 10_000.0) {
                        return Err(bad("center_px", format!("{c:?}"), "finite, within ±10000 px"));
                    }
                }
                let Some(radius) = self.radius_px else {
                    return Err(bad(
                        "radius_px",
                        "(absent)".into(),
                        "the image circle's radius (px), (0, 10000]",
                    ));
                };
                Effect::FieldStop {
                    center_px: self.center_px,
                    radius_px: range("radius_px", Some(radius), radius, 0.0, 10_000.0, true)?,
                    edge_px: range("edge_px", self.edge_px, 0.0, 0.0, 200.0, false)?,
                }
            }
            "misalignment" => {
                let rotation = match (self.tilt_deg, self.rotation_deg) {
                    (Some(_), Some(_)) => return Err(bad(
                        "tilt_deg",
                        "(set)".into(),
                        "absent when rotation_deg is given (tilt_deg = [a, b] is rotation_deg = [a, 0, b])",
                    )),
                    (Some([a, b]), None) => [a, 0.0, b],
                    (None, Some(r)) => r,
                    (None, None) => [0.5, 0.0, 0.0],
                };
                let d = self.decenter_mm.unwrap_or([0.0, 0.0, 0.0]);
                let pose = mirrorview_optics::MirrorPose::new(rotation, d).map_err(|e| {
                    let field =
                        if e.to_string().contains("decenter") { "decenter_mm" } else { "rotation_deg" };
                    bad(
                        field,
                        format!("{rotation:?} / {d:?}"),
                        "each rotation within ±5 degrees, each decentre within ±5 mm",
                    )
                })?;
                Effect::Misalignment { pose }
            }
            "contact_shadow" => {
                Effect::ContactShadow { strength: range("strength", self.strength, 0.6, 0.0, 1.0, false)? }
            }
            _ => Effect::Antialias { samples: samples(2, 8, 3)? },
        })
    }
}

/// Deterministic per-pixel random numbers: SplitMix64 of (seed, frame, pixel, stream), so the
/// noise is the same bytes for any thread count.
pub fn hash_unit(seed: u64, frame: u64, pixel: u64, stream: u64) -> f64 {
    let mut z = seed
        ^ frame.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ pixel.wrapping_mul(0xD1B5_4A32_D192_ED03)
        ^ stream.wrapping_mul(0x94D0_49BB_1331_11EB);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
}

/// A standard normal sample from two uniforms (Box–Muller).
pub fn gaussian(u1: f64, u2: f64) -> f64 {
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
