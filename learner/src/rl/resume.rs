//! Resuming an RL run. RL checkpoints are taken at validations, where no batch is in flight;
//! the newest gives weights, AdamW state, iteration, optimiser steps, policy version and the
//! task counter, and the run's RL logs are cut back to that iteration so they read as the
//! uninterrupted run's (the interrupted run may have logged iterations past its checkpoint).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::tensor::Device;

use crate::checkpoint::{Checkpoint, OptimizerState, Stage};
use crate::collect::CollectSummary;
use policy::{Policy, PolicyConfig};

/// The state an RL checkpoint restores.
pub(super) struct Resumed {
    /// The checkpoint directory.
    pub dir: PathBuf,
    /// Its policy (on the training device).
    pub policy: Policy,
    /// Its AdamW state.
    pub optimizer: OptimizerState,
    /// The last iteration it finished.
    pub iteration: u64,
    /// RL optimiser steps taken so far.
    pub optimizer_steps: u64,
    /// The last policy version published.
    pub version: u64,
    /// The next free task id.
    pub next_task: u64,
}

/// Loads the run's newest RL checkpoint, refusing one of another model shape than `config`.
pub(super) fn load(
    run_dir: &Path,
    config: &PolicyConfig,
    device: &Device,
) -> Result<Option<Resumed>> {
    let Some(dir) = Checkpoint::latest_of_stage(run_dir, Stage::Rl)
        .with_context(|| format!("resuming RL in {}", run_dir.display()))?
    else {
        return Ok(None);
    };
    let (policy, optimizer, meta) = Checkpoint::load_with_config(&dir, config, device)
        .with_context(|| format!("resuming RL from {}", dir.display()))?;
    let optimizer =
        optimizer.with_context(|| format!("{}: no optimiser state to resume", dir.display()))?;
    Ok(Some(Resumed {
        dir,
        policy,
        optimizer,
        iteration: meta.run.iteration,
        optimizer_steps: meta.run.step,
        version: meta.run.policy_version,
        next_task: meta.run.next_task,
    }))
}

/// A line of `rl_val.jsonl`: one greedy validation (iteration 0 is the start policy's).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub(super) struct ValLine {
    pub iteration: u64,
    pub policy_version: u64,
    pub summary: CollectSummary,
    /// The same policy on `rl.select_split`, when set.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub select: Option<CollectSummary>,
    /// The weight EMA on the validation split, when `rl.ema_decay` is set (not at the start).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ema: Option<CollectSummary>,
}
