//! The crate's error type: invalid scenes.

/// Invalid scene files and parameters. Every variant names the scene field.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A scene parameter out of its range.
    #[error("scene: {field} = {value}: must be {allowed}")]
    BadField {
        /// The field, e.g. `boxes[2].size_m`.
        field: String,
        /// The rejected value, as written.
        value: String,
        /// The allowed range in words.
        allowed: String,
    },
    /// The scene file or the optics file it names could not be read or parsed.
    #[error("scene: {what}")]
    Load {
        /// What failed, with the path and the parser's message (which names unknown keys).
        what: String,
    },
    /// Invalid optics, mount or views in the referenced config.
    #[error(transparent)]
    Restore(#[from] mirrorview_restore::Error),
}

/// Shorthand for results of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
