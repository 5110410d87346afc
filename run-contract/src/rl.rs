//! The `[rl]` section: the GRPO stage's schedule, validation and model selection, its start
//! point, and the `[rl.grpo]` numerics.

use serde::{Deserialize, Serialize};

use crate::grpo::GrpoConfig;

/// The RL stage's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RlSection {
    /// RL iterations (default 30).
    pub iterations: u64,
    /// Rollout sampling temperature (default 1.0).
    pub temperature: f32,
    /// Validate every this many iterations (default 10; the last always validates).
    pub val_every: u64,
    /// Validation split (default val_unseen).
    pub val_split: String,
    /// Validation episodes (default 100).
    pub val_episodes: usize,
    /// Model selection: with a split here (e.g. `val_seen`), every validation also evaluates
    /// the policy greedily on it, and the stage's result is the validated policy (the start
    /// included) with the best SR there; `val_split` stays untouched by the choice. Default
    /// none: the result is the last iteration's policy.
    pub select_split: Option<String>,
    /// Episodes of `select_split` per evaluation (default 0 = all of them).
    pub select_episodes: usize,
    /// Draw prompts from the first this many training episodes (default 0 = all of them); a
    /// small pool is a diagnostic: GRPO should then fit those prompts.
    pub train_episodes: usize,
    /// Start from this checkpoint directory instead of this run's IL stage (e.g. a previous
    /// run's `checkpoints/step_002000`); the run may then have no `[il]` section.
    pub init_checkpoint: Option<std::path::PathBuf>,
    /// Freeze the image encoder for the RL stage only (default false): the update then trains
    /// the transformer and heads, and skips the CNN's backward pass.
    pub freeze_encoder: bool,
    /// Keep an exponential moving average of the weights, updated after every iteration with
    /// this decay (default 0: off; 0.95 averages over ~20 iterations). Every validation after
    /// the start then also scores the averaged policy on `val_split`, and it is saved beside
    /// each RL checkpoint as `checkpoints/rl_ema_<iteration>` (a policy checkpoint like any).
    pub ema_decay: f64,
    /// GRPO numerics (group size, clip, loss aggregation, dynamic sampling, reward, lr).
    pub grpo: GrpoConfig,
}

impl Default for RlSection {
    fn default() -> Self {
        Self {
            iterations: 30,
            temperature: 1.0,
            val_every: 10,
            val_split: "val_unseen".into(),
            val_episodes: 100,
            select_split: None,
            select_episodes: 0,
            train_episodes: 0,
            init_checkpoint: None,
            freeze_encoder: false,
            ema_decay: 0.0,
            grpo: GrpoConfig::default(),
        }
    }
}

impl RlSection {
    /// Lists every problem.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        if self.iterations > 1_000_000 {
            p.push(format!(
                "rl.iterations {} is more than 1000000",
                self.iterations
            ));
        }
        if self.iterations == 0 || self.val_every == 0 || self.val_episodes == 0 {
            p.push("rl.iterations, rl.val_every and rl.val_episodes must be at least 1".into());
        }
        if !(self.temperature > 0.0 && self.temperature.is_finite()) {
            p.push(format!(
                "rl.temperature {} must be positive and finite",
                self.temperature
            ));
        }
        if self.select_split.as_deref() == Some(self.val_split.as_str()) {
            p.push(format!(
                "rl.select_split {} is the validation split: choosing the policy on the split it is reported on would overstate it",
                self.val_split
            ));
        }
        if !(0.0..1.0).contains(&self.ema_decay) {
            p.push(format!(
                "rl.ema_decay {} is outside [0, 1) (0 turns the weight EMA off)",
                self.ema_decay
            ));
        }
        if let Err(e) = self.grpo.validate() {
            p.push(format!("rl.grpo: {e}"));
        }
        p
    }
}
