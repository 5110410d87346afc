//! Measures the quickstart policy on flex: training tokens/s (teacher-forced forward and
//! backward, and with an AdamW step) and inference turns/s with the KV cache against full
//! recomputation.
//!
//! Also the training step in 2 and 4 gradient shards on their own threads (`run.grad_shards`).
//!
//! Usage: `policy_bench [STEPS] [--wgpu]` (default 10 timed training steps after 2 warm-up
//! steps; `--wgpu` trains on burn-wgpu, in a build with `--features wgpu`; inference stays on
//! flex, as in the actors).

// burn allocates per tensor op; mimalloc keeps freed buffers instead of unmapping them.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::Device;
use learner::actions::{END_OF_TURN, MAX_MERGE};
use learner::shards::{shard_ranges, sharded_gradients};
use learner::{Policy, PolicyConfig, Sampling, Sequence};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const BATCH: usize = 8;
const TURNS: usize = 6;
const EPISODES: usize = 20;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let steps: usize = args.iter().find_map(|s| s.parse().ok()).unwrap_or(10);
    let choice = if args.iter().any(|a| a == "--wgpu") {
        learner::device::DeviceChoice::Wgpu
    } else {
        learner::device::DeviceChoice::Flex
    };
    if !choice.available() {
        eprintln!("--wgpu needs a build with --features wgpu");
        std::process::exit(2);
    }
    let config = PolicyConfig::default();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut rng = StdRng::seed_from_u64(1);
    let frame_bytes = config.frame_bytes();
    let frames: Vec<Vec<u8>> = (0..BATCH * TURNS)
        .map(|_| (0..frame_bytes).map(|_| rng.random()).collect())
        .collect();
    let frame_refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
    // Each sequence numbers its own frames 0..TURNS; in the whole batch, sequence b's are
    // frames b * TURNS.. .
    let local: Vec<Sequence> = (0..BATCH)
        .map(|_| {
            let instruction: Vec<u32> = (0..rng.random_range(20..40))
                .map(|_| rng.random_range(1..config.vocab_size as u32))
                .collect();
            let turns: Vec<Vec<u32>> = (0..TURNS)
                .map(|_| {
                    let n = rng.random_range(1..=config.max_chunk);
                    let mut t: Vec<u32> = (0..n)
                        .map(|_| rng.random_range(0..3 * MAX_MERGE as u32))
                        .collect();
                    t.push(END_OF_TURN);
                    t
                })
                .collect();
            let ids: Vec<usize> = (0..TURNS).collect();
            Sequence::multi_turn(&instruction, &ids, &turns)
        })
        .collect();
    let seqs = batch_of(&local);
    let l = config.max_instruction_len;
    let k = config.visual_tokens;
    let positions: usize = seqs.iter().map(|s| s.len_with(l, k)).sum();
    let padded = BATCH * seqs.iter().map(|s| s.len_with(l, k)).max().unwrap_or(0);

    let device = choice.device().autodiff();
    let mut policy = Policy::new(&config, &device).expect("valid config");
    println!(
        "quickstart policy on {choice:?}: {} parameters, {threads} CPU threads, batch {BATCH} x {TURNS} turns, \
         {positions} positions ({padded} padded)",
        policy.num_params()
    );

    // Forward + backward.
    let mut times = Vec::new();
    for i in 0..steps + 2 {
        let t0 = Instant::now();
        let out = policy
            .forward_sequence(&seqs, &frame_refs)
            .expect("forward");
        let loss = out.target_log_probs(1.0).sum().neg();
        let grads = GradientsParams::from_grads(loss.backward(), &policy);
        drop(grads);
        if i >= 2 {
            times.push(t0.elapsed().as_secs_f64());
        }
    }
    report("forward+backward", &times, positions);

    // Forward + backward in gradient shards on their own threads (`run.grad_shards`).
    for shards in [2, 4] {
        let mut times = Vec::new();
        for i in 0..steps + 2 {
            let t0 = Instant::now();
            drop(sharded_step(&policy, &local, &frame_refs, shards));
            if i >= 2 {
                times.push(t0.elapsed().as_secs_f64());
            }
        }
        report(
            &format!("forward+backward, {shards} gradient shards"),
            &times,
            positions,
        );
    }

    // The same with the CNN frozen (no encoder backward).
    let frozen_config = PolicyConfig {
        freeze_encoder: true,
        ..config.clone()
    };
    let frozen = Policy::new(&frozen_config, &device).expect("valid config");
    let mut times = Vec::new();
    for i in 0..steps + 2 {
        let t0 = Instant::now();
        let out = frozen
            .forward_sequence(&seqs, &frame_refs)
            .expect("forward");
        let loss = out.target_log_probs(1.0).sum().neg();
        drop(GradientsParams::from_grads(loss.backward(), &frozen));
        if i >= 2 {
            times.push(t0.elapsed().as_secs_f64());
        }
    }
    report("forward+backward, frozen encoder", &times, positions);

    // Forward + backward + AdamW.
    let mut optim = AdamWConfig::new().init();
    let mut times = Vec::new();
    for i in 0..steps + 2 {
        let t0 = Instant::now();
        let out = policy
            .forward_sequence(&seqs, &frame_refs)
            .expect("forward");
        let loss = out.target_log_probs(1.0).sum().neg();
        let grads = GradientsParams::from_grads(loss.backward(), &policy);
        policy = optim.step(1e-4, policy, grads);
        if i >= 2 {
            times.push(t0.elapsed().as_secs_f64());
        }
    }
    report("forward+backward+AdamW", &times, positions);

    let mut optim = AdamWConfig::new().init();
    let mut times = Vec::new();
    for i in 0..steps + 2 {
        let t0 = Instant::now();
        let grads = sharded_step(&policy, &local, &frame_refs, 2);
        policy = optim.step(1e-4, policy, grads);
        if i >= 2 {
            times.push(t0.elapsed().as_secs_f64());
        }
    }
    report(
        "forward+backward+AdamW, 2 gradient shards",
        &times,
        positions,
    );

    // Inference on a plain flex device, as the actor runs it.
    let actor = Policy::from_bytes(&config, &policy.to_bytes().expect("bytes"), &Device::flex())
        .expect("load");
    let instruction: Vec<u32> = (1..31).collect();
    for warm in [true, false] {
        let t0 = Instant::now();
        let mut turns = 0;
        let mut tokens = 0;
        for _ in 0..if warm { 2 } else { EPISODES } {
            let mut state = actor.begin(&instruction).expect("begin");
            for f in frames.iter().take(TURNS) {
                state.observe(f).expect("observe");
                let turn = state
                    .sample_turn(Sampling::Temperature(1.0), &mut rng, config.max_chunk)
                    .expect("turn");
                turns += 1;
                tokens += turn.tokens.len();
                if turn.is_stop() {
                    break;
                }
            }
        }
        if !warm {
            let s = t0.elapsed().as_secs_f64();
            println!(
                "inference (KV cache): {turns} turns, {tokens} action tokens in {s:.3} s: \
                 {:.1} turns/s, {:.0} action tokens/s",
                turns as f64 / s,
                tokens as f64 / s
            );
        }
    }

    // Baseline: recompute the whole prefix for every decoded token (no cache).
    let valid = policy.valid();
    let t0 = Instant::now();
    let mut turns = 0;
    for _ in 0..4 {
        let mut done: Vec<Vec<u32>> = Vec::new();
        for t in 0..TURNS {
            let mut cur = Vec::new();
            loop {
                let mut all = done.clone();
                all.push(cur.clone());
                let ids: Vec<usize> = (0..=t).collect();
                let seq = Sequence::multi_turn(&instruction, &ids, &all);
                let _ = valid
                    .forward_sequence(&[seq], &frame_refs[..=t])
                    .expect("forward");
                if cur.len() == config.max_chunk {
                    cur.push(END_OF_TURN);
                    break;
                }
                cur.push(0);
            }
            done.push(cur);
            turns += 1;
        }
    }
    let s = t0.elapsed().as_secs_f64();
    println!(
        "inference (full recompute, {} tokens per turn): {:.1} turns/s",
        config.max_chunk + 1,
        turns as f64 / s
    );
}

/// Sequences that each number their frames 0..TURNS as one batch: sequence j's frames are
/// frames j * TURNS.. of the batch's frame list.
fn batch_of(local: &[Sequence]) -> Vec<Sequence> {
    local
        .iter()
        .enumerate()
        .map(|(j, s)| {
            let mut s = s.clone();
            s.shift_frames(j * TURNS);
            s
        })
        .collect()
}

/// One teacher-forced step's gradients over `shards` shards of the batch, the loss being the
/// whole batch's summed negative log-likelihood.
fn sharded_step(
    policy: &Policy,
    local: &[Sequence],
    frames: &[&[u8]],
    shards: usize,
) -> GradientsParams {
    let parts: Vec<_> = shard_ranges(&vec![1; local.len()], shards)
        .into_iter()
        .map(|r| {
            (
                batch_of(&local[r.clone()]),
                &frames[r.start * TURNS..r.end * TURNS],
            )
        })
        .collect();
    sharded_gradients(policy, parts, |p, (seqs, fr)| {
        let out = p.forward_sequence(&seqs, fr)?;
        Ok((out.target_log_probs(1.0).sum().neg(), ()))
    })
    .expect("sharded step")
    .0
}

fn report(what: &str, times: &[f64], positions: usize) {
    let mean = times.iter().sum::<f64>() / times.len().max(1) as f64;
    let min = times.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "{what}: mean {:.1} ms, min {:.1} ms per step: {:.0} tokens/s (mean), {:.0} (best)",
        mean * 1e3,
        min * 1e3,
        positions as f64 / mean,
        positions as f64 / min
    );
}
