//! learner: training and evaluating the policy through the actors.
//!
//! - [`stage`]: the context every stage works through (rollout plane, configs, run directory,
//!   stop flag, policy versions, task ids);
//! - [`collect`]: the event loop over the rollout plane, episode records and summaries, and the
//!   fixed-policy collection stage;
//! - [`il`]: imitation learning from the expert's streamed turns;
//! - [`dagger`]: DAgger post-training (labelled rollouts of the policy, aggregated, retrained);
//! - [`rl`]: the GRPO stage; [`grpo`] its numerics (advantages, dynamic sampling, DAPO's
//!   filter, the clipped surrogate, global-norm clipping) and [`grpo::progress`] the optional
//!   turn-level credit;
//! - [`checkpoint`]: atomic, hash-verified checkpoint directories (safetensors weights,
//!   optimiser state, metadata) for resuming and exporting runs;
//! - [`export`]: a checkpoint as a self-contained directory for other frameworks (weights,
//!   vocabulary, action table, preprocessing, a check episode);
//! - [`scheduler`]: task bookkeeping (queues, scene affinity, re-issue);
//! - [`shards`]: data-parallel gradients, one thread and one autodiff graph per batch shard;
//! - [`streams`]: the random streams of IL batches, RL batches and mini-batch shuffles;
//! - [`compare`]: paired bootstrap comparison of two evaluations on the same episodes;
//! - [`plots`]: PNG training curves;
//! - [`predictions`]: every evaluation's submission file (R2R-CE JSON, RxR-CE JSON lines);
//! - [`serve`]: a checkpoint served over HTTP (`learner serve`): episodes, frames in, action
//!   chunks out;
//! - [`videos`]: GIFs of evaluation episodes (the agent's view beside the map);
//! - [`study`]: studies — arms × seeds of run configs, run by `learner study`, tabulated from
//!   the runs' episode records.
//!
//! The model itself is the `policy` crate's, the run's configuration the `run-contract`
//! crate's: the actors depend on those two, never on this crate.

pub mod actor_stats;
pub mod checkpoint;
pub mod collect;
pub mod compare;
pub mod console;
pub mod dagger;
pub mod error;
pub mod export;
pub mod grpo;
pub mod il;
mod jsonl;
pub mod overrides;
pub mod plots;
pub mod predictions;
pub mod rl;
pub mod scheduler;
pub mod serve;
pub mod shards;
pub mod stage;
pub mod streams;
pub mod study;
pub mod tensorboard;
pub mod videos;

pub use checkpoint::{Checkpoint, Meta, OptimizerState, RunState, Stage};
pub use error::{Error, Result};
