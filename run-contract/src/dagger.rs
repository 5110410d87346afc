//! The `[dagger]` section: DAgger post-training (Ross et al. 2011), the paper's baseline against
//! RL. Each round the actors roll out the current policy on training episodes — each turn
//! replaced by the expert's with probability β, decaying over rounds — and label every visited
//! state with the expert's action chunk from there; the labelled episodes join the aggregate
//! (the IL demonstrations and every earlier round), and the policy trains on it by
//! cross-entropy as in IL.

use serde::{Deserialize, Serialize};

/// The DAgger stage's settings. The optimiser fields repeat `[il]`'s by name rather than
/// sharing a flattened struct: serde's `flatten` does not work with `deny_unknown_fields`,
/// and an unknown key must stay an error.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaggerSection {
    /// Rounds of roll out → label → aggregate → train (default 4).
    pub rounds: u64,
    /// Training episodes rolled out per round, drawn without replacement from the pool (default
    /// 512; more than the pool wraps around it).
    pub episodes_per_round: usize,
    /// β of the first round: the probability that a turn executes the expert's chunk instead of
    /// the policy's (default 0.5; classic DAgger's round with β = 1 is IL itself).
    pub beta: f64,
    /// β is multiplied by this after every round: β_r = beta · beta_decay^(r−1) (default 0.5).
    pub beta_decay: f64,
    /// Label STOP wherever the geodesic distance to the goal is at most this (metres; default
    /// none: the expert's own goal radius, 0.5 m). The expert stops only at its goal radius, so
    /// on the states DAgger visits near but not at the goal its labels say "keep moving"; the
    /// success radius (3 m) labels STOP wherever stopping succeeds.
    pub stop_radius: Option<f32>,
    /// Rollout sampling temperature of the policy's turns (default 1.0).
    pub temperature: f32,
    /// Decode the policy's turns greedily instead (default false).
    pub greedy: bool,
    /// Optimiser steps on the aggregate after each round (default 250).
    pub steps_per_round: u64,
    /// Episodes per batch, drawn uniformly from the aggregate (default 8).
    pub batch_episodes: usize,
    /// Peak learning rate (default 2e-4), warmed up over `warmup_steps` (default 25) and decayed
    /// by a cosine over all the stage's steps to `min_lr_ratio` of it (default 0.1).
    pub lr: f64,
    /// Linear warm-up steps (default 25).
    pub warmup_steps: u64,
    /// The cosine's end as a fraction of `lr` (default 0.1).
    pub min_lr_ratio: f64,
    /// AdamW weight decay (default 0.01).
    pub weight_decay: f32,
    /// Global gradient-norm clip (default 1.0).
    pub max_grad_norm: f32,
    /// Keep the IL demonstrations in the aggregate (default true: DAgger's D starts with them).
    /// Without `[il]` in the run (a start from `init_checkpoint`), the expert's demonstrations
    /// of the pool are collected first.
    pub keep_demonstrations: bool,
    /// Most labelled rollouts kept, the oldest dropped first; demonstrations always stay
    /// (default 0: unbounded).
    pub max_rollouts: usize,
    /// Draw episodes from the first this many training episodes (default 0: all of them).
    pub train_episodes: usize,
    /// Validation split (default val_unseen), scored greedily after every round.
    pub val_split: String,
    /// Validation episodes (default 100).
    pub val_episodes: usize,
    /// Start from this checkpoint directory instead of this run's IL stage.
    pub init_checkpoint: Option<std::path::PathBuf>,
}

impl Default for DaggerSection {
    fn default() -> Self {
        Self {
            rounds: 4,
            episodes_per_round: 512,
            beta: 0.5,
            beta_decay: 0.5,
            stop_radius: None,
            temperature: 1.0,
            greedy: false,
            steps_per_round: 250,
            batch_episodes: 8,
            lr: 2e-4,
            warmup_steps: 25,
            min_lr_ratio: 0.1,
            weight_decay: 0.01,
            max_grad_norm: 1.0,
            keep_demonstrations: true,
            max_rollouts: 0,
            train_episodes: 0,
            val_split: "val_unseen".into(),
            val_episodes: 100,
            init_checkpoint: None,
        }
    }
}

impl DaggerSection {
    /// β of round `round` (from 1).
    pub fn beta_at(&self, round: u64) -> f64 {
        self.beta
            * self
                .beta_decay
                .powi(round.saturating_sub(1).min(i32::MAX as u64) as i32)
    }

    /// All the stage's optimiser steps.
    pub fn total_steps(&self) -> u64 {
        self.rounds.saturating_mul(self.steps_per_round)
    }

    /// Learning rate at stage step `step` (counted across rounds).
    pub fn lr_at(&self, step: u64) -> f64 {
        crate::config::warmup_cosine(
            self.lr,
            self.warmup_steps,
            self.min_lr_ratio,
            self.total_steps(),
            step,
        )
    }

    /// Lists every problem.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        if self.rounds == 0
            || self.episodes_per_round == 0
            || self.steps_per_round == 0
            || self.batch_episodes == 0
            || self.val_episodes == 0
        {
            p.push("dagger.rounds, dagger.episodes_per_round, dagger.steps_per_round, dagger.batch_episodes and dagger.val_episodes must be at least 1".into());
        }
        let (steps, max) = (self.total_steps(), crate::config::MAX_STEPS);
        if steps > max || self.warmup_steps > max {
            p.push(format!(
                "dagger: {steps} steps in all (rounds x steps_per_round) and warmup_steps {} must each be at most {max}",
                self.warmup_steps
            ));
        }
        if self.rounds > 1000 || self.episodes_per_round > 1_000_000 || self.batch_episodes > 1024 {
            p.push(format!(
                "dagger.rounds {} (at most 1000), episodes_per_round {} (at most 1000000) or batch_episodes {} (at most 1024) is too large",
                self.rounds, self.episodes_per_round, self.batch_episodes
            ));
        }
        for (name, v) in [("beta", self.beta), ("beta_decay", self.beta_decay)] {
            if !(0.0..=1.0).contains(&v) {
                p.push(format!("dagger.{name} {v} is outside [0, 1]"));
            }
        }
        if !(self.lr > 0.0 && self.lr < 1.0) {
            p.push(format!("dagger.lr {} is outside (0, 1)", self.lr));
        }
        if !(0.0..=1.0).contains(&self.min_lr_ratio) {
            p.push(format!(
                "dagger.min_lr_ratio {} is outside [0, 1]",
                self.min_lr_ratio
            ));
        }
        if let Some(r) = self.stop_radius.filter(|r| !(r.is_finite() && *r >= 0.0)) {
            p.push(format!(
                "dagger.stop_radius {r} must be a non-negative distance in metres"
            ));
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            p.push(format!(
                "dagger.temperature {} must be positive and finite",
                self.temperature
            ));
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm > 0.0) {
            p.push(format!(
                "dagger.max_grad_norm {} must be positive and finite",
                self.max_grad_norm
            ));
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            p.push(format!(
                "dagger.weight_decay {} must be non-negative and finite",
                self.weight_decay
            ));
        }
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beta_decays_geometrically_from_round_one() {
        let d = DaggerSection {
            beta: 0.8,
            beta_decay: 0.5,
            ..Default::default()
        };
        assert_eq!(d.beta_at(1), 0.8);
        assert_eq!(d.beta_at(2), 0.4);
        assert_eq!(d.beta_at(3), 0.2);
        assert!(DaggerSection::default().problems().is_empty());
        let bad = DaggerSection {
            beta: 1.5,
            rounds: 0,
            lr: f64::NAN,
            ..Default::default()
        };
        assert_eq!(bad.problems().len(), 3, "{:?}", bad.problems());
    }
}
