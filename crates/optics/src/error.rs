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
}

/// Shorthand for results of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
