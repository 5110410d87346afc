//! The message types. Field order is chosen so no type has implicit padding; sizes are pinned
//! below with `assert_eq_size!`, so a layout change fails to compile until [`crate::LAYOUT_VERSION`]
//! and the pins are updated together.

use iceoryx2::prelude::ZeroCopySend;
use static_assertions::assert_eq_size;

use crate::{Reason, SceneId, SchemaError};

#[cfg(feature = "serde")]
use serde::{Deserialize, Serialize};

macro_rules! raw_enum {
    ($(#[$m:meta])* $name:ident, $field:literal { $($(#[$vm:meta])* $v:ident = $n:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name { $($(#[$vm])* $v = $n),+ }

        impl $name {
            /// Decodes the raw `u32` carried in a message.
            pub fn from_u32(value: u32) -> Result<Self, SchemaError> {
                match value {
                    $($n => Ok(Self::$v),)+
                    _ => Err(SchemaError::InvalidEnum { field: $field, value }),
                }
            }
        }
    };
}

raw_enum!(
    /// Which policy an actor should drive an episode with.
    PolicyKind, "policy kind" {
        /// The learner's policy snapshot ([`TaskAssignment::policy_version`]).
        LearnerSnapshot = 0,
        /// Uniformly random actions (baseline, warm-up).
        Random = 1,
        /// The simulator's shortest-path expert (imitation data).
        Expert = 2,
        /// DAgger: the learner's snapshot acts, each turn replaced by the expert's chunk with
        /// probability [`TaskAssignment::expert_mix`] (β); every turn record carries the
        /// executed tokens, the expert's chunk from the turn's pose as its label
        /// ([`TurnRecordHeader::label`]), and [`TurnRecordHeader::FLAG_DISAGREED`] when the
        /// policy's own chunk differed from the label.
        Dagger = 3,
        /// Recovery demonstrations: the expert, each turn replaced with probability
        /// 1 − [`TaskAssignment::expert_mix`] by a random chunk of moves (never STOP); every
        /// turn record is labelled with the expert's chunk from the turn's pose, as DAgger's.
        NoisyExpert = 4,
    }
);

raw_enum!(
    /// How an episode ended.
    EpisodeStatus, "episode status" {
        /// The agent stopped within the success radius.
        Success = 0,
        /// The agent stopped elsewhere or ran out of turns.
        Failed = 1,
        /// The step budget ran out and the actor stopped the episode.
        EarlyStopped = 2,
        /// The actor could not run the episode; see the error code and reason.
        Error = 3,
    }
);

impl EpisodeStatus {
    /// The status as logs spell it: `success`, `failed`, `early_stopped` or `error`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Success => "success",
            Self::Failed => "failed",
            Self::EarlyStopped => "early_stopped",
            Self::Error => "error",
        }
    }

    /// Whether the agent ended the episode itself, by STOP (success or not).
    pub fn stop_called(self) -> bool {
        matches!(self, Self::Success | Self::Failed)
    }
}

raw_enum!(
    /// A command from the learner to every actor.
    ControlCommand, "control command" {
        /// Finish nothing further and exit.
        Shutdown = 1,
        /// Stop taking tasks until [`ControlCommand::Resume`].
        Pause = 2,
        /// Take tasks again.
        Resume = 3,
    }
);

/// Which episode of which split a task runs.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
#[repr(C)]
pub struct EpisodeRef {
    /// Dataset split id (train, val-seen, … as numbered by the learner).
    pub split: u32,
    /// Always zero.
    #[cfg_attr(feature = "serde", serde(skip))]
    pub reserved: u32,
    /// Episode index within the split.
    pub index: u64,
    /// Scene / episode id string.
    pub episode_id: SceneId,
}
assert_eq_size!(EpisodeRef, [u8; 88]);

/// One rollout to run, sent by the learner to one actor.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
#[repr(C)]
pub struct TaskAssignment {
    /// Unique task id (per run).
    pub task_id: u64,
    /// The episode to run.
    pub episode: EpisodeRef,
    /// GRPO group: all rollouts of one instruction share it.
    pub group_id: u64,
    /// Seed of the sampling RNG.
    pub seed: u64,
    /// Policy version wanted (for [`PolicyKind::LearnerSnapshot`]).
    pub policy_version: u64,
    /// Index of this rollout within its group.
    pub rollout_index: u32,
    /// Budget in primitive simulator steps.
    pub step_budget: u32,
    /// Sampling temperature.
    pub temperature: f32,
    /// Raw [`PolicyKind`].
    pub policy_kind: u32,
    /// Bit set of `TaskAssignment::FLAG_*`.
    pub flags: u32,
    /// [`PolicyKind::Dagger`]'s β: the probability that a turn executes the expert's chunk
    /// rather than the policy's (0 for other kinds).
    pub expert_mix: f32,
}
assert_eq_size!(TaskAssignment, [u8; 144]);

impl TaskAssignment {
    /// Evaluation episode: record metrics, no training data.
    pub const FLAG_EVAL: u32 = 1;
    /// Decode greedily (temperature ignored).
    pub const FLAG_GREEDY: u32 = 2;

    /// The decoded policy kind.
    pub fn policy_kind(&self) -> Result<PolicyKind, SchemaError> {
        PolicyKind::from_u32(self.policy_kind)
    }
}

/// Agent pose: position in metres and heading in radians.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
#[repr(C)]
pub struct Pose {
    /// x (metres).
    pub x: f32,
    /// y (metres, up).
    pub y: f32,
    /// z (metres).
    pub z: f32,
    /// Heading (radians).
    pub yaw: f32,
}
assert_eq_size!(Pose, [u8; 16]);

/// Up to 3 merged actions plus the end-of-turn token.
pub const MAX_TURN_TOKENS: usize = 4;

/// User header of a turn record; the RGB frame is the `[u8]` slice payload after it.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
#[repr(C)]
pub struct TurnRecordHeader {
    /// Task this turn belongs to.
    pub task_id: u64,
    /// Policy version that decoded the turn.
    pub policy_version: u64,
    /// Turn index within the episode, from 0.
    pub turn_index: u32,
    /// Actor that ran it.
    pub actor_id: u32,
    /// Pose at which the frame was rendered.
    pub pose: Pose,
    /// Action tokens decoded this turn; the first `n_tokens` are valid.
    pub action_tokens: [u16; MAX_TURN_TOKENS],
    /// Behaviour log-probabilities of those tokens.
    pub logprobs: [f32; MAX_TURN_TOKENS],
    /// Number of valid tokens (at most [`MAX_TURN_TOKENS`]).
    pub n_tokens: u32,
    /// Frame width in pixels.
    pub frame_width: u32,
    /// Frame height in pixels.
    pub frame_height: u32,
    /// Channels per pixel (3 for RGB).
    pub frame_channels: u32,
    /// Primitive steps taken in the episode before this turn.
    pub steps_before: u32,
    /// Bit `k` set: action token `k` was forced (END_OF_TURN after `max_chunk` actions), not
    /// sampled, so it carries no policy-gradient loss. Zero from peers that never force.
    /// Bit 16 is [`TurnRecordHeader::FLAG_DISAGREED`].
    pub flags: u32,
    /// Geodesic distance in metres from `pose` to the nearest goal, before the turn's actions
    /// (−1 when no goal is reachable or the peer does not know it); RL's per-turn progress is
    /// read off it.
    pub distance_to_goal: f32,
    /// Number of valid `label_tokens` (0: the turn carries no label).
    pub n_label_tokens: u32,
    /// DAgger's label: the expert's chunk from `pose` (the action tokens are what was
    /// executed, whoever chose it).
    pub label_tokens: [u16; MAX_TURN_TOKENS],
}
assert_eq_size!(TurnRecordHeader, [u8; 104]);

/// One turn's decisions as the actor encodes them into a [`TurnRecordHeader`]: action tokens,
/// their behaviour log-probs and which of them were forced rather than sampled.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct TurnTokens<'a> {
    /// Action token ids (chunk, then END_OF_TURN unless the chunk ends in STOP).
    pub tokens: &'a [u32],
    /// Their behaviour log-probabilities (parallel to `tokens`).
    pub logprobs: &'a [f32],
    /// Per token, whether it was forced (parallel to `tokens`; missing entries are sampled).
    pub forced: &'a [bool],
}

impl TurnRecordHeader {
    /// Bit of `flags` (above the per-token forced bits): the turn carries a DAgger label and
    /// the policy's own chunk for this turn was different from it.
    pub const FLAG_DISAGREED: u32 = 1 << 16;

    /// Writes DAgger's label (at most [`MAX_TURN_TOKENS`] tokens; the rest are dropped).
    pub fn set_label(&mut self, tokens: &[u32]) {
        let n = tokens.len().min(MAX_TURN_TOKENS);
        self.n_label_tokens = n as u32;
        for (slot, &t) in self.label_tokens.iter_mut().zip(&tokens[..n]) {
            *slot = t as u16;
        }
    }

    /// DAgger's label, if the turn carries one.
    pub fn label(&self) -> Option<Vec<u32>> {
        let n = (self.n_label_tokens as usize).min(MAX_TURN_TOKENS);
        (n > 0).then(|| {
            self.label_tokens[..n]
                .iter()
                .map(|&t| u32::from(t))
                .collect()
        })
    }

    /// The wire's "distance unknown" (an infinite float does not survive the JSON baseline).
    pub const UNKNOWN_DISTANCE: f32 = -1.0;

    /// Writes a turn's tokens, log-probs and forced flags (at most [`MAX_TURN_TOKENS`]; the
    /// rest are dropped) and sets `n_tokens`.
    pub fn set_tokens(&mut self, turn: TurnTokens<'_>) {
        let n = turn.tokens.len().min(MAX_TURN_TOKENS);
        self.n_tokens = n as u32;
        self.flags = 0;
        for (k, (&t, &lp)) in turn.tokens.iter().zip(turn.logprobs).take(n).enumerate() {
            self.action_tokens[k] = t as u16;
            self.logprobs[k] = lp;
            if turn.forced.get(k).copied().unwrap_or(false) {
                self.flags |= 1 << k;
            }
        }
    }

    /// The number of valid tokens (`n_tokens`, bounded by the array).
    pub fn token_count(&self) -> usize {
        (self.n_tokens as usize).min(MAX_TURN_TOKENS)
    }

    /// The valid action tokens.
    pub fn tokens(&self) -> Vec<u32> {
        self.action_tokens[..self.token_count()]
            .iter()
            .map(|&t| u32::from(t))
            .collect()
    }

    /// The valid tokens' behaviour log-probs.
    pub fn token_logprobs(&self) -> &[f32] {
        &self.logprobs[..self.token_count()]
    }

    /// Per valid token, whether it was forced.
    pub fn forced(&self) -> Vec<bool> {
        (0..self.token_count())
            .map(|k| self.flags & (1 << k) != 0)
            .collect()
    }

    /// Sets the geodesic distance to the goal; a non-finite one is sent as unknown.
    pub fn set_distance_to_goal(&mut self, metres: f32) {
        self.distance_to_goal = if metres.is_finite() {
            metres
        } else {
            Self::UNKNOWN_DISTANCE
        };
    }

    /// Frame size in bytes implied by width × height × channels.
    pub fn frame_len(&self) -> usize {
        self.frame_width as usize * self.frame_height as usize * self.frame_channels as usize
    }

    /// Checks that `frame` has the size the header announces.
    pub fn check_frame(&self, frame: &[u8]) -> Result<(), SchemaError> {
        if frame.len() == self.frame_len() {
            Ok(())
        } else {
            Err(SchemaError::FrameSize {
                width: self.frame_width,
                height: self.frame_height,
                channels: self.frame_channels,
                actual: frame.len(),
            })
        }
    }
}

/// Inputs of the navigation metrics of one episode.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
#[repr(C)]
pub struct EpisodeMetrics {
    /// Final geodesic distance to the goal (metres).
    pub distance_to_goal: f32,
    /// Path length walked (metres).
    pub path_length: f32,
    /// Success weighted by path length.
    pub spl: f32,
    /// Normalised dynamic time warping.
    pub ndtw: f32,
    /// Success-weighted nDTW.
    pub sdtw: f32,
    /// Primitive steps taken.
    pub steps: u32,
    /// 1 if the path ever came within the success radius.
    pub oracle_success: u32,
    /// Always zero.
    #[cfg_attr(feature = "serde", serde(skip))]
    pub reserved: u32,
}
assert_eq_size!(EpisodeMetrics, [u8; 32]);

/// Sent by an actor when an episode ends, for whatever reason.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
#[repr(C)]
pub struct EpisodeEnd {
    /// Task that ended.
    pub task_id: u64,
    /// Policy version used for the last turn.
    pub policy_version: u64,
    /// Actor that ran it.
    pub actor_id: u32,
    /// Raw [`EpisodeStatus`].
    pub status: u32,
    /// Actor-defined error code, 0 unless the status is [`EpisodeStatus::Error`].
    pub error_code: u32,
    /// Turns recorded.
    pub n_turns: u32,
    /// Collisions with the scene.
    pub collisions: u32,
    /// 1 if the actor stopped the episode early.
    pub early_stopped: u32,
    /// Metric inputs (the learner computes the episode's reward from them).
    pub metrics: EpisodeMetrics,
    /// Free-text reason (error message, stop cause).
    pub reason: Reason,
}
assert_eq_size!(EpisodeEnd, [u8; 208]);

impl EpisodeEnd {
    /// The decoded status.
    pub fn status(&self) -> Result<EpisodeStatus, SchemaError> {
        EpisodeStatus::from_u32(self.status)
    }
}

/// User header of a policy snapshot; the serialised weights are the `[u8]` slice payload.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
#[repr(C)]
pub struct PolicySnapshotHeader {
    /// Policy version, increasing.
    pub version: u64,
    /// Length of the payload in bytes.
    pub byte_len: u64,
    /// [`snapshot_checksum`] of the payload.
    pub checksum: u64,
    /// Hash of the model's shape (layer sizes), so an actor refuses weights for another model.
    pub model_shape_hash: u64,
}
assert_eq_size!(PolicySnapshotHeader, [u8; 32]);

/// Checksum of a policy snapshot payload (xxh3, 64 bit).
pub fn snapshot_checksum(bytes: &[u8]) -> u64 {
    xxhash_rust::xxh3::xxh3_64(bytes)
}

impl PolicySnapshotHeader {
    /// A header describing `bytes`.
    pub fn for_bytes(version: u64, model_shape_hash: u64, bytes: &[u8]) -> Self {
        Self {
            version,
            byte_len: bytes.len() as u64,
            checksum: snapshot_checksum(bytes),
            model_shape_hash,
        }
    }

    /// Refuses `bytes` unless length and checksum match the header.
    pub fn verify(&self, bytes: &[u8]) -> Result<(), SchemaError> {
        let actual = snapshot_checksum(bytes);
        if bytes.len() as u64 == self.byte_len && actual == self.checksum {
            Ok(())
        } else {
            Err(SchemaError::ChecksumMismatch {
                version: self.version,
                expected_len: self.byte_len,
                actual_len: bytes.len() as u64,
                expected: self.checksum,
                actual,
            })
        }
    }
}

/// Liveness report of one actor.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
#[repr(C)]
pub struct Heartbeat {
    /// Actor id.
    pub actor_id: u32,
    /// Process id.
    pub pid: u32,
    /// Tasks finished so far.
    pub tasks_done: u64,
    /// Sender's wall clock, microseconds since the Unix epoch.
    pub timestamp_us: u64,
}
assert_eq_size!(Heartbeat, [u8; 24]);

/// An actor's proof that it holds the run secret, sent on its own service just before each
/// hello on the shared-memory plane (HTTP and Zenoh authenticate their connections instead).
/// `mac` is HMAC-SHA256 keyed by the secret over the run id, actor id and pid (computed and
/// checked by the transport crate), so the secret itself never enters shared memory and a
/// process of another run, or of an earlier start of this one, is refused. All zero when the
/// run has no secret.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
#[repr(C)]
pub struct HelloProof {
    /// Actor id of the hello it proves.
    pub actor_id: u32,
    /// Process id of the hello it proves.
    pub pid: u32,
    /// The keyed digest.
    pub mac: [u8; 32],
}
assert_eq_size!(HelloProof, [u8; 40]);

/// A command from the learner to all actors.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
#[repr(C)]
pub struct Control {
    /// Sequence number, increasing per learner.
    pub seq: u64,
    /// Raw [`ControlCommand`].
    pub command: u32,
    /// Always zero.
    #[cfg_attr(feature = "serde", serde(skip))]
    pub reserved: u32,
}
assert_eq_size!(Control, [u8; 16]);

impl Control {
    /// A control message.
    pub fn new(seq: u64, command: ControlCommand) -> Self {
        Self {
            seq,
            command: command as u32,
            reserved: 0,
        }
    }

    /// The decoded command.
    pub fn command(&self) -> Result<ControlCommand, SchemaError> {
        ControlCommand::from_u32(self.command)
    }
}
