//! The learner crate's error type.

/// Everything that can go wrong in the learner library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A [`crate::policy::PolicyConfig`] failed validation.
    #[error("invalid policy config: {0}")]
    InvalidConfig(String),
    /// A sequence would not fit the model's positional range.
    #[error("sequence of {len} tokens exceeds max_seq_len {max}")]
    SequenceTooLong {
        /// Tokens the sequence needs.
        len: usize,
        /// The configured maximum.
        max: usize,
    },
    /// A frame's byte count does not match the configured image size.
    #[error("frame has {got} bytes, expected {expected} ({size}x{size} RGB)")]
    FrameSize {
        /// Bytes given.
        got: usize,
        /// Bytes expected.
        expected: usize,
        /// Configured image side in pixels.
        size: usize,
    },
    /// A sequence refers to a frame that the batch does not hold.
    #[error("frame index {index} out of range ({count} frames)")]
    FrameIndex {
        /// The index used.
        index: usize,
        /// Frames in the batch.
        count: usize,
    },
    /// A token id is not in the action vocabulary.
    #[error("invalid action token {0}")]
    InvalidActionToken(u32),
    /// An instruction token id is outside the instruction vocabulary.
    #[error("instruction token {token} outside vocabulary of {vocab}")]
    InvalidInstructionToken {
        /// The token id.
        token: u32,
        /// The configured vocabulary size.
        vocab: usize,
    },
    /// Decoding was asked for actions before any observation.
    #[error("no observation to act on")]
    NoObservation,
    /// The episode already ended with STOP.
    #[error("episode already ended with stop")]
    EpisodeEnded,
    /// A batch without sequences.
    #[error("empty batch")]
    EmptyBatch,
    /// A file or directory operation failed.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file or directory.
        path: std::path::PathBuf,
        /// The underlying error (shown in the message, so not a `source`).
        error: std::io::Error,
    },
    /// A checkpoint file is truncated, altered or unparseable.
    #[error("checkpoint file {} is corrupt: {reason}", path.display())]
    CorruptFile {
        /// The offending file.
        path: std::path::PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A checkpoint written by a newer format version.
    #[error("{}: checkpoint format version {found} is newer than the supported {supported}", path.display())]
    UnsupportedFormat {
        /// The metadata file.
        path: std::path::PathBuf,
        /// Version found.
        found: u64,
        /// Newest version this build reads.
        supported: u32,
    },
    /// A checkpoint's weights do not fit the model the caller expects.
    #[error("checkpoint {} does not fit the expected model: {details}", path.display())]
    ModelShapeMismatch {
        /// The checkpoint directory.
        path: std::path::PathBuf,
        /// Every differing parameter with both shapes, and differing config fields.
        details: String,
    },
    /// A checkpoint cannot be written or is not a checkpoint.
    #[error("checkpoint: {0}")]
    InvalidCheckpoint(String),
    /// Weights could not be encoded as safetensors.
    #[error("safetensors: {0}")]
    Safetensors(String),
    /// Weights could not be encoded or decoded.
    #[error("weights: {0}")]
    Record(#[from] burn::store::RecordError),
}

/// `Result` with the learner's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
