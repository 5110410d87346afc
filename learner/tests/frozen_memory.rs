//! A frozen image encoder must not leave autodiff graph behind: training steps with
//! `freeze_encoder` keep the process's resident memory flat. (Detaching the encoder's output
//! once left every step's encoder graph alive — here 965 MB over these 40 steps — and an RL run
//! with the encoder frozen was killed for memory at 23.7 GB after 47 iterations.) Its own test binary, so no other test's allocations share the process.

use burn::optim::GradientsParams;
use burn::tensor::Device;
use policy::actions::{END_OF_TURN, FORWARD_25, STOP};
use policy::{Policy, PolicyConfig, Sequence};

/// Resident set size of this process in bytes, from `/proc/self/statm`.
fn rss_bytes() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").expect("/proc/self/statm");
    let pages: u64 = statm.split_whitespace().nth(1).unwrap().parse().unwrap();
    pages * 4096
}

#[test]
fn training_steps_with_a_frozen_encoder_keep_memory_flat() {
    let config = PolicyConfig {
        freeze_encoder: true,
        ..PolicyConfig::default()
    };
    let policy = Policy::new(&config, &Device::flex().autodiff()).unwrap();
    // 48 frames per step, 8 sequences of 6 turns.
    let frames: Vec<Vec<u8>> = (0..48u32)
        .map(|i| {
            (0..config.frame_bytes())
                .map(|k| (k as u32 * 31 + i * 7) as u8)
                .collect()
        })
        .collect();
    let refs: Vec<&[u8]> = frames.iter().map(|f| f.as_slice()).collect();
    let seqs: Vec<Sequence> = (0..8)
        .map(|s| {
            let idx: Vec<usize> = (0..6).map(|t| s * 6 + t).collect();
            let mut turns = vec![vec![FORWARD_25, END_OF_TURN]; 5];
            turns.push(vec![STOP]);
            Sequence::multi_turn(&[1, 2, 3, 4], &idx, &turns)
        })
        .collect();
    let step = || {
        let out = policy.forward_sequence(&seqs, &refs).unwrap();
        let loss = out.target_log_probs(1.0).sum().neg();
        drop(GradientsParams::from_grads(loss.backward(), &policy));
    };
    // Warm up the allocator's pools, then measure.
    for _ in 0..5 {
        step();
    }
    let before = rss_bytes();
    let steps = 40;
    for _ in 0..steps {
        step();
    }
    let grown = rss_bytes().saturating_sub(before) as f64 / 1e6;
    println!("resident memory grew {grown:.1} MB over {steps} frozen-encoder steps");
    // The leak was 24 MB per step here (965 MB in all; 1.2 MB without it): allocator noise only.
    assert!(
        grown < 40.0,
        "resident memory grew {grown:.1} MB over {steps} steps: the frozen encoder leaks graph"
    );
}
