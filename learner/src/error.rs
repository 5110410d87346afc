//! The learner crate's error type.

/// Everything that can go wrong in the learner library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A config ([`policy::PolicyConfig`], [`crate::grpo::GrpoConfig`], a reward or a
    /// sampler) failed validation.
    #[error("invalid config: {0}")]
    InvalidConfig(String),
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
    /// The policy refused its input or config.
    #[error(transparent)]
    Policy(#[from] policy::Error),
    /// The run's configuration is invalid.
    #[error(transparent)]
    Contract(#[from] run_contract::Error),
}

/// `Result` with the learner's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
