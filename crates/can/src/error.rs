//! The crate's error type.

/// Why a log, a DBC, a mapping or a bus cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A frame that cannot exist (too long, ID out of range).
    #[error("CAN frame: {0}")]
    Frame(String),
    /// A candump log line that does not parse.
    #[error("candump log line {line}: {why}")]
    Log {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        why: String,
    },
    /// A DBC file that does not parse or has impossible signals.
    #[error("DBC {file}: {why}")]
    Dbc {
        /// The file.
        file: String,
        /// What is wrong.
        why: String,
    },
    /// A `[can]` config value out of range or naming what the DBC lacks.
    #[error("can.{field}: {why}")]
    Config {
        /// The key (`signals.turn_left.signal`).
        field: String,
        /// What is wrong and what is allowed.
        why: String,
    },
    /// Reading a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
}

/// Shorthand for results of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
