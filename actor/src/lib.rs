//! actor: the rollout worker. It runs multi-turn episodes in simcore worlds with a turn policy
//! (the learner's snapshot, uniform random, or the expert), enforces the step budget (dynamic
//! early stopping) and reports each turn and the episode's metrics. [`remote`] drives
//! episodes with a policy server's actions instead, and [`env_server`] serves
//! them to an outside client (both the `drive` binary).
//!
//! Nothing depends on this crate; it depends on simcore, the policy, the run contract and the transport, never on the learner.

pub mod drivers;
pub mod env_server;
pub mod remote;
pub mod runner;
