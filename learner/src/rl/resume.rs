//! Resuming an RL run. RL checkpoints are taken at validations, where no batch is in flight;
//! the newest gives weights, AdamW state, iteration, optimiser steps, policy version and the
//! task counter, and the run's RL logs are cut back to that iteration so they read as the
//! uninterrupted run's (the interrupted run may have logged iterations past its checkpoint).

use std::io::Write;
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

/// Rewrites the JSONL file at `path` (if it exists) keeping the lines `keep` accepts,
/// atomically. A last line cut short by the interruption is dropped; a malformed line elsewhere
/// is an error naming the file and line.
pub(super) fn keep_lines(path: &Path, keep: impl Fn(&serde_json::Value) -> bool) -> Result<()> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let mut out = Vec::with_capacity(text.len());
    for (i, line) in lines.iter().enumerate() {
        let value: serde_json::Value = match serde_json::from_str(line) {
            Ok(v) => v,
            Err(_) if i + 1 == lines.len() && !text.ends_with('\n') => break,
            Err(e) => anyhow::bail!("{} line {}: {e}", path.display(), i + 1),
        };
        if keep(&value) {
            out.extend_from_slice(line.as_bytes());
            out.push(b'\n');
        }
    }
    let tmp = path.with_extension("jsonl.tmp");
    let mut f =
        std::fs::File::create(&tmp).with_context(|| format!("writing {}", tmp.display()))?;
    f.write_all(&out)
        .and_then(|()| f.sync_all())
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("replacing {}", path.display()))
}

/// `value`'s unsigned field `key`, or `u64::MAX` when missing (so a cut keeps no such line).
pub(super) fn field_u64(value: &serde_json::Value, key: &str) -> u64 {
    value.get(key).and_then(|v| v.as_u64()).unwrap_or(u64::MAX)
}

/// The lines of a JSONL file, parsed.
pub(super) fn read_lines<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).with_context(|| format!("{} line {}", path.display(), i + 1))
        })
        .collect()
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

/// The fields of an `rl_log.jsonl` line that the curves plot.
#[derive(Clone, Debug, serde::Deserialize)]
pub(super) struct CurveLine {
    pub iteration: u64,
    pub reward_mean: f64,
    pub mean_steps: f64,
    pub early_stop_rate: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keep_lines_cuts_back_and_drops_a_torn_last_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.jsonl");
        std::fs::write(
            &path,
            "{\"iteration\":1}\n{\"iteration\":2}\n{\"iteration\":3}\n{\"itera",
        )
        .unwrap();
        keep_lines(&path, |v| field_u64(v, "iteration") <= 2).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "{\"iteration\":1}\n{\"iteration\":2}\n"
        );
        // A missing file is nothing to cut.
        keep_lines(&dir.path().join("none.jsonl"), |_| true).unwrap();
    }

    #[test]
    fn keep_lines_refuses_a_malformed_line_in_the_middle() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.jsonl");
        std::fs::write(&path, "{\"iteration\":1}\nnot json\n{\"iteration\":3}\n").unwrap();
        let err = keep_lines(&path, |_| true).unwrap_err().to_string();
        assert!(err.contains("log.jsonl line 2"), "{err}");
    }
}
