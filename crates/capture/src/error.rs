//! The crate's error type.

/// Why a source cannot be opened or cannot deliver.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A source description that does not parse or names impossible values.
    #[error("source {spec:?}: {why}")]
    BadSpec {
        /// The description as given (e.g. `still:cam.png@30`).
        spec: String,
        /// What is wrong and what is allowed.
        why: String,
    },
    /// An image that cannot be read or decoded.
    #[error("{path}: {why}")]
    Image {
        /// The file.
        path: String,
        /// The decoder's or the file system's message.
        why: String,
    },
    /// Frames of a sequence whose sizes differ from the first.
    #[error("{path}: {width}x{height}, but the sequence's first frame is {want_w}x{want_h}")]
    SizeMismatch {
        /// The odd file.
        path: String,
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
        /// The first frame's width.
        want_w: u32,
        /// The first frame's height.
        want_h: u32,
    },
    /// The simulated scene could not be loaded.
    #[error(transparent)]
    Sim(#[from] mirrorview_sim::Error),
}

/// Shorthand for results of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
