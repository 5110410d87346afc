//! The wgpu learner agrees with the flex one (`cargo test --release -p learner --features wgpu
//! --test wgpu`). On a machine without a GPU it runs on Mesa's lavapipe (Debian package
//! `mesa-vulkan-drivers`; `.ci/run` installs it): the same weights give the same log-probs on
//! both backends, and one AdamW step from the same gradients lands on the same policy.

#![cfg(feature = "wgpu")]

use burn::optim::{AdamWConfig, GradientsParams};
use burn::prelude::Device;
use policy::device::DeviceChoice;
use policy::{Policy, PolicyConfig, Sequence};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

fn config() -> PolicyConfig {
    PolicyConfig {
        d_model: 32,
        n_heads: 2,
        n_layers: 2,
        d_ff: 64,
        visual_tokens: 2,
        image_size: 16,
        encoder_channels: vec![8, 8],
        vocab_size: 20,
        max_instruction_len: 8,
        max_seq_len: 96,
        ..PolicyConfig::default()
    }
}

/// Two episodes of random frames and action turns.
fn batch(cfg: &PolicyConfig) -> (Vec<Sequence>, Vec<Vec<u8>>) {
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    let frame_bytes = cfg.image_size * cfg.image_size * 3;
    let mut frames = Vec::new();
    let mut seqs = Vec::new();
    for turns_n in [3usize, 5] {
        let base = frames.len();
        let instruction: Vec<u32> = (0..6).map(|_| rng.random_range(1..20)).collect();
        let turns: Vec<Vec<u32>> = (0..turns_n)
            .map(|_| {
                let mut t: Vec<u32> = (0..rng.random_range(1..=3))
                    .map(|_| rng.random_range(0..7))
                    .collect();
                t.push(policy::actions::END_OF_TURN);
                t
            })
            .collect();
        for _ in 0..turns_n {
            frames.push((0..frame_bytes).map(|_| rng.random()).collect());
        }
        let idx: Vec<usize> = (base..base + turns_n).collect();
        seqs.push(Sequence::multi_turn(&instruction, &idx, &turns));
    }
    (seqs, frames)
}

fn max_diff(a: &[Vec<f32>], b: &[Vec<f32>]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| {
            assert_eq!(x.len(), y.len());
            x.iter().zip(y).map(|(p, q)| (p - q).abs())
        })
        .fold(0.0, f32::max)
}

/// Log-probs before and after one AdamW step of the IL loss on `device`.
fn step_on(device: &Device, bytes: &[u8]) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let cfg = config();
    let (seqs, frames) = batch(&cfg);
    let refs: Vec<&[u8]> = frames.iter().map(|f| f.as_slice()).collect();
    let policy = Policy::from_bytes(&cfg, bytes, &device.clone().autodiff()).unwrap();
    let out = policy.forward_sequence(&seqs, &refs).unwrap();
    let before = out.per_sequence_log_probs(1.0);
    let loss = out.target_log_probs(1.0).sum().neg();
    let grads = GradientsParams::from_grads(loss.backward(), &policy);
    let mut optim = AdamWConfig::new().init();
    let policy = optim.step(1e-3, policy, grads);
    let after = policy
        .forward_sequence(&seqs, &refs)
        .unwrap()
        .per_sequence_log_probs(1.0);
    (before, after)
}

#[test]
fn wgpu_matches_flex_on_log_probs_and_an_adamw_step() {
    let cfg = config();
    let flex = Device::flex();
    flex.seed(3);
    let bytes = Policy::new(&cfg, &flex).unwrap().to_bytes().unwrap();
    let (f0, f1) = step_on(&flex, &bytes);
    let (w0, w1) = step_on(&DeviceChoice::Wgpu.device(), &bytes);
    let (d0, d1) = (max_diff(&f0, &w0), max_diff(&f1, &w1));
    let moved = max_diff(&f0, &f1);
    println!(
        "max |flex - wgpu| log-prob: {d0:.2e} before, {d1:.2e} after the step (the step moved them {moved:.2e})"
    );
    assert!(d0 < 1e-3, "log-probs differ by {d0}");
    assert!(moved > 1e-3, "the step must move the policy ({moved})");
    assert!(
        d1 < 1e-3 + moved * 0.05,
        "after one step they differ by {d1}"
    );
}
