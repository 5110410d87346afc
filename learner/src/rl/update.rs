//! The policy update of one RL iteration: the batch's trajectories become teacher-forced
//! sequences with their behaviour log-probs and advantages, and the clipped surrogate is
//! minimised for `ppo_epochs` passes over `mini_batches` shuffled mini-batches (verl's
//! `ppo_epochs` and `ppo_mini_batch_size`), one AdamW step per mini-batch with global-norm
//! clipping. With one pass and one mini-batch the ratio is 1 (pure on-policy policy
//! gradient); later mini-batches see a moved policy, and the clip bounds how far.

use anyhow::Result;
use burn::optim::{GradientsParams, ModuleOptimizer};
use rand::seq::SliceRandom;
use rand_pcg::Pcg64Mcg;

use super::RolloutTurn;
use crate::grpo::{GrpoConfig, LossBatch, clip_global_norm, per_token_tensor, policy_loss};
use crate::policy::{Paradigm, Policy, PolicyConfig, Sequence, episode_sequences};

/// One trajectory ready for the loss: its sequences (frame indices into `frames`), and per
/// sequence its behaviour log-probs and loss weights (0 for forced tokens), one per action
/// token; its advantage applies to every token.
pub(super) struct TrainItem {
    pub seqs: Vec<Sequence>,
    pub frames: Vec<Vec<u8>>,
    pub old: Vec<Vec<f32>>,
    pub keep: Vec<Vec<f32>>,
    pub advantage: f32,
}

impl TrainItem {
    /// Builds a trajectory from its turns in order.
    pub fn new(
        pcfg: &PolicyConfig,
        instruction: &[u32],
        turns: &[&RolloutTurn],
        advantage: f32,
    ) -> Self {
        let tokens: Vec<Vec<u32>> = turns.iter().map(|t| t.tokens.clone()).collect();
        let seqs = episode_sequences(pcfg, instruction, &tokens);
        let weight = |f: &[bool]| -> Vec<f32> {
            f.iter()
                .map(|&forced| if forced { 0.0 } else { 1.0 })
                .collect()
        };
        // Multi-turn: one sequence holds every turn's tokens; single-turn: one per turn.
        let (old, keep) = match pcfg.paradigm {
            Paradigm::MultiTurn => (
                vec![
                    turns
                        .iter()
                        .flat_map(|t| t.logprobs.iter().copied())
                        .collect(),
                ],
                vec![turns.iter().flat_map(|t| weight(&t.forced)).collect()],
            ),
            Paradigm::SingleTurn => (
                turns.iter().map(|t| t.logprobs.clone()).collect(),
                turns.iter().map(|t| weight(&t.forced)).collect(),
            ),
        };
        Self {
            seqs,
            frames: turns.iter().map(|t| t.frame.clone()).collect(),
            old,
            keep,
            advantage,
        }
    }
}

/// Means over the update's optimiser steps.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct UpdateStats {
    pub steps: usize,
    pub loss: f32,
    pub clip_frac_low: f32,
    pub clip_frac_high: f32,
    pub approx_kl: f32,
    pub grad_norm: f32,
    /// Mean entropy of the action head over the batch's action positions, before the update.
    pub entropy: f32,
    /// Mean k3 KL to the reference (IL) policy, when `kl_coef` > 0.
    pub ref_kl: Option<f32>,
}

/// Runs the update; returns the new policy. Skips it (0 steps) when no trajectory carries a
/// non-zero advantage: such a batch has no policy gradient, only weight decay. With
/// `kl_coef` > 0, `reference` (the frozen IL policy) gives the log-probs of the k3 KL term.
#[allow(clippy::too_many_arguments)]
pub(super) fn update(
    mut policy: Policy,
    optim: &mut ModuleOptimizer,
    items: &[TrainItem],
    g: &GrpoConfig,
    lr: f64,
    temperature: f32,
    reference: Option<&Policy>,
    rng: &mut Pcg64Mcg,
) -> Result<(Policy, UpdateStats)> {
    let mut st = UpdateStats::default();
    if !items.iter().any(|i| i.advantage.abs() > 1e-6) {
        return Ok((policy, st));
    }
    let lcfg = g.loss_config();
    let chunks = g.mini_batches.min(items.len()).max(1);
    let mut order: Vec<usize> = (0..items.len()).collect();
    for _ in 0..g.ppo_epochs {
        if g.mini_batches > 1 {
            order.shuffle(rng);
        }
        for c in 0..chunks {
            // Near-equal contiguous shares of the shuffled order.
            let part = &order[c * order.len() / chunks..(c + 1) * order.len() / chunks];
            let (mut seqs, mut frames, mut old, mut keep, mut adv) =
                (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
            for &i in part {
                let it = &items[i];
                let base = frames.len();
                frames.extend(it.frames.iter().map(|f| f.as_slice()));
                for s in &it.seqs {
                    let mut s = s.clone();
                    s.shift_frames(base);
                    seqs.push(s);
                    adv.push(it.advantage);
                }
                old.extend(it.old.iter().cloned());
                keep.extend(it.keep.iter().cloned());
            }
            let out = policy.forward_sequence(&seqs, &frames)?;
            if st.steps == 0 {
                st.entropy = crate::grpo::mean_entropy(&out, temperature);
            }
            let ref_logp = match reference {
                Some(r) if g.kl_coef > 0.0 => Some(
                    r.forward_sequence(&seqs, &frames)?
                        .per_sequence_log_probs(temperature),
                ),
                _ => None,
            };
            let mut batch =
                LossBatch::from_output(&out, temperature, &old, adv, ref_logp.as_deref())?;
            // Forced END_OF_TURN tokens were not the policy's choice: no loss on them.
            batch.mask = batch.mask * per_token_tensor(&out, &keep)?;
            let pl = policy_loss(&lcfg, batch)?;
            let loss = pl.loss.clone().into_scalar::<f32>();
            let mut grads = GradientsParams::from_grads(pl.loss.backward(), &policy);
            let norm = clip_global_norm(&policy, &mut grads, g.max_grad_norm);
            if norm.is_finite() {
                policy = optim.step(lr, policy, grads);
            } else {
                tracing::warn!("non-finite gradient norm; step skipped");
            }
            st.steps += 1;
            st.loss += loss;
            st.clip_frac_low += pl.stats.clip_frac_low;
            st.clip_frac_high += pl.stats.clip_frac_high;
            st.approx_kl += pl.stats.approx_kl;
            st.grad_norm += norm;
            if let Some(k) = pl.stats.ref_kl {
                *st.ref_kl.get_or_insert(0.0) += k;
            }
        }
    }
    let n = st.steps.max(1) as f32;
    st.loss /= n;
    st.clip_frac_low /= n;
    st.clip_frac_high /= n;
    st.approx_kl /= n;
    st.grad_norm /= n;
    if let Some(k) = st.ref_kl.as_mut() {
        *k /= n;
    }
    Ok((policy, st))
}
