//! The policy crate's error type.

/// Everything that can go wrong building, feeding or decoding the policy.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A [`crate::PolicyConfig`] failed validation.
    #[error("invalid config: {0}")]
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
    #[error(
        "frame has {got} bytes, expected {expected} ({size}x{size} pixels, RGB or RGB-D as the policy was built)"
    )]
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
    /// A target right after a run of labels, which would be predicted from the label branch:
    /// a label run is followed by the turn's executed tokens, given as context.
    #[error("an action target follows a label run directly (give the executed tokens instead)")]
    TargetAfterLabels,
    /// Weights could not be encoded or decoded.
    #[error("weights: {0}")]
    Record(#[from] burn::store::RecordError),
}

/// `Result` with the policy's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
