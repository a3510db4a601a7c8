//! The crate's error type.

/// Why the service cannot start or a request fails.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A config value out of range (names the key).
    #[error("config: {field} = {value}: must be {allowed}")]
    Config {
        /// The key, e.g. `service.jpeg_quality`.
        field: &'static str,
        /// The rejected value.
        value: String,
        /// The allowed range.
        allowed: String,
    },
    /// No such view.
    #[error("no view named {name:?} (configured: {known}; or \"auto\")")]
    UnknownView {
        /// The requested name.
        name: String,
        /// The configured names.
        known: String,
    },
    /// A request argument out of range.
    #[error("{field} = {value}: must be {allowed}")]
    BadArgument {
        /// The request field.
        field: &'static str,
        /// The rejected value.
        value: String,
        /// The allowed range.
        allowed: String,
    },
    /// Restore (views, maps, images).
    #[error(transparent)]
    Restore(#[from] mirrorview_restore::Error),
    /// Capture sources.
    #[error(transparent)]
    Capture(#[from] mirrorview_capture::Error),
    /// CAN: the bus source, the DBC or the `[can]` mapping.
    #[error(transparent)]
    Can(#[from] mirrorview_can::Error),
    /// The gRPC transport.
    #[error("transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// A capture thread panicked: the service stopped (so a supervisor such as systemd restarts
    /// it) instead of serving a camera that no longer captures.
    #[error("the capture thread of unit {unit:?} panicked: {message}")]
    CapturePanicked {
        /// The unit.
        unit: String,
        /// The panic's message.
        message: String,
    },
    /// Reading the config file.
    #[error("{0}")]
    Io(String),
}

impl From<Error> for tonic::Status {
    fn from(e: Error) -> Self {
        match e {
            Error::UnknownView { .. } => tonic::Status::not_found(e.to_string()),
            Error::BadArgument { .. } | Error::Config { .. } => {
                tonic::Status::invalid_argument(e.to_string())
            }
            _ => tonic::Status::internal(e.to_string()),
        }
    }
}

/// Shorthand for results of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
