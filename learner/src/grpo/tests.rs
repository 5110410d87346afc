//! GRPO tests: every number below is computed by hand in the comments (advantages, clipped
//! losses and their gradients, aggregations, k3, sampler accounting, global-norm clipping).

use super::*;
use burn::grad_clipping::GradientClippingConfig;
use burn::tensor::Device;
use policy::actions::{END_OF_TURN, FORWARD_25, LEFT_30, STOP};
use policy::{Policy, PolicyConfig, Sequence};

fn dev() -> Device {
    Device::flex().autodiff()
}

fn assert_close(got: &[f64], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < tol, "got {got:?}, want {want:?}");
    }
}

fn assert_close32(got: &[f32], want: &[f32], tol: f32) {
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < tol, "got {got:?}, want {want:?}");
    }
}

fn t2(rows: &[&[f32]]) -> Tensor<2> {
    let (b, t) = (rows.len(), rows[0].len());
    let flat: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
    Tensor::from_data(TensorData::new(flat, [b, t]), &dev())
}

/// One advantage per sequence broadcast over its `t` positions, as GRPO's trajectory
/// advantage is.
fn per_seq(advantages: &[f32], t: usize) -> Tensor<2> {
    let rows: Vec<Vec<f32>> = advantages.iter().map(|&a| vec![a; t]).collect();
    let refs: Vec<&[f32]> = rows.iter().map(Vec::as_slice).collect();
    t2(&refs)
}

/// A leaf `logp` tensor that tracks gradients.
fn leaf(rows: &[&[f32]]) -> Tensor<2> {
    t2(rows).require_grad()
}

fn loss_and_grad(cfg: &LossConfig, batch: LossBatch) -> (f32, Vec<f32>, LossStats) {
    let logp = batch.logp.clone();
    let out = policy_loss(cfg, batch).unwrap();
    let value = read(out.loss.clone())[0];
    let grads = out.loss.backward();
    let g = logp.grad(&grads).map(read).unwrap_or_default();
    (value, g, out.stats)
}

// ----- advantages -----

#[test]
fn advantages_hand_case() {
    // R = [15, 0, 7.5, 0]: μ = 22.5 / 4 = 5.625.
    // Deviations 9.375, −5.625, 1.875, −5.625; squares 87.890625, 31.640625, 3.515625,
    // 31.640625, sum 154.6875; unbiased var = 154.6875 / 3 = 51.5625; σ = 7.1807033.
    // A = dev / (σ + 1e-6) = 1.3055822, −0.7833493, 0.2611164, −0.7833493.
    let r = [15.0, 0.0, 7.5, 0.0];
    let s = group_stats(&r);
    assert!((s.mean - 5.625).abs() < 1e-12);
    assert!((s.std - 51.5625f64.sqrt()).abs() < 1e-12);
    assert!((s.std - 7.180_703_3).abs() < 1e-6);
    let a = group_advantages(&r, AdvantageNorm::MeanStd);
    assert_close(
        &a,
        &[1.305_582_2, -0.783_349_3, 0.261_116_4, -0.783_349_3],
        1e-6,
    );
    // Population std would give σ = sqrt(154.6875 / 4) = 6.2186 and A_0 = 1.5076: not us.
    assert!((a[0] - 9.375 / 6.218_671).abs() > 0.1);
}

#[test]
fn advantages_dr_grpo_is_mean_only() {
    // A = R − μ = [15 − 5.625, −5.625, 7.5 − 5.625, −5.625].
    let a = group_advantages(&[15.0, 0.0, 7.5, 0.0], AdvantageNorm::MeanOnly);
    assert_close(&a, &[9.375, -5.625, 1.875, -5.625], 1e-12);
}

#[test]
fn advantages_all_equal_are_zero() {
    for norm in [AdvantageNorm::MeanStd, AdvantageNorm::MeanOnly] {
        // μ = 7.5 exactly, every deviation 0, 0 / (0 + 1e-6) = 0.
        assert_eq!(group_advantages(&[7.5; 4], norm), vec![0.0; 4]);
        assert_eq!(group_advantages(&[0.0; 4], norm), vec![0.0; 4]);
    }
}

#[test]
fn advantages_group_of_one_follow_verl() {
    // verl: a single-member group gets μ = 0, σ = 1, so A = (15 − 0) / (1 + 1e-6)
    // = 14.999985 (mean-std) and A = 15 (mean-only); not 0.
    let a = group_advantages(&[15.0], AdvantageNorm::MeanStd);
    assert_close(&a, &[14.999_985_000_015], 1e-9);
    assert_eq!(
        group_advantages(&[15.0], AdvantageNorm::MeanOnly),
        vec![15.0]
    );
    // Two members [15, 0]: μ = 7.5, σ = sqrt((56.25 + 56.25) / 1) = 10.6066, A = ±7.5 / 10.6066 = ±1/√2.
    let a = group_advantages(&[15.0, 0.0], AdvantageNorm::MeanStd);
    let h = std::f64::consts::FRAC_1_SQRT_2;
    assert_close(&a, &[h, -h], 1e-6);
}

#[test]
fn batch_advantages_split_groups() {
    let a = batch_advantages(
        &[15.0, 0.0, 7.5, 0.0, 3.0, 3.0, 3.0, 3.0],
        4,
        AdvantageNorm::MeanOnly,
    )
    .unwrap();
    assert_close(
        &a,
        &[9.375, -5.625, 1.875, -5.625, 0.0, 0.0, 0.0, 0.0],
        1e-12,
    );
    assert!(matches!(
        batch_advantages(&[1.0; 5], 4, AdvantageNorm::MeanStd),
        Err(Error::GroupLayout { .. })
    ));
}

// ----- clipped surrogate -----

#[test]
fn asymmetric_clip_values_and_gradients() {
    let cfg = LossConfig::default(); // clip 0.2 / 0.28, token-mean, no KL
    // old = −1 everywhere; logp = −1 + ln r gives the ratios below.
    // Sequence 0, A = +1, r = [1.5, 1.1, 0.5]:
    //   1.5 → min(1.5, 1.28) = 1.28 clipped, L = −1.28, ∂L/∂logp = 0;
    //   1.1 → inside, L = −1.1, ∂L/∂logp = −r·A = −1.1;
    //   0.5 → min(0.5, 0.8) = 0.5 unclipped (PPO lets A > 0 tokens climb), L = −0.5, ∂ = −0.5.
    // Sequence 1, A = −1, r = [0.5, 0.9, 1.5]:
    //   0.5 → min(−0.5, −0.8) = −0.8 clipped at 0.8, L = 0.8, ∂ = 0;
    //   0.9 → inside, L = 0.9, ∂ = −r·A = 0.9;
    //   1.5 → min(−1.5, −1.28) = −1.5 unclipped, L = 1.5, ∂ = 1.5.
    // token-mean: (−1.28 − 1.1 − 0.5 + 0.8 + 0.9 + 1.5) / 6 = 0.32 / 6 = 0.0533333;
    // gradients are the ∂ above divided by 6.
    let ln = |r: f32| -1.0 + r.ln();
    let logp = leaf(&[&[ln(1.5), ln(1.1), ln(0.5)], &[ln(0.5), ln(0.9), ln(1.5)]]);
    let batch = LossBatch {
        logp,
        old_logp: t2(&[&[-1.0; 3], &[-1.0; 3]]),
        advantages: per_seq(&[1.0, -1.0], 3),
        mask: t2(&[&[1.0; 3], &[1.0; 3]]),
        ref_logp: None,
    };
    let (loss, g, stats) = loss_and_grad(&cfg, batch);
    assert!((loss - 0.32 / 6.0).abs() < 1e-6, "{loss}");
    assert_close32(
        &g,
        &[0.0, -1.1 / 6.0, -0.5 / 6.0, 0.0, 0.9 / 6.0, 1.5 / 6.0],
        1e-6,
    );
    // One token clipped on each side; mean ratio (1.5 + 1.1 + 0.5 + 0.5 + 0.9 + 1.5) / 6 = 1;
    // approx_kl = mean(old − logp) = −ln(1.5·1.1·0.5·0.5·0.9·1.5) / 6 = 0.0975691.
    assert!((stats.clip_frac_high - 1.0 / 6.0).abs() < 1e-6);
    assert!((stats.clip_frac_low - 1.0 / 6.0).abs() < 1e-6);
    assert!((stats.mean_ratio - 1.0).abs() < 1e-6);
    assert!((stats.approx_kl - 0.097_569_08).abs() < 1e-6);
    assert!((stats.pg_loss - loss).abs() < 1e-7);
    assert_eq!((stats.valid_tokens, stats.sequences), (6, 2));
    assert_eq!(stats.ref_kl, None);
}

#[test]
fn symmetric_clip_would_differ() {
    // With clip_high 0.2 the r = 1.5, A = +1 token clips at 1.2 instead of 1.28:
    // loss = (−1.2) / 1 vs (−1.28) / 1.
    let ln = |r: f32| -1.0 + r.ln();
    let make = || LossBatch {
        logp: leaf(&[&[ln(1.5)]]),
        old_logp: t2(&[&[-1.0]]),
        advantages: per_seq(&[1.0], 1),
        mask: t2(&[&[1.0]]),
        ref_logp: None,
    };
    let asym = loss_and_grad(&LossConfig::default(), make()).0;
    let sym = LossConfig {
        clip_high: 0.2,
        ..LossConfig::default()
    };
    let sym = loss_and_grad(&sym, make()).0;
    assert!(
        (asym + 1.28).abs() < 1e-6 && (sym + 1.2).abs() < 1e-6,
        "{asym} {sym}"
    );
}

#[test]
fn advantages_apply_per_token() {
    // One sequence, ratio 1, per-token A = [2, −1, 0.5] (a turn-level credit makes them
    // differ): token-mean L = −(2 − 1 + 0.5) / 3 = −0.5, ∂L/∂logp = −A / 3.
    let batch = LossBatch {
        logp: leaf(&[&[-1.0, -1.0, -1.0]]),
        old_logp: t2(&[&[-1.0, -1.0, -1.0]]),
        advantages: t2(&[&[2.0, -1.0, 0.5]]),
        mask: t2(&[&[1.0, 1.0, 1.0]]),
        ref_logp: None,
    };
    let (loss, g, _) = loss_and_grad(&LossConfig::default(), batch);
    assert!((loss + 0.5).abs() < 1e-6, "{loss}");
    assert_close32(&g, &[-2.0 / 3.0, 1.0 / 3.0, -0.5 / 3.0], 1e-6);
}

/// Two sequences of unequal length: sequence 0 has 3 action tokens, sequence 1 has 1
/// (positions 1 and 2 masked). Ratio 1 everywhere, A = [+1, −2].
fn unequal_batch(masked_logp: [f32; 2]) -> LossBatch {
    LossBatch {
        logp: leaf(&[&[-0.5, -0.7, -0.9], &[-1.2, masked_logp[0], masked_logp[1]]]),
        old_logp: t2(&[&[-0.5, -0.7, -0.9], &[-1.2, 0.0, 0.0]]),
        advantages: per_seq(&[1.0, -2.0], 3),
        mask: t2(&[&[1.0, 1.0, 1.0], &[1.0, 0.0, 0.0]]),
        ref_logp: None,
    }
}

#[test]
fn token_mean_and_seq_mean_token_mean_differ_on_unequal_lengths() {
    // Per-token L = −A·r: sequence 0 → [−1, −1, −1], sequence 1 → [2].
    // token-mean: (−3 + 2) / 4 = −0.25; ∂/∂logp = −A·r / 4 = [−0.25 ×3; 0.5].
    // seq-mean-token-mean: (mean(−1, −1, −1) + 2) / 2 = 0.5;
    //   ∂ = −A·r / (|o_i| · 2) = [−1/6 ×3; 1].
    let tm = LossConfig::default();
    let (loss, g, _) = loss_and_grad(&tm, unequal_batch([0.0, 0.0]));
    assert!((loss + 0.25).abs() < 1e-6, "{loss}");
    assert_close32(&g, &[-0.25, -0.25, -0.25, 0.5, 0.0, 0.0], 1e-6);

    let sm = LossConfig {
        agg: LossAgg::SeqMeanTokenMean,
        ..LossConfig::default()
    };
    let (loss, g, stats) = loss_and_grad(&sm, unequal_batch([0.0, 0.0]));
    assert!((loss - 0.5).abs() < 1e-6, "{loss}");
    let s = -1.0 / 6.0;
    assert_close32(&g, &[s, s, s, 1.0, 0.0, 0.0], 1e-6);
    assert_eq!((stats.valid_tokens, stats.sequences), (4, 2));
}

#[test]
fn masked_positions_contribute_nothing() {
    for agg in [LossAgg::TokenMean, LossAgg::SeqMeanTokenMean] {
        let cfg = LossConfig {
            agg,
            kl_coef: 0.1,
            ..LossConfig::default()
        };
        let with_ref = |m: [f32; 2]| LossBatch {
            ref_logp: Some(t2(&[&[-0.4, -0.7, -1.0], &[-1.0, -3.0, 2.0]])),
            ..unequal_batch(m)
        };
        let (l0, g0, s0) = loss_and_grad(&cfg, with_ref([0.0, 0.0]));
        // Wild values (far outside the clip range and the ratio clamp) at masked positions.
        let (l1, g1, s1) = loss_and_grad(&cfg, with_ref([25.0, -40.0]));
        assert_eq!(l0, l1, "{agg:?}");
        assert_eq!(g0, g1, "{agg:?}");
        assert_eq!(&g1[4..], &[0.0, 0.0]);
        assert_eq!(s0, s1);
    }
}

#[test]
fn k3_hand_cases() {
    // d = ref − logp. d = ln 2: 2 − 0.6931472 − 1 = 0.3068528.
    // d = −1: e^−1 + 1 − 1 = 0.3678794. d = 0: 0. d = 5: e^5 − 6 = 142.41 → clamped to 10.
    let logp = t2(&[&[-1.0, -1.0, -1.0, -1.0]]);
    let refp = t2(&[&[-1.0 + 2f32.ln(), -2.0, -1.0, 4.0]]);
    let k3 = read(k3_kl(logp, refp));
    assert_close32(&k3, &[0.306_852_8, 0.367_879_4, 0.0, 10.0], 1e-6);
}

#[test]
fn kl_term_value_and_gradient() {
    // A = 0, so the surrogate is 0 with zero gradient; kl_coef 0.5, token-mean over 2 tokens:
    // loss = 0.5 · (0.3068528 + 0.3678794) / 2 = 0.1686831.
    // ∂k3/∂logp = 1 − e^d: d = ln 2 → −1, d = −1 → 0.6321206; times 0.5 / 2:
    // [−0.25, 0.1580301].
    let cfg = LossConfig {
        kl_coef: 0.5,
        ..LossConfig::default()
    };
    let batch = LossBatch {
        logp: leaf(&[&[-1.0, -1.0]]),
        old_logp: t2(&[&[-1.0, -1.0]]),
        advantages: per_seq(&[0.0], 2),
        mask: t2(&[&[1.0, 1.0]]),
        ref_logp: Some(t2(&[&[-1.0 + 2f32.ln(), -2.0]])),
    };
    let (loss, g, stats) = loss_and_grad(&cfg, batch);
    assert!((loss - 0.168_683_07).abs() < 1e-6, "{loss}");
    assert_close32(&g, &[-0.25, 0.158_030_14], 1e-6);
    assert!((stats.kl_loss - 0.168_683_07).abs() < 1e-6);
    assert!((stats.ref_kl.unwrap() - 0.337_366_1).abs() < 1e-6);
    assert_eq!(stats.pg_loss, 0.0);
}

#[test]
fn loss_input_errors() {
    let cfg = LossConfig::default();
    let bad_adv = LossBatch {
        advantages: per_seq(&[1.0], 3),
        ..unequal_batch([0.0, 0.0])
    };
    assert!(matches!(
        policy_loss(&cfg, bad_adv),
        Err(Error::ShapeMismatch {
            name: "advantages",
            ..
        })
    ));
    let bad_shape = LossBatch {
        old_logp: t2(&[&[0.0; 2], &[0.0; 2]]),
        ..unequal_batch([0.0, 0.0])
    };
    assert!(matches!(
        policy_loss(&cfg, bad_shape),
        Err(Error::ShapeMismatch {
            name: "old_logp",
            ..
        })
    ));
    let empty = LossBatch {
        mask: t2(&[&[0.0; 3], &[0.0; 3]]),
        ..unequal_batch([0.0, 0.0])
    };
    assert!(matches!(
        policy_loss(&cfg, empty),
        Err(Error::NoValidTokens)
    ));
}

#[test]
fn loss_on_a_real_policy_forward() {
    // On-policy (old = current log-probs): ratio 1 everywhere, nothing clipped, and the
    // gradient reaches the parameters.
    let config = PolicyConfig {
        vocab_size: 50,
        max_instruction_len: 8,
        max_seq_len: 96,
        ..PolicyConfig::default()
    };
    let policy = Policy::new(&config, &dev()).unwrap();
    let frames: Vec<Vec<u8>> = (0..3)
        .map(|i| vec![(40 * i) as u8; config.frame_bytes()])
        .collect();
    let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
    let seqs = [
        Sequence::multi_turn(
            &[1, 2],
            &[0, 1],
            &[vec![FORWARD_25, END_OF_TURN], vec![STOP]],
        ),
        Sequence::multi_turn(&[3], &[2], &[vec![LEFT_30, FORWARD_25, STOP]]),
    ];
    let out = policy.forward_sequence(&seqs, &refs).unwrap();
    let old = out.per_sequence_log_probs(1.2);
    assert_eq!(old.iter().map(Vec::len).collect::<Vec<_>>(), vec![3, 3]);
    let adv = [vec![0.5; 3], vec![-0.5; 3]];
    let batch = LossBatch::from_output(&out, 1.2, &old, &adv, Some(&old)).unwrap();
    let res = policy_loss(&LossConfig::default(), batch).unwrap();
    let s = res.stats;
    assert!((s.mean_ratio - 1.0).abs() < 1e-5, "{s:?}");
    assert_eq!((s.clip_frac_low, s.clip_frac_high), (0.0, 0.0));
    assert!(s.ref_kl.unwrap().abs() < 1e-6);
    // token-mean of −A·1 over 3 + 3 tokens: (−1.5 + 1.5) / 6 = 0.
    assert!(s.pg_loss.abs() < 1e-6, "{s:?}");
    let ent = mean_entropy(&out, 1.2);
    assert!(ent > 0.0 && ent <= (policy::actions::ACTION_VOCAB_SIZE as f32).ln() + 1e-4);
    let grads = GradientsParams::from_grads(res.loss.backward(), &policy);
    assert!(!grads.is_empty());
    // Per-token values must match the action-token counts.
    assert!(matches!(
        per_token_tensor(&out, &[vec![0.0; 3], vec![0.0; 2]]),
        Err(Error::TokenCount {
            sequence: 1,
            got: 2,
            expected: 3
        })
    ));
}

// ----- dynamic sampling -----

#[test]
fn reroll_accounting() {
    let mut s = GroupSampler::new(3, 2).unwrap();
    assert_eq!(s.pending(), vec![0, 1, 2]);
    // Round 1: group 0 succeeds (no re-roll); groups 1 and 2 fail (re-roll).
    assert_eq!(s.report(0, true).unwrap(), GroupDecision::Accept);
    assert_eq!(s.report(1, false).unwrap(), GroupDecision::Reroll);
    assert_eq!(s.report(2, false).unwrap(), GroupDecision::Reroll);
    assert_eq!(s.pending(), vec![1, 2]);
    assert!(!s.is_done());
    // Round 2: group 1 succeeds (1 re-roll, kept); group 2 fails again and is kept after its
    // 2nd attempt, still failed.
    assert_eq!(s.report(1, true).unwrap(), GroupDecision::Accept);
    assert_eq!(s.report(2, false).unwrap(), GroupDecision::Accept);
    assert!(s.is_done() && s.pending().is_empty());
    assert_eq!(s.status(2), Some(GroupStatus::Accepted { success: false }));
    assert_eq!(
        s.summary(),
        SamplerSummary {
            groups: 3,
            rerolls: 2,
            still_failed: 1,
            attempts: vec![1, 2, 2],
        }
    );
    assert!(matches!(
        s.report(0, true),
        Err(Error::GroupAlreadyAccepted(0))
    ));
    assert!(matches!(
        s.report(3, true),
        Err(Error::GroupIndex { group: 3, count: 3 })
    ));
}

#[test]
fn reroll_off_and_released_code_counting() {
    // max_attempts 1: dynamic sampling off, a failure is accepted at once.
    let mut off = GroupSampler::new(1, 1).unwrap();
    assert_eq!(off.report(0, false).unwrap(), GroupDecision::Accept);
    assert_eq!(off.summary().rerolls, 0);
    // max_attempts 3 reproduces the released code's `max_sample_attempts: 2` loop.
    let mut code = GroupSampler::new(1, 3).unwrap();
    assert_eq!(code.report(0, false).unwrap(), GroupDecision::Reroll);
    assert_eq!(code.report(0, false).unwrap(), GroupDecision::Reroll);
    assert_eq!(code.report(0, false).unwrap(), GroupDecision::Accept);
    assert_eq!(code.summary().rerolls, 2);
    assert!(GroupSampler::new(1, 0).is_err());
    let cfg = GrpoConfig {
        dynamic_sampling: false,
        ..GrpoConfig::default()
    };
    let mut s = GroupSampler::for_iteration(&cfg).unwrap();
    assert_eq!(s.pending().len(), 8);
    assert_eq!(s.report(0, false).unwrap(), GroupDecision::Accept);
}

#[test]
fn dapo_keep_rule_uses_population_std() {
    // [15, 0, 0, 0]: μ = 3.75, Σ dev² = 126.5625 + 3·14.0625 = 168.75, σ_pop = sqrt(42.1875)
    // = 6.4951905 > 0: kept.
    assert!((population_std(&[15.0, 0.0, 0.0, 0.0]) - 6.495_190_5).abs() < 1e-6);
    assert!(dapo_keep(&[15.0, 0.0, 0.0, 0.0]));
    assert!(!dapo_keep(&[0.0; 4]));
    assert!(!dapo_keep(&[0.1; 4])); // no float residue
    assert!(dapo_keep(&[0.0])); // size 1 is kept (verl)
    assert!(!dapo_keep(&[]));
}

#[test]
fn dapo_filter_refills_and_truncates() {
    let mut f = DapoFilter::new(3, 2).unwrap();
    // Round 1: one informative group, one all-zero group, one single-member group.
    assert_eq!(f.offer(&[15.0, 0.0, 0.0, 0.0]).unwrap(), DapoVerdict::Keep);
    assert_eq!(f.offer(&[0.0; 4]).unwrap(), DapoVerdict::ZeroVariance);
    assert_eq!(f.offer(&[7.5]).unwrap(), DapoVerdict::Keep);
    assert_eq!(f.end_round().unwrap(), DapoStatus::NeedMore);
    // Round 2: refill to 3; the 4th informative group is surplus (verl truncates).
    assert_eq!(f.offer(&[15.0; 4]).unwrap(), DapoVerdict::ZeroVariance);
    assert_eq!(f.offer(&[1.0, 2.0, 3.0, 4.0]).unwrap(), DapoVerdict::Keep);
    assert_eq!(
        f.offer(&[3.0, 0.0, 0.0, 0.0]).unwrap(),
        DapoVerdict::Surplus
    );
    assert_eq!(f.end_round().unwrap(), DapoStatus::Full);
    assert!(f.is_full());
    assert_eq!(
        (f.kept(), f.dropped(), f.surplus(), f.rounds()),
        (3, 2, 1, 2)
    );
    assert!(matches!(f.offer(&[]), Err(Error::EmptyGroup)));
}

#[test]
fn dapo_filter_errors_past_max_rounds() {
    let mut f = DapoFilter::new(2, 2).unwrap();
    f.offer(&[0.0; 4]).unwrap();
    assert_eq!(f.end_round().unwrap(), DapoStatus::NeedMore);
    f.offer(&[1.0, 0.0, 0.0, 0.0]).unwrap();
    let err = f.end_round().unwrap_err();
    assert!(matches!(
        err,
        Error::DapoRoundsExceeded {
            rounds: 2,
            kept: 1,
            target: 2
        }
    ));
    assert!(!err.to_string().ends_with('.'));
    // 0 = unlimited.
    let mut f = DapoFilter::new(1, 0).unwrap();
    for _ in 0..50 {
        f.offer(&[0.0; 4]).unwrap();
        assert_eq!(f.end_round().unwrap(), DapoStatus::NeedMore);
    }
}

// ----- global-norm clipping -----

#[derive(Module, Debug)]
struct TwoParams {
    a: Param<Tensor<1>>,
    b: Param<Tensor<1>>,
}

/// A module whose gradients are exactly `ga` and `gb`: loss = Σ a·ga + Σ b·gb.
fn two_param_grads(ga: [f32; 2], gb: [f32; 2]) -> (TwoParams, GradientsParams) {
    let d = dev();
    let m = TwoParams {
        a: Param::from_tensor(Tensor::from_floats([1.0, 2.0], &d)),
        b: Param::from_tensor(Tensor::from_floats([3.0, 4.0], &d)),
    };
    let loss = (m.a.val() * Tensor::from_floats(ga, &d)).sum()
        + (m.b.val() * Tensor::from_floats(gb, &d)).sum();
    let grads = GradientsParams::from_grads(loss.backward(), &m);
    (m, grads)
}

#[test]
fn global_norm_clipping_scales_every_gradient_alike() {
    // g_a = [3, 4] (norm 5), g_b = [0, 12] (norm 12); global norm sqrt(9 + 16 + 144) = 13.
    // Clipped to 1: every entry × 1 / (13 + 1e-6) → g_a = [0.2307692, 0.3076923],
    // g_b = [0, 0.9230769]; global norm 1.
    let (m, mut grads) = two_param_grads([3.0, 4.0], [0.0, 12.0]);
    let norm = clip_global_norm(&m, &mut grads, 1.0);
    assert!((norm - 13.0).abs() < 1e-5, "{norm}");
    let ga = read(grads.get::<1>(m.a.id).unwrap());
    let gb = read(grads.get::<1>(m.b.id).unwrap());
    assert_close32(&ga, &[3.0 / 13.0, 4.0 / 13.0], 1e-6);
    assert_close32(&gb, &[0.0, 12.0 / 13.0], 1e-6);
    let after: f32 = ga.iter().chain(&gb).map(|g| g * g).sum::<f32>().sqrt();
    assert!((after - 1.0).abs() < 1e-5);

    // burn's per-tensor Norm(1.0) instead gives g_a = [0.6, 0.8], g_b = [0, 1]: norm sqrt(2)
    // and a different direction (g_a/g_b ratios change).
    let (m, grads) = two_param_grads([3.0, 4.0], [0.0, 12.0]);
    let clip = GradientClippingConfig::Norm(1.0).init();
    let pa = read(clip.clip_gradient(grads.get::<1>(m.a.id).unwrap()));
    let pb = read(clip.clip_gradient(grads.get::<1>(m.b.id).unwrap()));
    assert_close32(&pa, &[0.6, 0.8], 1e-5);
    assert_close32(&pb, &[0.0, 1.0], 1e-5);
    assert!((pa[1] - ga[1]).abs() > 0.4);

    // Below the limit nothing changes, and the norm is still reported.
    let (m, mut grads) = two_param_grads([3.0, 4.0], [0.0, 12.0]);
    assert!((clip_global_norm(&m, &mut grads, 20.0) - 13.0).abs() < 1e-5);
    assert_eq!(read(grads.get::<1>(m.b.id).unwrap()), vec![0.0, 12.0]);
}
