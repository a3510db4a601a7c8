//! The monitor's errors: a config value out of its range, named with the field.

/// Everything the monitor can refuse.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A config value outside its allowed range.
    #[error("monitor: {field} = {value} must be {allowed}")]
    BadField {
        /// The key, e.g. `monitor.zones.lateral_m`.
        field: String,
        /// The value as given.
        value: String,
        /// What is allowed.
        allowed: String,
    },
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

pub(crate) fn bad(
    field: impl Into<String>,
    value: impl std::fmt::Debug,
    allowed: impl Into<String>,
) -> Error {
    Error::BadField { field: field.into(), value: format!("{value:?}"), allowed: allowed.into() }
}
