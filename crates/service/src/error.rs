//! The crate's error type.

/// Why the service cannot start or a request fails.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A config value out of range (names the key).
    #[error("config: {field} = {value}: must be {allowed}")]
    Config {
        /// The key path, e.g. `service.jpeg_quality`, `units[0].source`.
        field: String,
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
    /// A unit's optics, mount or views: the restore error under the unit's key path (empty for
    /// the top-level unit), `units[1].views[2].hfov_deg = ...`.
    #[error("config: {at}{source}")]
    Unit {
        /// `units[K].`, or empty for the top level.
        at: String,
        /// What is wrong, naming the key under the unit.
        #[source]
        source: Box<mirrorview_restore::Error>,
    },
    /// A unit's frame source that does not parse.
    #[error("config: {key}: {source}")]
    Source {
        /// `service.source` or `units[K].source`.
        key: String,
        /// Why.
        #[source]
        source: Box<mirrorview_capture::Error>,
    },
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
    /// An I/O operation failed: reading the config, the listener's address, starting a thread.
    #[error("{what}: {source}")]
    Io {
        /// What was being done ("reading deploy/serve.toml").
        what: String,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The config file is not valid TOML for a service config.
    #[error("parsing {path}: {source}")]
    ConfigSyntax {
        /// The file.
        path: String,
        /// Where and why.
        #[source]
        source: toml::de::Error,
    },
    /// `set_can` on a service whose config has no `[can]`.
    #[error("no [can] configured")]
    NoCan,
    /// `serve` called a second time: the sources went to the first.
    #[error("service already served")]
    AlreadyServed,
    /// The TLS certificate or key was refused by the transport.
    #[error("TLS: {0}")]
    Tls(#[source] tonic::transport::Error),
    /// Building the reflection service.
    #[error("reflection: {0}")]
    Reflection(#[source] tonic_reflection::server::Error),
    /// Waiting for the capture threads to end.
    #[error("joining the capture threads: {0}")]
    Join(#[source] tokio::task::JoinError),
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

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use std::error::Error as _;

    use super::Error;
    use crate::ServiceConfig;

    /// I/O and parse failures keep their cause (`source()`), not only its text.
    #[test]
    fn causes_are_kept_as_sources() {
        let dir = std::env::temp_dir().join(format!("mirrorview-error-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let missing = dir.join("no-such.toml");
        let e = ServiceConfig::load(&missing).unwrap_err();
        assert!(matches!(e, Error::Io { .. }), "{e:?}");
        let io = e.source().and_then(|s| s.downcast_ref::<std::io::Error>()).unwrap();
        assert_eq!(io.kind(), std::io::ErrorKind::NotFound);
        assert!(e.to_string().starts_with(&format!("reading {}: ", missing.display())), "{e}");
        let bad = dir.join("bad.toml");
        std::fs::write(&bad, "[service\nsource = 1").unwrap();
        let e = ServiceConfig::load(&bad).unwrap_err();
        assert!(matches!(e, Error::ConfigSyntax { .. }), "{e:?}");
        assert!(e.source().and_then(|s| s.downcast_ref::<toml::de::Error>()).is_some());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
