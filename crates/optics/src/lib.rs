//! Exact imaging model of the combined hyperbolic mirror: a hyperbolic-cylinder upper section and
//! a half hyperboloid-of-revolution "bowl" below, sharing one focus, seen by a pinhole camera at the
//! other focus (Wide Field-of-View Imaging Using a Combined Hyperbolic Mirror, Table 1: 213.8° ×
//! 126.9°). Backward (pixel → world ray) and forward (world direction or point → pixel) models,
//! design figures, and the validated parameter types. Pure `f64`, allocation-free per ray.
//!
//! # Conventions
//! - **Mirror frame**: x across the mirror, y the camera's optical axis from the camera to the
//!   mirror, z up; millimetres. Mirror = upper branch of `x²/a² − y²/b² = −1`; `c = sqrt(a² + b²)`,
//!   focus `F = (0, c, 0)`, pinhole `F' = (0, −c, 0)`.
//! - **Sections**: cylinder for `z ≥ 0` (`|x| ≤ w/2`, `z ≤ h1`), bowl for `z < 0`
//!   (`sqrt(x² + z²) ≤ w/2`, `−z ≤ h2`). The seam `z = 0` belongs to the cylinder; both sections
//!   give the same point there, so the image is continuous across it.
//! - **Directions**: `lon = atan2(x, −y)` (0 looks back toward the camera, +90° is +x),
//!   `lat = atan2(z, hypot(x, y))`. Radians in code, degrees only in config and CLI (`_deg`).
//! - **Pixels**: u right (+x), v down (−z), pixel centres at integer coordinates; the sensor covers
//!   `[−0.5, width − 0.5] × [−0.5, height − 0.5]`.
//! - **Invalid**: a ray that misses the mirror, leaves a section's bounds, falls outside the lens
//!   cone or off the sensor is `None` — never NaN.
//! - **A real unit**: lens distortion on the camera ray (`x_d = x_u (1 + k1 r² + k2 r⁴)` + the
//!   tangential terms, normalized coordinates, [`Distortion`]) and the mirror's pose relative to
//!   the camera (`p_nominal = R·p_mirror + d`, `R = Rz·Ry·Rx`, [`MirrorPose`]). World directions
//!   and points are in the nominal, camera-attached frame. Zero pose and no distortion is the
//!   nominal design exactly (the closed forms); otherwise backward tracing takes the generic
//!   ray–quadric path and the forward model is solved by Newton's method ([`Rig::solve_target`]).
//! - **Stable forms**: the paper's `cot ψ` form (eq. 3) is infinite on the centre column and 0/0
//!   along an asymptote; this crate uses direction vectors and product forms instead (docs/DESIGN.md §3).

mod camera;
mod compensated;
mod config;
mod design;
mod distortion;
mod error;
mod mirror;
mod pose;
mod rig;
mod rot3;
mod vec3;

pub use camera::{Camera, MAX_SENSOR_PX};
pub use config::{CameraConfig, MirrorConfig, OpticsConfig, PoseConfig};
pub use design::{DesignFigures, Footprint, UnitFigures};
pub use distortion::Distortion;
pub use error::{Error, Result};
pub use mirror::{Mirror, Section, MAX_LENGTH_MM, MIN_RIM_MARGIN};
pub use pose::{MirrorPose, MAX_DECENTER_MM, MAX_ROTATION_DEG};
pub use rig::{
    dir_from_lon_lat, lon_lat, BackwardTrace, ForwardTrace, Rig, Solved, Target, Warm, FORWARD_TOL_PX,
    PRECISE_TOL_PX,
};
pub use rot3::Rot3;
pub use vec3::Vec3;
