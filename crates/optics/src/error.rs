//! The crate's error type: invalid mirror or camera parameters.

/// Invalid mirror or camera parameters. Every variant names the config field (as written in the
/// TOML file), the offending value and the allowed range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A parameter outside its allowed range (non-finite values included).
    #[error("{field} = {value}: must be {allowed}")]
    OutOfRange {
        /// Config key, e.g. `mirror.a_mm`.
        field: &'static str,
        /// The rejected value.
        value: f64,
        /// The allowed range in words, e.g. `finite and > 0`.
        allowed: String,
    },
    /// The mirror is so wide that its rim lies (numerically) on the hyperbola's asymptote: the camera
    /// ray to the rim no longer meets the mirror in `f64`.
    #[error(
        "mirror.w_mm = {w_mm}: the rim is not reachable before the asymptote \
         (w/(2a) = {ratio:e}; it must be ≤ {max_ratio:e} for this design)"
    )]
    RimBeyondAsymptote {
        /// The rejected width (mm).
        w_mm: f64,
        /// `w / (2a)`.
        ratio: f64,
        /// The largest `w / (2a)` that keeps the rim's ray off the asymptote.
        max_ratio: f64,
    },
    /// The lens distortion folds the image over the sensor: two directions would reach one pixel.
    #[error(
        "camera.k1 = {k1}, k2 = {k2}, p1 = {p1}, p2 = {p2}: the distortion folds the image over the \
         sensor (its Jacobian turns at normalized ({x:.4}, {y:.4}), r = {r:.4}); a real lens does not: \
         check the coefficients' signs and scale", x = at[0], y = at[1], r = at[0].hypot(at[1])
    )]
    DistortionFolds {
        /// Radial coefficient k1.
        k1: f64,
        /// Radial coefficient k2.
        k2: f64,
        /// Tangential coefficient p1.
        p1: f64,
        /// Tangential coefficient p2.
        p2: f64,
        /// Where the fold starts (undistorted normalized coordinates).
        at: [f64; 2],
    },
}

/// Shorthand for results of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
