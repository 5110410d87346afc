//! The error type of simcore. Only loading and configuration fail; per-step simulation does not.

use std::path::PathBuf;

/// Everything that can go wrong in simcore, each variant naming the file or field at fault.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written. The cause is in the message and not a
    /// `source()`: a chain printed by the binaries (`{:#}`) would name it twice.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        cause: std::io::Error,
    },
    /// A scene file is malformed or unsupported.
    #[error("{path}: {problem}")]
    BadScene {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        problem: String,
    },
    /// A dataset file is malformed.
    #[error("{path}: {problem}")]
    BadDataset {
        /// The file.
        path: PathBuf,
        /// What is wrong with it, naming the episode and field.
        problem: String,
    },
    /// A configuration is invalid; every problem is listed.
    #[error("invalid config {origin}:\n  - {}", problems.join("\n  - "))]
    BadConfig {
        /// Where the config came from (a path or "built-in").
        origin: String,
        /// Each problem, naming its field.
        problems: Vec<String>,
    },
    /// A scene has no navigable area for the agent.
    #[error("scene {scene}: {problem}")]
    Unnavigable {
        /// Scene id.
        scene: String,
        /// Why.
        problem: String,
    },
    /// Anything else while encoding an image (the cause in the message, as for `Io`).
    #[error("{path}: {cause}")]
    Image {
        /// The file.
        path: PathBuf,
        /// The cause.
        cause: image::ImageError,
    },
}

/// Shorthand for simcore results.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            cause: source,
        }
    }
    /// A malformed scene file.
    pub fn bad_scene(path: impl Into<PathBuf>, problem: impl Into<String>) -> Self {
        Error::BadScene {
            path: path.into(),
            problem: problem.into(),
        }
    }
}
