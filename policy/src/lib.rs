//! policy: the navigation policy that actors run and the learner trains.
//!
//! - [`actions`]: the merged-action vocabulary (FORWARD 25/50/75, LEFT/RIGHT 15/30/45, STOP,
//!   END_OF_TURN) and primitive ↔ turn conversion;
//! - [`model`]: the multi-turn (and single-turn) transformer policy, its teacher-forced forward
//!   pass, KV-cached decoding and weight bytes;
//! - [`kv_cache`]: the per-layer key/value cache used by decoding;
//! - [`device`]: the backend a process runs the policy on (`run.device`).
//!
//! Nothing here trains: losses, optimisers and checkpoints live in `learner`. The same
//! [`Policy`] runs on `Device::flex()` in an actor and on `Device::flex().autodiff()` in the
//! learner, so a snapshot is just its weight bytes.

pub mod actions;
pub mod device;
pub mod error;
pub mod kv_cache;
pub mod model;

pub use device::DeviceChoice;
pub use error::{Error, Result};
pub use model::{
    DecodeState, EpisodeDecoder, Paradigm, Policy, PolicyConfig, Sampling, SeqItem, Sequence,
    SequenceOutput, SlidingDecoder, Turn, episode_sequences, labelled_sequences,
    perturbed_sequences,
};
