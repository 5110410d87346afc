//! GRPO numerics: group advantages, ActiveVLN's dynamic sampling (and DAPO's filter), the
//! asymmetric clipped surrogate loss with optional k3 KL and global-norm gradient clipping, as
//! [`GrpoConfig`] (the run contract's `[rl.grpo]`) sets them.
//!
//! The RL loop (actors, batching, optimiser steps) lives elsewhere; this module only computes.
//! Every formula follows verl (`core_algos.py`) unless a comment says otherwise.
//!
//! # One iteration
//!
//! 1. Roll out `group_size` trajectories per prompt; drive re-rolls with [`GroupSampler`]
//!    (and optionally [`DapoFilter`]).
//! 2. Score each trajectory with [`run_contract::reward::RewardKind::reward`] and turn the scores into
//!    advantages with [`group_advantages`] (one scalar per trajectory); optionally add a
//!    turn-level progress credit ([`progress`]), off by default.
//! 3. Teacher-force the batch with [`crate::Policy::forward_sequence`], build a [`LossBatch`]
//!    (behaviour log-probs recorded by the actor, at the same sampling temperature) and call
//!    [`policy_loss`]; the trajectory's advantage is broadcast to every action token (plus its
//!    turn's credit, when on), and observation and instruction positions carry no loss
//!    (mask 0).
//! 4. `backward`, [`clip_global_norm`], optimiser step.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::activation::log_softmax;
use burn::tensor::{Tensor, TensorData};

use crate::error::{Error, Result};
use policy::SequenceOutput;
pub use run_contract::grpo::{AdvantageNorm, GrpoConfig, LossAgg};

/// Added to the group std before dividing (verl's `epsilon`, 1e-6).
pub const ADV_EPS: f64 = 1e-6;

/// `logπ − logπ_old` is clamped to `±LOG_RATIO_CLAMP` before `exp` (verl: 20).
pub const LOG_RATIO_CLAMP: f32 = 20.0;

/// The k3 KL estimate is clamped to `±K3_CLAMP` (verl: 10).
pub const K3_CLAMP: f32 = 10.0;

// ---------------------------------------------------------------------------------------------
// Advantages
// ---------------------------------------------------------------------------------------------

/// The mean and std used to normalise one group (after verl's single-member rule).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroupStats {
    /// μ_g.
    pub mean: f64,
    /// σ_g, unbiased (N−1).
    pub std: f64,
}

/// verl's group statistics: for two or more members, the mean and the unbiased std
/// (`torch.std`, N−1); for a single member, `μ = 0, σ = 1`, so its advantage is
/// `R / (1 + 1e-6)` under [`AdvantageNorm::MeanStd`] and `R` under
/// [`AdvantageNorm::MeanOnly`] — *not* 0. An empty group gives `μ = 0, σ = 1`.
pub fn group_stats(rewards: &[f64]) -> GroupStats {
    let n = rewards.len();
    if n < 2 {
        return GroupStats {
            mean: 0.0,
            std: 1.0,
        };
    }
    let mean = rewards.iter().sum::<f64>() / n as f64;
    let var = rewards.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    GroupStats {
        mean,
        std: var.sqrt(),
    }
}

/// The population std (N; numpy's `np.std`), as DAPO's filter uses.
pub fn population_std(values: &[f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt()
}

/// The formula of an [`AdvantageNorm`] (the setting lives in the run contract, the numerics
/// here).
pub trait Normalise {
    /// `v` normalised by a group's statistics: `(v − μ) / (σ + 1e-6)` or `v − μ`.
    fn apply(self, v: f64, s: GroupStats) -> f64;
}

impl Normalise for AdvantageNorm {
    fn apply(self, v: f64, s: GroupStats) -> f64 {
        match self {
            Self::MeanStd => (v - s.mean) / (s.std + ADV_EPS),
            Self::MeanOnly => v - s.mean,
        }
    }
}

/// Advantages of one group's trajectories (see [`group_stats`] and [`AdvantageNorm`]).
/// All-equal rewards give all zeros (a zero numerator over `0 + 1e-6`).
pub fn group_advantages(rewards: &[f64], norm: AdvantageNorm) -> Vec<f64> {
    let s = group_stats(rewards);
    rewards.iter().map(|&r| norm.apply(r, s)).collect()
}

/// Advantages for a flat batch laid out group after group (`group_size` consecutive
/// trajectories per prompt).
pub fn batch_advantages(
    rewards: &[f64],
    group_size: usize,
    norm: AdvantageNorm,
) -> Result<Vec<f64>> {
    if group_size == 0 || !rewards.len().is_multiple_of(group_size) {
        return Err(Error::GroupLayout {
            len: rewards.len(),
            group_size,
        });
    }
    Ok(rewards
        .chunks(group_size)
        .flat_map(|g| group_advantages(g, norm))
        .collect())
}

// ---------------------------------------------------------------------------------------------
// Dynamic sampling (ActiveVLN) and DAPO's filter
// ---------------------------------------------------------------------------------------------

/// What to do with a group after a rollout of it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GroupDecision {
    /// Keep this rollout of the group.
    Accept,
    /// Discard it and roll the whole group again.
    Reroll,
}

/// Where a group stands in a [`GroupSampler`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GroupStatus {
    /// Needs a (first or repeated) rollout.
    Pending,
    /// Accepted; `success` says whether any member succeeded.
    Accepted {
        /// Whether the accepted rollout has a successful member.
        success: bool,
    },
}

/// ActiveVLN's "dynamic sampling": a group with no successful member is re-rolled whole,
/// replacing the failed rollout, until it has a success or has been rolled `max_attempts` times
/// in all (the first rollout included); a group that still fails is kept (its advantages are
/// all 0 under GRPO, so it contributes no policy gradient).
///
/// `max_attempts = 1` turns dynamic sampling off.
///
/// Attempts counting: the paper says "at most 2 attempts"; the released code
/// (`parallel_env_vlnce.py`, `max_sample_attempts: 2`) runs its re-roll loop up to 2 times
/// *after* the first rollout, i.e. up to 3 rollouts in all. To reproduce the released code set
/// `max_attempts = 3` here.
///
/// Drive it as: roll every group in [`Self::pending`], [`Self::report`] each one, repeat until
/// [`Self::is_done`].
#[derive(Clone, Debug)]
pub struct GroupSampler {
    max_attempts: usize,
    attempts: Vec<usize>,
    status: Vec<GroupStatus>,
}

/// Counts from a [`GroupSampler`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SamplerSummary {
    /// Groups in the batch.
    pub groups: usize,
    /// Re-rolls ordered (rollouts beyond each group's first).
    pub rerolls: usize,
    /// Groups accepted without any success after their last attempt.
    pub still_failed: usize,
    /// Rollouts per group so far.
    pub attempts: Vec<usize>,
}

impl GroupSampler {
    /// A sampler for `groups` groups, each rolled at most `max_attempts` times (≥ 1).
    pub fn new(groups: usize, max_attempts: usize) -> Result<Self> {
        if max_attempts == 0 {
            return Err(Error::InvalidConfig(
                "max_attempts must be at least 1".to_owned(),
            ));
        }
        Ok(Self {
            max_attempts,
            attempts: vec![0; groups],
            status: vec![GroupStatus::Pending; groups],
        })
    }

    /// Groups that need a rollout now, in order.
    pub fn pending(&self) -> Vec<usize> {
        (0..self.status.len())
            .filter(|&g| self.status[g] == GroupStatus::Pending)
            .collect()
    }

    /// Records a finished rollout of `group` (`any_success`: some member succeeded) and says
    /// whether to keep it or roll the group again.
    pub fn report(&mut self, group: usize, any_success: bool) -> Result<GroupDecision> {
        let count = self.status.len();
        let status = self
            .status
            .get_mut(group)
            .ok_or(Error::GroupIndex { group, count })?;
        if *status != GroupStatus::Pending {
            return Err(Error::GroupAlreadyAccepted(group));
        }
        self.attempts[group] += 1;
        if any_success || self.attempts[group] >= self.max_attempts {
            *status = GroupStatus::Accepted {
                success: any_success,
            };
            Ok(GroupDecision::Accept)
        } else {
            Ok(GroupDecision::Reroll)
        }
    }

    /// Whether every group has been accepted.
    pub fn is_done(&self) -> bool {
        !self.status.contains(&GroupStatus::Pending)
    }

    /// The status of `group`.
    pub fn status(&self, group: usize) -> Option<GroupStatus> {
        self.status.get(group).copied()
    }

    /// Rollouts of `group` so far.
    pub fn attempts(&self, group: usize) -> Option<usize> {
        self.attempts.get(group).copied()
    }

    /// Re-roll and failure counts.
    pub fn summary(&self) -> SamplerSummary {
        SamplerSummary {
            groups: self.status.len(),
            rerolls: self.attempts.iter().map(|a| a.saturating_sub(1)).sum(),
            still_failed: self
                .status
                .iter()
                .filter(|s| **s == GroupStatus::Accepted { success: false })
                .count(),
            attempts: self.attempts.clone(),
        }
    }
}

/// DAPO's keep rule (verl `filter_groups`): keep a group iff its scores' population std
/// (`np.std`) is above 0 or it has a single member. Computed exactly as "not all equal", so
/// float residue in the mean cannot keep an all-equal group.
pub fn dapo_keep(rewards: &[f64]) -> bool {
    match rewards {
        [] => false,
        [_] => true,
        [first, rest @ ..] => rest.iter().any(|r| r != first),
    }
}

/// What [`DapoFilter::offer`] did with a group.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DapoVerdict {
    /// Kept for training.
    Keep,
    /// Dropped: every member has the same score (no learning signal).
    ZeroVariance,
    /// Informative, but the batch already holds the target number of groups (verl truncates
    /// the batch to `train_batch_size`).
    Surplus,
}

/// Whether the batch is ready after a generation round.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DapoStatus {
    /// `target_groups` groups kept: train on them.
    Full,
    /// Generate another round.
    NeedMore,
}

/// DAPO dynamic sampling (optional; off in ActiveVLN): generate rounds of groups, keep the
/// informative ones ([`dapo_keep`]) until `target_groups` are kept, and fail once
/// `max_rounds` rounds have not been enough (`0` = unlimited), as verl's
/// `max_num_gen_batches`.
#[derive(Clone, Debug)]
pub struct DapoFilter {
    target_groups: usize,
    max_rounds: usize,
    rounds: usize,
    kept: usize,
    dropped: usize,
    surplus: usize,
}

impl DapoFilter {
    /// A filter that fills `target_groups` (≥ 1) groups in at most `max_rounds` rounds
    /// (0 = unlimited).
    pub fn new(target_groups: usize, max_rounds: usize) -> Result<Self> {
        if target_groups == 0 {
            return Err(Error::InvalidConfig(
                "target_groups must be at least 1".to_owned(),
            ));
        }
        Ok(Self {
            target_groups,
            max_rounds,
            rounds: 0,
            kept: 0,
            dropped: 0,
            surplus: 0,
        })
    }

    /// Offers one group's scores; the caller keeps the group iff the verdict is
    /// [`DapoVerdict::Keep`].
    pub fn offer(&mut self, rewards: &[f64]) -> Result<DapoVerdict> {
        if rewards.is_empty() {
            return Err(Error::EmptyGroup);
        }
        Ok(if !dapo_keep(rewards) {
            self.dropped += 1;
            DapoVerdict::ZeroVariance
        } else if self.kept >= self.target_groups {
            self.surplus += 1;
            DapoVerdict::Surplus
        } else {
            self.kept += 1;
            DapoVerdict::Keep
        })
    }

    /// Ends a generation round: [`DapoStatus::Full`] once enough groups are kept, otherwise
    /// [`DapoStatus::NeedMore`], or [`Error::DapoRoundsExceeded`] when this was the last
    /// allowed round.
    pub fn end_round(&mut self) -> Result<DapoStatus> {
        self.rounds += 1;
        if self.kept >= self.target_groups {
            Ok(DapoStatus::Full)
        } else if self.max_rounds > 0 && self.rounds >= self.max_rounds {
            Err(Error::DapoRoundsExceeded {
                rounds: self.rounds,
                kept: self.kept,
                target: self.target_groups,
            })
        } else {
            Ok(DapoStatus::NeedMore)
        }
    }

    /// Groups kept so far.
    pub fn kept(&self) -> usize {
        self.kept
    }

    /// Groups dropped for zero variance so far.
    pub fn dropped(&self) -> usize {
        self.dropped
    }

    /// Informative groups turned away because the batch was full.
    pub fn surplus(&self) -> usize {
        self.surplus
    }

    /// Rounds ended so far.
    pub fn rounds(&self) -> usize {
        self.rounds
    }

    /// Whether `target_groups` groups are kept.
    pub fn is_full(&self) -> bool {
        self.kept >= self.target_groups
    }
}

// ---------------------------------------------------------------------------------------------
// Loss
// ---------------------------------------------------------------------------------------------

/// The loss hyper-parameters (from [`LossConfig::of`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossConfig {
    /// Lower clip: the ratio is clipped below at `1 − clip_low`.
    pub clip_low: f32,
    /// Upper clip: the ratio is clipped above at `1 + clip_high`.
    pub clip_high: f32,
    /// Weight of the k3 KL to the reference policy (0 = no KL term).
    pub kl_coef: f32,
    /// Aggregation of per-token losses.
    pub agg: LossAgg,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self::of(&GrpoConfig::default())
    }
}

impl LossConfig {
    /// The loss hyper-parameters of a GRPO config.
    pub fn of(g: &GrpoConfig) -> Self {
        Self {
            clip_low: g.clip_low,
            clip_high: g.clip_high,
            kl_coef: g.kl_coef,
            agg: g.loss_agg,
        }
    }
}

/// One batch's inputs to [`policy_loss`], all `[batch, positions]`.
#[derive(Clone, Debug)]
pub struct LossBatch {
    /// Current log-probs of the taken tokens (carries the gradient), e.g.
    /// [`SequenceOutput::target_log_probs`].
    pub logp: Tensor<2>,
    /// Behaviour log-probs recorded by the actor; treated as constants.
    pub old_logp: Tensor<2>,
    /// The advantage of every action token (its trajectory's, broadcast, plus its turn's
    /// progress credit when that is on); constants, ignored where the mask is 0.
    pub advantages: Tensor<2>,
    /// 1 on action-token positions, 0 elsewhere (observation, instruction, padding).
    pub mask: Tensor<2>,
    /// Reference-policy log-probs for the KL term; constants. Ignored when `kl_coef` is 0.
    pub ref_logp: Option<Tensor<2>>,
}

impl LossBatch {
    /// Builds a batch from a forward pass: current log-probs at `temperature` (must match
    /// the actor's sampling temperature, as the behaviour log-probs were recorded there),
    /// and per-sequence, per-action-token `old_logp` / `advantages` / `ref_logp` in
    /// [`SequenceOutput::per_sequence_log_probs`] order.
    pub fn from_output(
        out: &SequenceOutput,
        temperature: f32,
        old_logp: &[Vec<f32>],
        advantages: &[Vec<f32>],
        ref_logp: Option<&[Vec<f32>]>,
    ) -> Result<Self> {
        Ok(Self {
            logp: out.target_log_probs(temperature),
            old_logp: per_token_tensor(out, old_logp)?,
            advantages: per_token_tensor(out, advantages)?,
            mask: out.mask.clone(),
            ref_logp: ref_logp.map(|r| per_token_tensor(out, r)).transpose()?,
        })
    }
}

/// Places per-sequence, per-action-token values at their positions of a `[batch, positions]`
/// tensor (zeros elsewhere) on the output's device; counts must match
/// [`SequenceOutput::target_positions`].
pub fn per_token_tensor(out: &SequenceOutput, values: &[Vec<f32>]) -> Result<Tensor<2>> {
    let [b, t, _] = out.logits.dims();
    if values.len() != b {
        return Err(Error::BatchSize {
            got: values.len(),
            expected: b,
        });
    }
    let mut flat = vec![0f32; b * t];
    for (bi, (ps, vs)) in out.target_positions.iter().zip(values).enumerate() {
        if ps.len() != vs.len() {
            return Err(Error::TokenCount {
                sequence: bi,
                got: vs.len(),
                expected: ps.len(),
            });
        }
        for (&p, &v) in ps.iter().zip(vs) {
            flat[bi * t + p] = v;
        }
    }
    Ok(Tensor::from_data(
        TensorData::new(flat, [b, t]),
        &out.logits.device(),
    ))
}

/// Diagnostics of one [`policy_loss`] call, over valid tokens.
#[derive(Default, Clone, Copy, Debug, PartialEq)]
pub struct LossStats {
    /// The clipped-surrogate part of the loss.
    pub pg_loss: f32,
    /// `kl_coef ·` the aggregated k3 (0 without a KL term).
    pub kl_loss: f32,
    /// Share of tokens clipped at `1 − clip_low` (negative advantage, ratio below it: no
    /// gradient).
    pub clip_frac_low: f32,
    /// Share of tokens clipped at `1 + clip_high` (positive advantage, ratio above it: no
    /// gradient).
    pub clip_frac_high: f32,
    /// Mean of `logπ_old − logπ` (verl's `ppo_kl`, the k1 estimate of KL(π_old ‖ π)).
    pub approx_kl: f32,
    /// Mean of `π / π_old`.
    pub mean_ratio: f32,
    /// Mean k3 KL to the reference policy, when one was given.
    pub ref_kl: Option<f32>,
    /// Valid (action) tokens in the batch.
    pub valid_tokens: usize,
    /// Sequences with at least one valid token.
    pub sequences: usize,
}

/// The loss tensor (scalar, `[1]`) and its diagnostics.
#[derive(Clone, Debug)]
pub struct PolicyLoss {
    /// The scalar to call `backward` on.
    pub loss: Tensor<1>,
    /// Diagnostics (detached).
    pub stats: LossStats,
}

/// The GRPO/DAPO clipped surrogate loss, aggregated by `cfg.agg`:
///
/// ```text
/// r_t   = exp(clamp(logπ − logπ_old, −20, 20))
/// L_t   = −min(r_t·A, clip(r_t, 1 − clip_low, 1 + clip_high)·A)
///       + kl_coef · clamp(exp(ref − logπ) − (ref − logπ) − 1, −10, 10)
/// ```
///
/// Only positions with mask 1 count: changing `logp` anywhere else changes neither the loss
/// nor its gradient. When the gradient is split into micro-batches, scale each call's loss by
/// its share of the batch (`valid_tokens / total` for token-mean, `sequences / total` for
/// seq-mean-token-mean) to get the full-batch gradient.
pub fn policy_loss(cfg: &LossConfig, batch: LossBatch) -> Result<PolicyLoss> {
    let [b, t] = batch.logp.dims();
    for (name, dims) in [
        ("old_logp", batch.old_logp.dims()),
        ("advantages", batch.advantages.dims()),
        ("mask", batch.mask.dims()),
    ]
    .into_iter()
    .chain(batch.ref_logp.as_ref().map(|r| ("ref_logp", r.dims())))
    {
        if dims != [b, t] {
            return Err(Error::ShapeMismatch {
                name,
                got: dims.to_vec(),
                expected: vec![b, t],
            });
        }
    }
    let device = batch.logp.device();
    let mask_host = read(batch.mask.clone());
    // Per-position weights: mask / denominator of the chosen aggregation.
    let counts: Vec<usize> = (0..b)
        .map(|bi| {
            mask_host[bi * t..(bi + 1) * t]
                .iter()
                .filter(|&&m| m > 0.0)
                .count()
        })
        .collect();
    let valid_tokens: usize = counts.iter().sum();
    let sequences = counts.iter().filter(|&&c| c > 0).count();
    if valid_tokens == 0 {
        return Err(Error::NoValidTokens);
    }
    let mut weights = vec![0f32; b * t];
    for bi in 0..b {
        let w = match cfg.agg {
            LossAgg::TokenMean => 1.0 / valid_tokens as f64,
            LossAgg::SeqMeanTokenMean if counts[bi] > 0 => {
                1.0 / (counts[bi] as f64 * sequences as f64)
            }
            LossAgg::SeqMeanTokenMean => 0.0,
        } as f32;
        for p in 0..t {
            if mask_host[bi * t + p] > 0.0 {
                weights[bi * t + p] = w;
            }
        }
    }
    let weights = Tensor::<2>::from_data(TensorData::new(weights, [b, t]), &device);
    let adv_host = read(batch.advantages.clone());
    let adv = batch.advantages.detach();

    let logp = batch.logp;
    let old = batch.old_logp.detach();
    let ratio = (logp.clone() - old.clone())
        .clamp(-LOG_RATIO_CLAMP, LOG_RATIO_CLAMP)
        .exp();
    let unclipped = ratio.clone() * adv.clone();
    let clipped = ratio.clone().clamp(1.0 - cfg.clip_low, 1.0 + cfg.clip_high) * adv.clone();
    let pg = unclipped.min_pair(clipped).neg();
    let pg_loss = (pg * weights.clone()).sum();

    let (loss, kl_loss, ref_kl) = match batch.ref_logp {
        Some(r) if cfg.kl_coef != 0.0 => {
            let k3 = k3_kl(logp.clone(), r.detach());
            let agg = (k3.clone() * weights.clone()).sum();
            let ref_kl = masked_mean(&read(k3), &mask_host);
            let kl = agg.mul_scalar(cfg.kl_coef);
            let kl_value = read(kl.clone())[0];
            (pg_loss.clone() + kl, kl_value, Some(ref_kl))
        }
        Some(r) => {
            let ref_kl = masked_mean(&read(k3_kl(logp.clone().detach(), r.detach())), &mask_host);
            (pg_loss.clone(), 0.0, Some(ref_kl))
        }
        None => (pg_loss.clone(), 0.0, None),
    };

    let ratio_h = read(ratio);
    let logp_h = read(logp.detach());
    let old_h = read(old);
    let (mut low, mut high, mut kl1, mut rsum) = (0usize, 0usize, 0f64, 0f64);
    for bi in 0..b {
        for p in 0..t {
            let i = bi * t + p;
            if mask_host[i] <= 0.0 {
                continue;
            }
            let (a, r) = (adv_host[i], ratio_h[i]);
            if a < 0.0 && r < 1.0 - cfg.clip_low {
                low += 1;
            }
            if a > 0.0 && r > 1.0 + cfg.clip_high {
                high += 1;
            }
            kl1 += f64::from(old_h[i] - logp_h[i]);
            rsum += f64::from(r);
        }
    }
    let n = valid_tokens as f64;
    let stats = LossStats {
        pg_loss: read(pg_loss)[0],
        kl_loss,
        clip_frac_low: (low as f64 / n) as f32,
        clip_frac_high: (high as f64 / n) as f32,
        approx_kl: (kl1 / n) as f32,
        mean_ratio: (rsum / n) as f32,
        ref_kl,
        valid_tokens,
        sequences,
    };
    Ok(PolicyLoss { loss, stats })
}

/// verl's `low_var_kl` (k3) per position: `clamp(exp(ref − logp) − (ref − logp) − 1, ±10)`.
pub fn k3_kl(logp: Tensor<2>, ref_logp: Tensor<2>) -> Tensor<2> {
    let d = ref_logp - logp;
    (d.clone().exp() - d)
        .sub_scalar(1.0)
        .clamp(-K3_CLAMP, K3_CLAMP)
}

/// Mean entropy (nats) of the action distribution at `temperature` over the valid positions;
/// a detached diagnostic (0 when there are none).
pub fn mean_entropy(out: &SequenceOutput, temperature: f32) -> f32 {
    let logits = out.logits.clone().detach();
    let logits = if temperature > 0.0 && temperature != 1.0 {
        logits.div_scalar(temperature)
    } else {
        logits
    };
    let logp = log_softmax(logits, 2);
    let ent = (logp.clone().exp() * logp).sum_dim(2).neg();
    let [b, t, _] = out.logits.dims();
    masked_mean(&read(ent.reshape([b, t])), &read(out.mask.clone()))
}

fn masked_mean(values: &[f32], mask: &[f32]) -> f32 {
    let (mut s, mut n) = (0f64, 0usize);
    for (v, m) in values.iter().zip(mask) {
        if *m > 0.0 {
            s += f64::from(*v);
            n += 1;
        }
    }
    if n == 0 { 0.0 } else { (s / n as f64) as f32 }
}

fn read<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("float tensor reads back as f32")
}

// ---------------------------------------------------------------------------------------------
// Global-norm gradient clipping
// ---------------------------------------------------------------------------------------------

struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    sum: f64,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            self.sum += f64::from(read(g.square().sum())[0]);
        }
    }
}

struct Scale<'a> {
    grads: &'a mut GradientsParams,
    factor: f32,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register(param.id, g.mul_scalar(self.factor));
        }
    }
}

/// Clips gradients by their *global* L2 norm over every float parameter of `module`, as
/// `torch.nn.utils.clip_grad_norm_`: when `‖g‖ > max_norm` every gradient is multiplied by
/// the same `max_norm / (‖g‖ + 1e-6)`. Returns the pre-clip global norm.
///
/// burn's `GradientClippingConfig::Norm` clips each tensor by its own norm instead, which
/// changes the update's direction; do not use it for this. A non-finite norm leaves the
/// gradients untouched; the caller should skip that step.
pub fn clip_global_norm<M: Module>(module: &M, grads: &mut GradientsParams, max_norm: f32) -> f32 {
    let mut sq = SquaredNorm { grads, sum: 0.0 };
    module.visit(&mut sq);
    let norm = sq.sum.sqrt();
    if norm.is_finite() && norm > f64::from(max_norm) {
        let factor = (f64::from(max_norm) / (norm + 1e-6)) as f32;
        module.visit(&mut Scale { grads, factor });
    }
    norm as f32
}

impl GroupSampler {
    /// The sampler of one iteration under `g` (`max_attempts` 1 when dynamic sampling is off).
    pub fn for_iteration(g: &GrpoConfig) -> Result<Self> {
        let attempts = if g.dynamic_sampling {
            g.max_attempts
        } else {
            1
        };
        Self::new(g.prompts_per_iteration, attempts)
    }
}

impl DapoFilter {
    /// The filter of one iteration under `g`, when it is on.
    pub fn for_iteration(g: &GrpoConfig) -> Result<Option<Self>> {
        if g.dapo_filter {
            Self::new(g.prompts_per_iteration, g.dapo_max_rounds).map(Some)
        } else {
            Ok(None)
        }
    }
}

pub mod progress;

#[cfg(test)]
mod tests;
