//! learner: action vocabulary, policy, imitation learning, GRPO, checkpoints and evaluation.
//!
//! Built so far:
//! - [`actions`]: the merged-action vocabulary (FORWARD 25/50/75, LEFT/RIGHT 15/30/45, STOP,
//!   END_OF_TURN) and primitive ↔ turn conversion;
//! - [`policy`]: the multi-turn (and single-turn) transformer policy, its teacher-forced
//!   forward pass, KV-cached decoding and weight bytes;
//! - [`kv_cache`]: the per-layer key/value cache used by decoding;
//! - [`reward`]: the RL rewards (soft success, hard success, path alignment);
//! - [`grpo`]: group advantages, dynamic sampling, the clipped surrogate loss, global-norm
//!   gradient clipping and [`GrpoConfig`].
//! - [`checkpoint`]: atomic, hash-verified checkpoint directories (safetensors weights,
//!   optimiser state, metadata) for resuming and exporting runs.
//! - [`compare`]: paired bootstrap comparison of two evaluations on the same episodes.
//! - [`shards`]: data-parallel gradients, one thread and one autodiff graph per batch shard.
//!
//! The model lives here so that the actor binary can depend on this library for inference
//! (`Device::flex()`) while the learner trains the same type on `Device::flex().autodiff()`
//! (or on wgpu, [`device`]).

pub mod actions;
pub mod checkpoint;
pub mod collect;
pub mod compare;
pub mod config;
pub mod device;
pub mod error;
pub mod grpo;
pub mod il;
pub mod kv_cache;
pub mod plots;
pub mod policy;
pub mod process;
pub mod reward;
pub mod rl;
pub mod scheduler;
pub mod shards;

pub use checkpoint::{Checkpoint, Meta, OptimizerState, RunState, Stage};
pub use error::{Error, Result};
pub use grpo::{AdvantageNorm, GrpoConfig, LossAgg};
pub use policy::{
    DecodeState, EpisodeDecoder, Paradigm, Policy, PolicyConfig, Sampling, SeqItem, Sequence,
    SequenceOutput, Turn, episode_sequences,
};
pub use reward::{EpisodeOutcome, Reward, RewardKind, any_success};
