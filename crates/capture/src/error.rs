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
    /// No camera to capture from: not present (yet), or present but unusable as configured.
    /// The source waited `retry_ms` before returning and retries on the next call.
    #[error("no camera: {device}: {why} (waited {retry_ms} ms; retrying)")]
    NoCamera {
        /// The source (`v4l2:/dev/video0`).
        device: String,
        /// Why.
        why: String,
        /// The wait before the next attempt.
        retry_ms: u64,
    },
    /// The camera went away mid-stream (unplugged, driver unbound); the next call reconnects.
    #[error("no signal: {device} lost: {why}")]
    Lost {
        /// The source.
        device: String,
        /// The driver's error.
        why: String,
    },
    /// No frame arrived for `ms` milliseconds.
    #[error("stalled: {device}: no frame for {ms} ms")]
    Stalled {
        /// The source.
        device: String,
        /// How long since the last frame.
        ms: u64,
    },
    /// One frame was unusable (flagged corrupt by the driver, short, or not decodable) and was
    /// skipped; the stream continues.
    #[error("bad frame from {device}: {why}")]
    BadFrame {
        /// The source.
        device: String,
        /// What was wrong.
        why: String,
    },
    /// The simulated scene could not be loaded.
    #[error(transparent)]
    #[cfg(feature = "sim")]
    Sim(#[from] mirrorview_sim::Error),
}

/// Shorthand for results of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
