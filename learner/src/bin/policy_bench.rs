//! Measures the quickstart policy on flex: training tokens/s (teacher-forced forward and
//! backward, and with an AdamW step) and inference turns/s with the KV cache against full
//! recomputation.
//!
//! Also the training step in 2 and 4 gradient shards on their own threads (`run.grad_shards`).
//!
//! Usage: `policy_bench [STEPS] [--wgpu]` (default 10 timed training steps after 2 warm-up
//! steps; `--wgpu` trains on burn-wgpu, in a build with `--features wgpu`; inference stays on
//! flex, as in the actors). `--help` lists the options; unknown ones are refused.

// burn allocates per tensor op; mimalloc keeps freed buffers instead of unmapping them.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::Device;
use learner::shards::{shard_ranges, sharded_gradients};
use policy::actions::{END_OF_TURN, MAX_MERGE};
use policy::{Policy, PolicyConfig, Sampling, Sequence};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const BATCH: usize = 8;
const TURNS: usize = 6;
const EPISODES: usize = 20;

#[derive(clap::Parser)]
#[command(
    name = "policy_bench",
    version,
    about = "Measure the quickstart policy: training tokens/s (1, 2, 4 gradient shards, frozen encoder, with AdamW) and actor inference turns/s"
)]
struct Args {
    /// Timed training steps per measurement (after 2 warm-up steps).
    #[arg(default_value_t = 10)]
    steps: usize,
    /// Train on burn-wgpu (a build with `--features wgpu`); inference stays on flex.
    #[arg(long)]
    wgpu: bool,
}

/// A random batch shaped like the quickstart's: frames, each sequence numbering its own
/// frames 0..TURNS (`local`) and the same as one batch (`seqs`).
struct Workload {
    config: PolicyConfig,
    frames: Vec<Vec<u8>>,
    local: Vec<Sequence>,
    seqs: Vec<Sequence>,
    /// Real (unpadded) positions of the batch.
    positions: usize,
    padded: usize,
}

impl Workload {
    fn random(config: PolicyConfig, rng: &mut StdRng) -> Self {
        let frame_bytes = config.frame_bytes();
        let frames: Vec<Vec<u8>> = (0..BATCH * TURNS)
            .map(|_| (0..frame_bytes).map(|_| rng.random()).collect())
            .collect();
        let local: Vec<Sequence> = (0..BATCH).map(|_| random_sequence(&config, rng)).collect();
        let seqs = batch_of(&local);
        let (l, k) = (config.max_instruction_len, config.visual_tokens);
        let positions: usize = seqs.iter().map(|s| s.len_with(l, k)).sum();
        let padded = BATCH * seqs.iter().map(|s| s.len_with(l, k)).max().unwrap_or(0);
        Self {
            config,
            frames,
            local,
            seqs,
            positions,
            padded,
        }
    }

    fn frame_refs(&self) -> Vec<&[u8]> {
        self.frames.iter().map(Vec::as_slice).collect()
    }
}

/// A random instruction of 20-40 words and TURNS turns of 1..=max_chunk forward/turn tokens.
fn random_sequence(config: &PolicyConfig, rng: &mut StdRng) -> Sequence {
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
}

/// Runs `step` 2 + `steps` times and reports the timed ones.
fn timed(what: &str, steps: usize, positions: usize, mut step: impl FnMut()) {
    let mut times = Vec::new();
    for i in 0..steps + 2 {
        let t0 = Instant::now();
        step();
        if i >= 2 {
            times.push(t0.elapsed().as_secs_f64());
        }
    }
    report(what, &times, positions);
}

/// The teacher-forced loss's gradients over the whole batch on one thread.
fn gradients(policy: &Policy, w: &Workload, frames: &[&[u8]]) -> GradientsParams {
    let out = policy.forward_sequence(&w.seqs, frames).expect("forward");
    let loss = out.target_log_probs(1.0).sum().neg();
    GradientsParams::from_grads(loss.backward(), policy)
}

/// Training steps: forward+backward (1, 2, 4 shards; frozen encoder) and with AdamW (1 and 2
/// shards). Returns the trained policy.
fn bench_training(mut policy: Policy, w: &Workload, steps: usize, device: &Device) -> Policy {
    let frames = w.frame_refs();
    let n = w.positions;
    timed("forward+backward", steps, n, || {
        drop(gradients(&policy, w, &frames))
    });
    // In gradient shards on their own threads (`run.grad_shards`).
    for shards in [2, 4] {
        let what = format!("forward+backward, {shards} gradient shards");
        timed(&what, steps, n, || {
            drop(sharded_step(&policy, &w.local, &frames, shards))
        });
    }
    // The CNN frozen (no encoder backward).
    let frozen_config = PolicyConfig {
        freeze_encoder: true,
        ..w.config.clone()
    };
    let frozen = Policy::new(&frozen_config, device).expect("valid config");
    timed("forward+backward, frozen encoder", steps, n, || {
        drop(gradients(&frozen, w, &frames))
    });
    for shards in [1, 2] {
        let mut optim = AdamWConfig::new().init();
        let what = match shards {
            1 => "forward+backward+AdamW".to_string(),
            s => format!("forward+backward+AdamW, {s} gradient shards"),
        };
        let mut current = Some(policy);
        timed(&what, steps, n, || {
            let p = current.take().expect("the policy is put back every step");
            let grads = match shards {
                1 => gradients(&p, w, &frames),
                s => sharded_step(&p, &w.local, &frames, s),
            };
            current = Some(optim.step(1e-4, p, grads));
        });
        policy = current.expect("the policy is put back every step");
    }
    policy
}

/// KV-cached decoding on a plain flex device, as the actor runs it.
fn bench_inference(actor: &Policy, w: &Workload, rng: &mut StdRng) {
    let instruction: Vec<u32> = (1..31).collect();
    for warm in [true, false] {
        let t0 = Instant::now();
        let (mut turns, mut tokens) = (0, 0);
        for _ in 0..if warm { 2 } else { EPISODES } {
            let mut state = actor.begin(&instruction).expect("begin");
            for f in w.frames.iter().take(TURNS) {
                state.observe(f).expect("observe");
                let turn = state
                    .sample_turn(Sampling::Temperature(1.0), rng, w.config.max_chunk)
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
}

/// The baseline of [`bench_inference`]: recompute the whole prefix for every decoded token.
fn bench_full_recompute(valid: &Policy, w: &Workload) {
    let frames = w.frame_refs();
    let instruction: Vec<u32> = (1..31).collect();
    let max_chunk = w.config.max_chunk;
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
                    .forward_sequence(&[seq], &frames[..=t])
                    .expect("forward");
                if cur.len() == max_chunk {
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
        max_chunk + 1,
        turns as f64 / s
    );
}

fn main() -> std::process::ExitCode {
    let args = <Args as clap::Parser>::parse();
    let choice = if args.wgpu {
        policy::device::DeviceChoice::Wgpu
    } else {
        policy::device::DeviceChoice::Flex
    };
    if !choice.available() {
        eprintln!("error: --wgpu needs a build with --features wgpu");
        return std::process::ExitCode::from(2);
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut rng = StdRng::seed_from_u64(1);
    let w = Workload::random(PolicyConfig::default(), &mut rng);
    let device = choice.device().autodiff();
    let policy = Policy::new(&w.config, &device).expect("valid config");
    println!(
        "quickstart policy on {choice:?}: {} parameters, {threads} CPU threads, batch {BATCH} x {TURNS} turns, \
         {} positions ({} padded)",
        policy.num_params(),
        w.positions,
        w.padded
    );
    let policy = bench_training(policy, &w, args.steps, &device);
    let bytes = policy.to_bytes().expect("bytes");
    let actor = Policy::from_bytes(&w.config, &bytes, &Device::flex()).expect("load");
    bench_inference(&actor, &w, &mut rng);
    bench_full_recompute(&policy.valid(), &w);
    std::process::ExitCode::SUCCESS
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
