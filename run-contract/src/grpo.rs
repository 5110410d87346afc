//! The `[rl.grpo]` settings: GRPO's hyper-parameters, how group scores become advantages and
//! how per-token losses are aggregated. The numerics that read them live in the learner.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::reward::RewardKind;

/// How group scores become advantages.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AdvantageNorm {
    /// `A_i = (R_i − μ_g) / (σ_g + 1e-6)`, σ the unbiased (N−1) std (GRPO; verl's default).
    #[default]
    MeanStd,
    /// `A_i = R_i − μ_g` (Dr. GRPO; verl's `norm_adv_by_std_in_grpo = false`).
    MeanOnly,
}

/// How per-token losses become one scalar.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossAgg {
    /// Sum over every valid token of the batch divided by their number (verl `token-mean`,
    /// DAPO; what ActiveVLN trains with).
    #[default]
    TokenMean,
    /// Each sequence's token mean, averaged over the sequences that have any valid token
    /// (verl `seq-mean-token-mean`; the paper's printed `1/G Σ 1/|o_i| Σ_t`).
    SeqMeanTokenMean,
}

/// GRPO hyper-parameters (the `[grpo]` config table). Defaults follow ActiveVLN's released
/// training config except `lr`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GrpoConfig {
    /// Trajectories per prompt (G). Default 4.
    pub group_size: usize,
    /// Prompts (groups) per iteration. Default 8.
    pub prompts_per_iteration: usize,
    /// Lower ratio clip ε_low. Default 0.2.
    pub clip_low: f32,
    /// Upper ratio clip ε_high (DAPO's clip-higher). Default 0.28.
    pub clip_high: f32,
    /// Weight of the k3 KL to the reference (IL) policy. Default 0 (ActiveVLN uses none).
    pub kl_coef: f32,
    /// Loss aggregation. Default `token_mean`.
    pub loss_agg: LossAgg,
    /// Advantage normalisation. Default `mean_std`.
    pub advantage_norm: AdvantageNorm,
    /// Global gradient-norm limit. Default 1.0 (verl's `grad_clip`).
    pub max_grad_norm: f32,
    /// AdamW learning rate. Default 2e-5: the paper's 1e-6 is for a 3B-parameter LLM; we keep
    /// its RL/IL ratio (1e-6 / 2e-5 = 1/20) applied to the ~4e-4 a small (~1.4 M parameter)
    /// transformer is trained with in IL. Tune per run.
    pub lr: f64,
    /// The lr follows a cosine over the RL iterations from `lr` down to `min_lr_ratio · lr`
    /// at the last one ([`Self::lr_at`]). Default 1.0: constant, as verl and the released
    /// ActiveVLN code train.
    pub min_lr_ratio: f64,
    /// ActiveVLN's dynamic sampling (re-roll groups without any success). Default true.
    pub dynamic_sampling: bool,
    /// Rollouts per group in all, the first included (the learner's group sampler). Default 2 (the
    /// paper's "at most 2 attempts"; the released code's loop amounts to 3).
    pub max_attempts: usize,
    /// DAPO's zero-variance group filter with refill (the learner's DAPO filter). Default false.
    pub dapo_filter: bool,
    /// Generation rounds the DAPO filter may use per batch, 0 = unlimited. Default 10.
    pub dapo_max_rounds: usize,
    /// Policy versions a trajectory may lag the learner by (0 = on-policy). With k > 0 the
    /// batches of the next k iterations are generated while one trains. Default 0.
    pub staleness: usize,
    /// Passes over each batch (verl `ppo_epochs`). Default 1.
    pub ppo_epochs: usize,
    /// Optimiser steps per pass: the batch's trajectories are shuffled and split into this
    /// many mini-batches (verl's train batch / `ppo_mini_batch_size`). Default 1.
    pub mini_batches: usize,
    /// Reward design. Default soft success.
    pub reward: RewardKind,
    /// Weight β of the turn-level progress credit added to every token's advantage
    /// (the learner's `grpo::progress`). Default 0: the paper's trajectory-level advantage alone.
    pub progress_weight: f64,
    /// Discount γ of the progress-to-go behind that credit, in `[0, 1]`. Default 0.7 (about
    /// three turns ahead count: a turn that only rotates is credited for the walk it sets up).
    pub progress_discount: f64,
}

impl Default for GrpoConfig {
    fn default() -> Self {
        Self {
            group_size: 4,
            prompts_per_iteration: 8,
            clip_low: 0.2,
            clip_high: 0.28,
            kl_coef: 0.0,
            loss_agg: LossAgg::TokenMean,
            advantage_norm: AdvantageNorm::MeanStd,
            max_grad_norm: 1.0,
            lr: 2e-5,
            min_lr_ratio: 1.0,
            dynamic_sampling: true,
            max_attempts: 2,
            dapo_filter: false,
            dapo_max_rounds: 10,
            staleness: 0,
            ppo_epochs: 1,
            mini_batches: 1,
            reward: RewardKind::SoftSuccess,
            progress_weight: 0.0,
            progress_discount: 0.7,
        }
    }
}

/// Most trajectories one GRPO batch may hold (prompts × group size): every trajectory's frames
/// stay in the learner's memory until its update, about 0.7 MB for a 45-turn episode of 64×64
/// RGB-D frames, so 4,096 of them already take ~3 GB.
pub const MAX_BATCH_TRAJECTORIES: usize = 4096;

impl GrpoConfig {
    /// Checks every constraint and reports all violations at once.
    pub fn validate(&self) -> Result<()> {
        let mut problems = Vec::new();
        let batch = self.prompts_per_iteration.saturating_mul(self.group_size);
        if batch > MAX_BATCH_TRAJECTORIES {
            problems.push(format!(
                "prompts_per_iteration x group_size = {batch} trajectories per batch: at most \
                 {MAX_BATCH_TRAJECTORIES} (their frames stay in memory until the update, \
                 ~0.7 MB each at 64x64 RGB-D)"
            ));
        }
        for (key, v, max) in [
            ("max_attempts", self.max_attempts, 16),
            ("dapo_max_rounds", self.dapo_max_rounds, 1000),
            ("ppo_epochs", self.ppo_epochs, 100),
            ("mini_batches", self.mini_batches, MAX_BATCH_TRAJECTORIES),
        ] {
            if v > max {
                problems.push(format!("{key} must be at most {max}, got {v}"));
            }
        }
        if self.group_size < 2 {
            problems.push(format!(
                "group_size must be at least 2 for group-relative advantages, got {}",
                self.group_size
            ));
        }
        if self.prompts_per_iteration == 0 {
            problems.push("prompts_per_iteration must be positive".to_owned());
        }
        if !(self.clip_low > 0.0 && self.clip_low < 1.0) {
            problems.push(format!("clip_low must be in (0, 1), got {}", self.clip_low));
        }
        if !(self.clip_high > 0.0 && self.clip_high <= 10.0) {
            problems.push(format!(
                "clip_high must be in (0, 10] (a ratio of 1 + 10 is no clip), got {}",
                self.clip_high
            ));
        }
        if !(self.kl_coef >= 0.0 && self.kl_coef.is_finite()) {
            problems.push(format!(
                "kl_coef must be non-negative and finite, got {}",
                self.kl_coef
            ));
        }
        if !(self.max_grad_norm > 0.0 && self.max_grad_norm.is_finite()) {
            problems.push(format!(
                "max_grad_norm must be positive and finite, got {}",
                self.max_grad_norm
            ));
        }
        if !(self.lr > 0.0 && self.lr <= 1.0) {
            problems.push(format!("lr must be in (0, 1], got {}", self.lr));
        }
        if !(0.0..=1.0).contains(&self.min_lr_ratio) {
            problems.push(format!(
                "min_lr_ratio must be in [0, 1], got {}",
                self.min_lr_ratio
            ));
        }
        if self.max_attempts == 0 {
            problems.push("max_attempts must be at least 1".to_owned());
        }
        if self.ppo_epochs == 0 || self.mini_batches == 0 {
            problems.push(format!(
                "ppo_epochs and mini_batches must be at least 1, got {} and {}",
                self.ppo_epochs, self.mini_batches
            ));
        }
        if self.staleness > 16 {
            problems.push(format!(
                "staleness must be at most 16 (batches generated ahead), got {}",
                self.staleness
            ));
        }
        if !(self.progress_weight >= 0.0 && self.progress_weight.is_finite()) {
            problems.push(format!(
                "progress_weight must be non-negative and finite, got {}",
                self.progress_weight
            ));
        }
        if !(0.0..=1.0).contains(&self.progress_discount) {
            problems.push(format!(
                "progress_discount must be in [0, 1], got {}",
                self.progress_discount
            ));
        }
        problems.extend(self.reward.problems());
        if problems.is_empty() {
            Ok(())
        } else {
            Err(Error::InvalidConfig(problems.join("; ")))
        }
    }

    /// The learning rate of RL iteration `it` (1-based) of `iterations`: `lr` at the first,
    /// cosine down to `min_lr_ratio · lr` at the last. A function of the iteration alone, so a
    /// resumed run follows the same schedule.
    pub fn lr_at(&self, it: u64, iterations: u64) -> f64 {
        let span = iterations.saturating_sub(1).max(1) as f64;
        let t = (it.saturating_sub(1) as f64 / span).min(1.0);
        let min = self.lr * self.min_lr_ratio;
        min + (self.lr - min) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_close(got: &[f64], want: &[f64], tol: f64) {
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() <= tol, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn config_defaults_validate_and_parse() {
        let c = GrpoConfig::default();
        c.validate().unwrap();
        assert_eq!((c.group_size, c.prompts_per_iteration), (4, 8));
        assert_eq!((c.clip_low, c.clip_high, c.kl_coef), (0.2, 0.28, 0.0));
        assert_eq!(c.loss_agg, LossAgg::TokenMean);
        assert_eq!(c.advantage_norm, AdvantageNorm::MeanStd);
        assert!(c.dynamic_sampling && c.max_attempts == 2 && !c.dapo_filter);
        assert_eq!(c.reward, RewardKind::SoftSuccess);
        assert_eq!((c.progress_weight, c.progress_discount), (0.0, 0.7));

        let parsed: GrpoConfig = toml::from_str(
            "loss_agg = \"seq_mean_token_mean\"\nadvantage_norm = \"mean_only\"\n\
             [reward]\nkind = \"path_alignment\"\nw_succ = 10.0\nw_ndtw = 5.0\n",
        )
        .unwrap();
        assert_eq!(parsed.loss_agg, LossAgg::SeqMeanTokenMean);
        assert_eq!(parsed.advantage_norm, AdvantageNorm::MeanOnly);
        parsed.validate().unwrap();
        assert!(toml::from_str::<GrpoConfig>("clip_hihg = 0.3").is_err());
        let json = serde_json::to_string(&c).unwrap();
        assert_eq!(serde_json::from_str::<GrpoConfig>(&json).unwrap(), c);
    }

    #[test]
    fn config_validate_lists_every_problem() {
        let bad = GrpoConfig {
            group_size: 1,
            prompts_per_iteration: 0,
            clip_low: 1.0,
            clip_high: -0.1,
            kl_coef: f32::NAN,
            max_grad_norm: 0.0,
            lr: 0.0,
            max_attempts: 0,
            progress_weight: -0.5,
            progress_discount: 1.5,
            reward: RewardKind::PathAlignment {
                w_succ: 10.0,
                w_ndtw: 10.0,
            },
            ..GrpoConfig::default()
        };
        let Err(Error::InvalidConfig(msg)) = bad.validate() else {
            panic!("expected invalid config");
        };
        assert_eq!(msg.split("; ").count(), 11, "{msg}");
        for key in [
            "group_size",
            "prompts_per_iteration",
            "clip_low",
            "clip_high",
            "kl_coef",
            "max_grad_norm",
            "lr",
            "max_attempts",
            "progress_weight",
            "progress_discount",
            "w_succ + reward.w_ndtw",
        ] {
            assert!(msg.contains(key), "{key} missing from {msg}");
        }
        assert!(!msg.ends_with('.'));
    }

    #[test]
    fn rl_lr_is_constant_by_default_and_follows_the_cosine_when_asked() {
        let mut g = GrpoConfig {
            lr: 1e-3,
            ..GrpoConfig::default()
        };
        let constant: Vec<f64> = [1, 50, 100].iter().map(|&it| g.lr_at(it, 100)).collect();
        assert_close(&constant, &[1e-3, 1e-3, 1e-3], 1e-15);
        // min 1e-4: iteration 1 at the peak, the midpoint (t = 1/2) at (1e-3 + 1e-4) / 2, the last
        // at the floor; 5 iterations put t = 1/4 at it 2: 1e-4 + 9e-4 * (1 + cos(pi/4)) / 2.
        g.min_lr_ratio = 0.1;
        let got: Vec<f64> = (1..=5).map(|it| g.lr_at(it, 5)).collect();
        let quarter = 1e-4 + 9e-4 * (1.0 + std::f64::consts::FRAC_1_SQRT_2) / 2.0;
        let three_quarters = 1e-4 + 9e-4 * (1.0 - std::f64::consts::FRAC_1_SQRT_2) / 2.0;
        assert_close(&got, &[1e-3, quarter, 5.5e-4, three_quarters, 1e-4], 1e-15);
        // One iteration in all: the peak.
        assert_close(&[g.lr_at(1, 1)], &[1e-3], 1e-15);
        g.min_lr_ratio = 1.5;
        assert!(
            g.validate()
                .unwrap_err()
                .to_string()
                .contains("min_lr_ratio")
        );
    }
}
