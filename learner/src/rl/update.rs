//! The policy update of one RL iteration: the batch's trajectories become teacher-forced
//! sequences with their behaviour log-probs and advantages, and the clipped surrogate is
//! minimised for `ppo_epochs` passes over `mini_batches` shuffled mini-batches (verl's
//! `ppo_epochs` and `ppo_mini_batch_size`), one AdamW step per mini-batch with global-norm
//! clipping. With one pass and one mini-batch the ratio is 1 (pure on-policy policy
//! gradient); later mini-batches see a moved policy, and the clip bounds how far.

use anyhow::Result;
use burn::optim::ModuleOptimizer;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64Mcg;

use super::RolloutTurn;
use crate::grpo::{
    GrpoConfig, LossAgg, LossBatch, LossStats, clip_global_norm, per_token_tensor, policy_loss,
};
use crate::shards::{shard_ranges, sharded_gradients};
use policy::{Paradigm, Policy, PolicyConfig, Sequence, episode_sequences};

/// One trajectory ready for the loss: its sequences (frame indices into `frames`), and per
/// sequence its behaviour log-probs, loss weights (0 for forced tokens) and advantages, one
/// per action token.
pub(super) struct TrainItem {
    pub seqs: Vec<Sequence>,
    pub frames: Vec<Vec<u8>>,
    pub old: Vec<Vec<f32>>,
    pub keep: Vec<Vec<f32>>,
    pub adv: Vec<Vec<f32>>,
}

impl TrainItem {
    /// Builds a trajectory from its turns in order, with one advantage per turn (applied to
    /// each of its action tokens).
    pub fn new(
        pcfg: &PolicyConfig,
        instruction: &[u32],
        turns: &[&RolloutTurn],
        advantages: &[f32],
    ) -> Self {
        debug_assert_eq!(turns.len(), advantages.len());
        let tokens: Vec<Vec<u32>> = turns.iter().map(|t| t.tokens.clone()).collect();
        let seqs = episode_sequences(pcfg, instruction, &tokens);
        let weight = |f: &[bool]| -> Vec<f32> {
            f.iter()
                .map(|&forced| if forced { 0.0 } else { 1.0 })
                .collect()
        };
        let turn_adv = |t: &RolloutTurn, &a: &f32| vec![a; t.tokens.len()];
        // Multi-turn: one sequence holds every turn's tokens; single-turn: one per turn.
        let (old, keep, adv) = match pcfg.paradigm {
            Paradigm::MultiTurn => (
                vec![
                    turns
                        .iter()
                        .flat_map(|t| t.logprobs.iter().copied())
                        .collect(),
                ],
                vec![turns.iter().flat_map(|t| weight(&t.forced)).collect()],
                vec![
                    turns
                        .iter()
                        .zip(advantages)
                        .flat_map(|(t, a)| turn_adv(t, a))
                        .collect(),
                ],
            ),
            Paradigm::SingleTurn => (
                turns.iter().map(|t| t.logprobs.clone()).collect(),
                turns.iter().map(|t| weight(&t.forced)).collect(),
                turns
                    .iter()
                    .zip(advantages)
                    .map(|(t, a)| turn_adv(t, a))
                    .collect(),
            ),
        };
        Self {
            seqs,
            frames: turns.iter().map(|t| t.frame.clone()).collect(),
            old,
            keep,
            adv,
        }
    }

    /// Whether any of its loss-carrying tokens has a non-zero advantage.
    pub fn has_signal(&self) -> bool {
        self.adv
            .iter()
            .flatten()
            .zip(self.keep.iter().flatten())
            .any(|(a, &w)| w > 0.0 && a.abs() > 1e-6)
    }

    /// Action tokens that carry loss (the policy's own choices).
    pub fn valid_tokens(&self) -> usize {
        self.keep.iter().flatten().filter(|&&w| w > 0.0).count()
    }

    /// Sequences with at least one token that carries loss.
    pub fn valid_sequences(&self) -> usize {
        self.keep
            .iter()
            .filter(|k| k.iter().any(|&w| w > 0.0))
            .count()
    }
}

/// Means over the update's optimiser steps.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct UpdateStats {
    /// The learning rate the steps used.
    pub lr: f64,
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

/// What an update runs with besides the batch.
#[derive(Clone, Copy)]
pub(super) struct UpdateSettings<'u> {
    /// The GRPO numerics (clip, aggregation, epochs, mini-batches, KL weight).
    pub grpo: &'u GrpoConfig,
    /// The learning rate of this iteration.
    pub lr: f64,
    /// The rollouts' sampling temperature (log-probs are taken at it).
    pub temperature: f32,
    /// The frozen IL policy of the k3 KL term, when `kl_coef` > 0.
    pub reference: Option<&'u Policy>,
    /// Gradient shards (threads) per mini-batch.
    pub shards: usize,
}

/// Runs the update; returns the new policy. Skips it (0 steps) when no loss-carrying token has
/// a non-zero advantage: such a batch has no policy gradient, only weight decay. With
/// `kl_coef` > 0, `reference` (the frozen IL policy) gives the log-probs of the k3 KL term.
/// Each mini-batch's gradient is computed over `shards` shards of its trajectories
/// ([`crate::shards`]).
pub(super) fn update(
    mut policy: Policy,
    optim: &mut ModuleOptimizer,
    items: &[TrainItem],
    settings: &UpdateSettings,
    rng: &mut Pcg64Mcg,
) -> Result<(Policy, UpdateStats)> {
    let UpdateSettings {
        grpo: g,
        lr,
        temperature,
        reference,
        shards,
    } = *settings;
    let mut st = UpdateStats {
        lr,
        ..UpdateStats::default()
    };
    if !items.iter().any(TrainItem::has_signal) {
        return Ok((policy, st));
    }
    let lcfg = crate::grpo::LossConfig::of(g);
    let chunks = g.mini_batches.min(items.len()).max(1);
    let mut order: Vec<usize> = (0..items.len()).collect();
    for _ in 0..g.ppo_epochs {
        if g.mini_batches > 1 {
            order.shuffle(rng);
        }
        for c in 0..chunks {
            // Near-equal contiguous shares of the shuffled order.
            let part = &order[c * order.len() / chunks..(c + 1) * order.len() / chunks];
            // The loss's denominators over the whole mini-batch, so that shards add up to it.
            let valid: Vec<usize> = part.iter().map(|&i| items[i].valid_tokens()).collect();
            let total_tokens: usize = valid.iter().sum();
            let total_seqs: usize = part.iter().map(|&i| items[i].valid_sequences()).sum();
            let ranges = shard_ranges(&valid, shards);
            if ranges.is_empty() {
                return Err(crate::error::Error::NoValidTokens.into());
            }
            let first = st.steps == 0;
            let parts: Vec<&[usize]> = ranges.into_iter().map(|r| &part[r]).collect();
            let (mut grads, shard_stats) = sharded_gradients(&policy, parts, |p, idx| {
                let (mut seqs, mut frames, mut old, mut keep, mut adv) =
                    (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
                for &i in idx {
                    let it = &items[i];
                    let base = frames.len();
                    frames.extend(it.frames.iter().map(|f| f.as_slice()));
                    for s in &it.seqs {
                        let mut s = s.clone();
                        s.shift_frames(base);
                        seqs.push(s);
                    }
                    old.extend(it.old.iter().cloned());
                    keep.extend(it.keep.iter().cloned());
                    adv.extend(it.adv.iter().cloned());
                }
                let out = p.forward_sequence(&seqs, &frames)?;
                let entropy = first.then(|| {
                    let targets: usize = out.target_positions.iter().map(Vec::len).sum();
                    (crate::grpo::mean_entropy(&out, temperature), targets)
                });
                let ref_logp = match reference {
                    Some(r) if g.kl_coef > 0.0 => Some(
                        r.forward_sequence(&seqs, &frames)?
                            .per_sequence_log_probs(temperature),
                    ),
                    _ => None,
                };
                let mut batch =
                    LossBatch::from_output(&out, temperature, &old, &adv, ref_logp.as_deref())?;
                // Forced END_OF_TURN tokens were not the policy's choice: no loss on them.
                batch.mask = batch.mask * per_token_tensor(&out, &keep)?;
                let pl = policy_loss(&lcfg, batch)?;
                // This shard's share of the mini-batch's aggregation (policy_loss's docs); 1
                // exactly for a single shard, where the product is the loss itself.
                let share = match lcfg.agg {
                    LossAgg::TokenMean => pl.stats.valid_tokens as f32 / total_tokens as f32,
                    LossAgg::SeqMeanTokenMean => pl.stats.sequences as f32 / total_seqs as f32,
                };
                let loss = pl.loss.mul_scalar(share);
                let value = loss.clone().into_scalar::<f32>();
                Ok((loss, (value, pl.stats, entropy)))
            })?;
            let norm = clip_global_norm(&policy, &mut grads, g.max_grad_norm);
            let loss: f32 = shard_stats.iter().map(|(v, _, _)| v).sum();
            if !(loss.is_finite() && norm.is_finite()) {
                anyhow::bail!(
                    "non-finite training signal in mini-batch step {} (loss {loss}, gradient norm {norm}); training stopped before applying it",
                    st.steps
                );
            }
            policy = optim.step(lr, policy, grads);
            // Token-weighted means of the shards' diagnostics.
            let per_token = |f: fn(&LossStats) -> f32| -> f32 {
                let sum: f64 = shard_stats
                    .iter()
                    .map(|(_, s, _)| f64::from(f(s)) * s.valid_tokens as f64)
                    .sum();
                (sum / total_tokens as f64) as f32
            };
            if first {
                let (sum, n) = shard_stats
                    .iter()
                    .filter_map(|(_, _, e)| *e)
                    .fold((0f64, 0usize), |(s, n), (e, k)| {
                        (s + f64::from(e) * k as f64, n + k)
                    });
                st.entropy = if n == 0 { 0.0 } else { (sum / n as f64) as f32 };
            }
            st.steps += 1;
            st.loss += shard_stats.iter().map(|(v, _, _)| v).sum::<f32>();
            st.clip_frac_low += per_token(|s| s.clip_frac_low);
            st.clip_frac_high += per_token(|s| s.clip_frac_high);
            st.approx_kl += per_token(|s| s.approx_kl);
            st.grad_norm += norm;
            if shard_stats.iter().any(|(_, s, _)| s.ref_kl.is_some()) {
                *st.ref_kl.get_or_insert(0.0) += per_token(|s| s.ref_kl.unwrap_or(0.0));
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

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::{Module, ModuleVisitor, Param};
    use burn::optim::SgdConfig;
    use burn::tensor::{Device, Tensor};
    use rand::SeedableRng;

    use policy::actions::{END_OF_TURN, STOP};

    /// Six trajectories of 2-3 turns with mixed advantages, some forced END_OF_TURN tokens.
    fn items(pcfg: &PolicyConfig) -> Vec<TrainItem> {
        (0..6)
            .map(|e| {
                let turns: Vec<Vec<u32>> = (0..2 + e % 2)
                    .map(|t| {
                        if t == 1 + e % 2 {
                            vec![STOP]
                        } else {
                            vec![(e + t) as u32 % 6, (e * 3 + t) as u32 % 6, END_OF_TURN]
                        }
                    })
                    .collect();
                let instruction: Vec<u32> = (1..3 + e as u32).collect();
                let seqs = episode_sequences(pcfg, &instruction, &turns);
                let flat: Vec<u32> = turns.concat();
                let old = vec![
                    flat.iter()
                        .enumerate()
                        .map(|(i, _)| -0.5 - 0.1 * i as f32)
                        .collect(),
                ];
                let keep = vec![
                    flat.iter()
                        .map(|&t| {
                            if t == END_OF_TURN && e % 2 == 0 {
                                0.0
                            } else {
                                1.0
                            }
                        })
                        .collect(),
                ];
                let frames = (0..turns.len())
                    .map(|t| {
                        (0..pcfg.frame_bytes())
                            .map(|p| (p * 13 + e * 7 + t * 29) as u8)
                            .collect()
                    })
                    .collect();
                // Per-token advantages that differ along the trajectory, as the progress
                // credit makes them.
                let a = [1.2, -0.7, 0.4, -1.1, 0.9, -0.3][e];
                let adv = vec![(0..flat.len()).map(|i| a + 0.05 * i as f32).collect()];
                TrainItem {
                    seqs,
                    frames,
                    old,
                    keep,
                    adv,
                }
            })
            .collect()
    }

    struct Flat(Vec<f32>);

    impl ModuleVisitor for Flat {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let v = param
                .val()
                .into_data()
                .try_into_vec_as::<f32>()
                .expect("f32");
            self.0.extend(v);
        }
    }

    fn weights(p: &Policy) -> Vec<f32> {
        let mut f = Flat(Vec::new());
        p.visit(&mut f);
        f.0
    }

    #[test]
    fn sharded_update_matches_the_whole_batch() {
        let pcfg = PolicyConfig::tiny_for_tests();
        let device = Device::flex().autodiff();
        device.seed(3);
        let start = Policy::new(&pcfg, &device).expect("policy");
        let reference = start.valid();
        let items = items(&pcfg);
        for agg in [LossAgg::TokenMean, LossAgg::SeqMeanTokenMean] {
            let g = GrpoConfig {
                loss_agg: agg,
                kl_coef: 0.1,
                mini_batches: 2,
                ppo_epochs: 1,
                max_grad_norm: 1e9,
                ..GrpoConfig::default()
            };
            let run = |shards: usize| {
                let mut optim = SgdConfig::new().init();
                let mut rng = Pcg64Mcg::seed_from_u64(7);
                let settings = UpdateSettings {
                    grpo: &g,
                    lr: 0.5,
                    temperature: 1.0,
                    reference: Some(&reference),
                    shards,
                };
                let (p, st) =
                    update(start.clone(), &mut optim, &items, &settings, &mut rng).expect("update");
                (weights(&p), st)
            };
            let (w1, s1) = run(1);
            let moved = weights(&start)
                .iter()
                .zip(&w1)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(
                moved > 1e-3,
                "{agg:?}: the update moves the weights ({moved})"
            );
            for shards in [2, 3] {
                let (w, s) = run(shards);
                let dw = w1
                    .iter()
                    .zip(&w)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0f32, f32::max);
                assert!(dw < 1e-5, "{agg:?}, {shards} shards: max |Δw| {dw}");
                let close = |a: f32, b: f32| (a - b).abs() <= 1e-5 * (1.0 + a.abs());
                for (name, a, b) in [
                    ("loss", s1.loss, s.loss),
                    ("grad_norm", s1.grad_norm, s.grad_norm),
                    ("entropy", s1.entropy, s.entropy),
                    ("approx_kl", s1.approx_kl, s.approx_kl),
                    ("clip_frac_low", s1.clip_frac_low, s.clip_frac_low),
                    ("clip_frac_high", s1.clip_frac_high, s.clip_frac_high),
                    ("ref_kl", s1.ref_kl.expect("kl"), s.ref_kl.expect("kl")),
                ] {
                    assert!(close(a, b), "{agg:?}, {shards} shards: {name} {b} vs {a}");
                }
                assert_eq!(s.steps, s1.steps);
            }
        }
    }
}
