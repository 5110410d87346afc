//! run-contract: what every process of a run (launch, the learner, each actor) reads and must
//! agree on.
//!
//! - [`config`]: the run's TOML ([`RunConfig`]): topology, dataset, actors, policy, and the
//!   collect / IL / RL / eval stages, loaded with every problem listed at once;
//! - [`dataset`]: the `[dataset]` section — the generator or an existing R2R-CE / RxR-CE
//!   directory, opened as a `simcore::benchmark::Benchmark`;
//! - [`dagger`]: the DAgger stage, the baseline post-training against RL;
//! - [`rl`], [`grpo`], [`reward`]: the RL stage's settings, GRPO's hyper-parameters and the
//!   reward designs (what counts as success, [`reward::SUCCESS_DISTANCE`]);
//! - [`process`]: the command line launch gives each process, the transport configuration all
//!   derive from it identically, exit codes, logging set-up;
//! - [`remote`]: actors on other machines, joining over Zenoh;
//! - [`splits`]: split names and their wire codes;
//! - [`tasks`]: each stage's task-id range.
//!
//! It holds data and validation only; nothing here trains or simulates.

pub mod config;
pub mod dagger;
pub mod dataset;
pub mod error;
pub mod grpo;
pub mod process;
pub mod remote;
pub mod reward;
pub mod rl;
pub mod splits;
pub mod tasks;

pub use config::RunConfig;
pub use error::{Error, Result};
