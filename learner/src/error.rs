//! The learner crate's error type.

/// Everything that can go wrong in the learner library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A config ([`crate::policy::PolicyConfig`], [`crate::grpo::GrpoConfig`], a reward or a
    /// sampler) failed validation.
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
    /// A batch of per-trajectory values does not split into whole groups.
    #[error("{len} trajectories do not form whole groups of {group_size}")]
    GroupLayout {
        /// Trajectories given.
        len: usize,
        /// The group size.
        group_size: usize,
    },
    /// A group index outside the sampler.
    #[error("group {group} out of range ({count} groups)")]
    GroupIndex {
        /// The index used.
        group: usize,
        /// Groups in the sampler.
        count: usize,
    },
    /// A rollout was reported for a group that was already accepted.
    #[error("group {0} was already accepted")]
    GroupAlreadyAccepted(usize),
    /// A group without members.
    #[error("empty group")]
    EmptyGroup,
    /// DAPO's filter did not fill the batch within its generation rounds.
    #[error(
        "dapo filter kept {kept} of {target} groups after {rounds} generation rounds; raise dapo_max_rounds (0 = unlimited) or use easier prompts"
    )]
    DapoRoundsExceeded {
        /// Rounds generated.
        rounds: usize,
        /// Groups kept.
        kept: usize,
        /// Groups wanted.
        target: usize,
    },
    /// Per-sequence values do not match the batch size.
    #[error("{got} sequences given, batch has {expected}")]
    BatchSize {
        /// Sequences given.
        got: usize,
        /// Sequences in the batch.
        expected: usize,
    },
    /// Per-token values do not match a sequence's action tokens.
    #[error("sequence {sequence}: {got} per-token values, {expected} action tokens")]
    TokenCount {
        /// The sequence index.
        sequence: usize,
        /// Values given.
        got: usize,
        /// Action tokens in the sequence.
        expected: usize,
    },
    /// A loss input has the wrong shape.
    #[error("{name} has shape {got:?}, expected {expected:?}")]
    ShapeMismatch {
        /// Which input.
        name: &'static str,
        /// Its shape.
        got: Vec<usize>,
        /// The shape of `logp`.
        expected: Vec<usize>,
    },
    /// A loss over a batch without any action token.
    #[error("no valid (action) tokens in the batch")]
    NoValidTokens,
    /// A file or directory operation failed.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file or directory.
        path: std::path::PathBuf,
        /// The underlying error (shown in the message, so not a `source`).
        error: std::io::Error,
    },
    /// A line of an episode-record file cannot be compared.
    #[error("{file}: line {line}: {what}")]
    EpisodeRecord {
        /// The file.
        file: String,
        /// 1-based line (0: the file as a whole).
        line: usize,
        /// What is wrong.
        what: String,
    },
    /// Two evaluations to compare did not run the same episodes.
    #[error(
        "{a} and {b} do not hold the same episodes ({only_a} only in the first, {only_b} only in the second)"
    )]
    EpisodeSets {
        /// The first evaluation.
        a: String,
        /// The second evaluation.
        b: String,
        /// Episodes only the first holds.
        only_a: usize,
        /// Episodes only the second holds.
        only_b: usize,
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
