//! Calibration errors: every one names what was wrong and what would do.

/// What went wrong.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The `--target` specification.
    #[error("target {spec:?}: {why}")]
    BadTarget {
        /// The specification as given.
        spec: String,
        /// What is wrong and what is allowed.
        why: String,
    },
    /// No board in an image (the calibration goes on without it).
    #[error("no board found: {why}")]
    NoBoard {
        /// Why.
        why: String,
    },
    /// Fewer usable images than the free parameters need.
    #[error(
        "too few views: {have} image(s) with a board, {need} needed for the {params} free parameters ({why})"
    )]
    TooFewViews {
        /// Images with a board.
        have: usize,
        /// Images needed.
        need: usize,
        /// Free parameters.
        params: usize,
        /// Why that many.
        why: String,
    },
    /// Views that cannot determine what is free, whatever their number (boards all parallel).
    #[error("degenerate views: {why}")]
    Degenerate {
        /// What is missing and what to add.
        why: String,
    },
    /// A `--fix` name that is not a parameter.
    #[error("--fix {name:?}: not a parameter (allowed: {allowed})")]
    BadParam {
        /// The name given.
        name: String,
        /// The parameter names.
        allowed: String,
    },
    /// The adjustment did not converge.
    #[error("the adjustment diverged: {why} (last RMS {last_rms_px:.3} px)")]
    Diverged {
        /// What happened.
        why: String,
        /// The RMS reprojection error when it stopped.
        last_rms_px: f64,
    },
    /// An observation whose corners and board indices do not match.
    #[error("{name}: {why}")]
    BadObservation {
        /// The image.
        name: String,
        /// What is wrong.
        why: String,
    },
    /// Too little of the mirror's outline seen for a self-calibration.
    #[error("the mirror's outline: {rays} rays measured, {need} needed (is the mirror's edge in the image, against a darker outside?)")]
    NoOutline {
        /// Rays measured.
        rays: usize,
        /// Rays needed.
        need: usize,
    },
    /// The adjustment stopped where no step lowered the error while the gradient was not small:
    /// its estimate is not a minimum and its uncertainties mean nothing.
    #[error(
        "the adjustment did not converge after {iterations} iterations (RMS {rms_px:.4} px): the estimate may be \
         poor; add views (more orientations, nearer boards) or --fix one of each correlated pair{correlated}"
    )]
    NotConverged {
        /// LM iterations.
        iterations: usize,
        /// RMS reprojection error where it stopped.
        rms_px: f64,
        /// The correlated pairs, as text (empty: none).
        correlated: String,
    },
    /// The normal matrix is singular (or a σ is not finite): some combination of the free
    /// parameters is not determined by the data.
    #[error(
        "the uncertainties cannot be computed: {why}; the data do not determine every free parameter \
         (add views or --fix one of: {params})"
    )]
    Undetermined {
        /// What is singular or not finite.
        why: String,
        /// The free parameters concerned.
        params: String,
    },
    /// The initial guess is not a valid unit.
    #[error("the initial guess: {0}")]
    Model(#[from] mirrorview_optics::Error),
}

/// Result with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
