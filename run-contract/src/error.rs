//! The run contract's error type.

/// Everything that can go wrong reading a run's configuration.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A config file, section or value failed to load or validate (the message names the file
    /// and every field at fault).
    #[error("invalid config: {0}")]
    InvalidConfig(String),
}

/// `Result` with the contract's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
