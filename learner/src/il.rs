//! Imitation learning (the paper's stage 1): the actors run the expert on training episodes and
//! stream every turn (frame + action tokens); the learner trains the policy with cross-entropy
//! on the action tokens only (instruction and observation positions carry no loss), AdamW with
//! warm-up + cosine learning rate and global-norm gradient clipping, and validates every K steps
//! by publishing a snapshot that the actors run greedily on the validation split.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::optim::AdamWConfig;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;
use shm_schema::{PolicyKind, TaskAssignment, TurnRecordHeader};
use simcore::datagen::{DatasetConfig, split_files};
use simcore::dataset::EpisodeDataset;
use transport::LearnerEndpoint;

use crate::checkpoint::{Checkpoint, RunState, Stage};
use crate::collect::{CollectSummary, episode_tasks, run_tasks};
use crate::config::{IlSection, RunConfig};
use crate::policy::{Policy, Sequence, episode_sequences};
use crate::scheduler::Scheduler;
use crate::shards::{shard_ranges, sharded_gradients};

/// One expert episode as the learner received it.
#[derive(Clone, Debug)]
pub struct Demo {
    /// Instruction token ids (padding removed).
    pub instruction: Vec<u32>,
    /// Action tokens per turn.
    pub turns: Vec<Vec<u32>>,
    /// The frame each turn observed.
    pub frames: Vec<Vec<u8>>,
}

impl Demo {
    /// Action tokens the loss predicts: every token of every turn, in either paradigm.
    pub fn target_tokens(&self) -> usize {
        self.turns.iter().map(Vec::len).sum()
    }
}

/// One received turn: action tokens and the frame.
type TurnData = (Vec<u32>, Vec<u8>);

/// Collects turn records into per-task demonstrations (a re-issued task's turns overwrite the
/// same slots: the expert is deterministic).
#[derive(Default)]
pub struct DemoBuffer {
    turns: BTreeMap<u64, BTreeMap<u32, TurnData>>,
}

impl DemoBuffer {
    /// Stores one turn record.
    pub fn push(&mut self, h: &TurnRecordHeader, frame: &[u8]) {
        let n = (h.n_tokens as usize).min(h.action_tokens.len());
        let tokens = h.action_tokens[..n].iter().map(|&t| u32::from(t)).collect();
        self.turns
            .entry(h.task_id)
            .or_default()
            .insert(h.turn_index, (tokens, frame.to_vec()));
    }

    /// The demonstrations whose turns are complete (`0..n_turns` all present).
    pub fn finish(mut self, expected: &BTreeMap<u64, (Vec<u32>, u32)>) -> (Vec<Demo>, usize) {
        let mut out = Vec::new();
        let mut incomplete = 0;
        for (task, (instruction, n_turns)) in expected {
            let Some(turns) = self.turns.remove(task) else {
                incomplete += 1;
                continue;
            };
            if turns.len() != *n_turns as usize
                || !turns.keys().copied().eq(0..*n_turns)
                || *n_turns == 0
            {
                incomplete += 1;
                continue;
            }
            let (tokens, frames) = turns.into_values().unzip();
            out.push(Demo {
                instruction: instruction.clone(),
                turns: tokens,
                frames,
            });
        }
        (out, incomplete)
    }
}

/// A line of `il_log.jsonl`.
#[derive(Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum LogLine<'a> {
    Train {
        step: u64,
        loss: f64,
        accuracy: f64,
        lr: f64,
        grad_norm: f32,
        tokens_per_s: f64,
    },
    Val {
        step: u64,
        policy_version: u64,
        summary: &'a CollectSummary,
    },
    RandomBaseline {
        summary: &'a CollectSummary,
    },
    /// The run was resumed from `checkpoint` at `step`: later lines continue from there.
    Resume {
        step: u64,
        checkpoint: String,
    },
}

/// What IL produced.
pub struct IlOutcome {
    /// The trained policy (on the training device).
    pub policy: Policy,
    /// The last validation.
    pub last_val: CollectSummary,
    /// The random policy on the same validation episodes, if run.
    pub random: Option<CollectSummary>,
    /// Policy version of the last published snapshot.
    pub version: u64,
}

/// Publishes `policy` as `version` and runs the validation episodes greedily through the actors,
/// numbering their tasks from `*next_task` (advanced past them).
#[allow(clippy::too_many_arguments)]
pub fn validate(
    endpoint: &mut dyn LearnerEndpoint,
    sched: &mut Scheduler,
    cfg: &RunConfig,
    dataset: &DatasetConfig,
    split: &str,
    episodes: usize,
    policy: &Policy,
    version: u64,
    next_task: &mut u64,
    run_dir: &Path,
    stop: &dyn Fn() -> bool,
) -> Result<CollectSummary> {
    let bytes = policy.to_bytes()?;
    endpoint
        .publish_policy(version, shape_hash(policy), &bytes)
        .context("publishing the policy snapshot")?;
    let (tasks, ids) = episode_tasks(
        cfg,
        dataset,
        split,
        episodes,
        PolicyKind::LearnerSnapshot,
        version,
        TaskAssignment::FLAG_EVAL | TaskAssignment::FLAG_GREEDY,
        *next_task,
    )?;
    *next_task += tasks.len() as u64;
    let (_, summary) = run_tasks(
        endpoint,
        sched,
        cfg,
        tasks,
        &ids,
        run_dir,
        &format!("val_{version:04}.jsonl"),
        &mut |_, _| {},
        stop,
    )?;
    Ok(summary)
}

/// A 64-bit digest of the model's parameter shapes (snapshots carry it, so an actor can tell a
/// snapshot of another architecture from its own).
pub fn shape_hash(policy: &Policy) -> u64 {
    let hex = crate::checkpoint::shape_hash(&crate::checkpoint::model_shape(policy));
    u64::from_str_radix(&hex[..16.min(hex.len())], 16).unwrap_or(0)
}

/// How the training stages start, for IL and RL alike.
#[derive(Clone, Debug, Default)]
pub struct StageOptions {
    /// Continue from the run directory's newest checkpoint of each stage (weights, AdamW
    /// state, step or iteration). IL batches come from a per-step RNG and RL batches and
    /// updates from per-iteration ones, so the resumed run does exactly what the uninterrupted
    /// one would have.
    pub resume: bool,
    /// Testing hook: exit the process (code 137) right after the checkpoint of this IL step
    /// or RL iteration.
    pub exit_after_checkpoint: Option<(Stage, u64)>,
}

impl StageOptions {
    /// Carries out the testing hook after the checkpoint of `stage` at `at`.
    pub fn checkpoint_written(&self, stage: Stage, at: u64) {
        if self.exit_after_checkpoint == Some((stage, at)) {
            tracing::error!("testing hook: exiting after the {stage} checkpoint of {at}");
            std::process::exit(137);
        }
    }
}

/// The RNG that draws IL step `step`'s batch: a function of the run seed and the step only.
fn step_rng(seed: u64, step: u64) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64((seed ^ 0x11).wrapping_add(step.wrapping_mul(0x9e37_79b9_7f4a_7c15)))
}

/// Runs the IL stage.
#[allow(clippy::too_many_arguments)]
pub fn run_il(
    endpoint: &mut dyn LearnerEndpoint,
    sched: &mut Scheduler,
    cfg: &RunConfig,
    il: &IlSection,
    dataset: &DatasetConfig,
    run_dir: &Path,
    opts: &StageOptions,
    stop: &dyn Fn() -> bool,
) -> Result<IlOutcome> {
    let (ep_path, _) = split_files(&dataset.out_dir, "train");
    let train = EpisodeDataset::read(&ep_path)?;
    let pcfg = cfg.policy_for_vocab(train.instruction_vocab.len());
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(run_dir.join("il_log.jsonl"))
        .context("opening il_log.jsonl")?;
    let mut write = |line: &LogLine| -> Result<()> {
        serde_json::to_writer(&mut log, line)?;
        log.write_all(b"\n")?;
        Ok(())
    };
    let mut next_task = 1_000_000u64;

    let random = if il.random_baseline {
        let (tasks, ids) = episode_tasks(
            cfg,
            dataset,
            &il.val_split,
            il.val_episodes,
            PolicyKind::Random,
            0,
            TaskAssignment::FLAG_EVAL,
            next_task,
        )?;
        next_task += tasks.len() as u64;
        let (_, s) = run_tasks(
            endpoint,
            sched,
            cfg,
            tasks,
            &ids,
            run_dir,
            "random_baseline.jsonl",
            &mut |_, _| {},
            stop,
        )?;
        println!(
            "random policy on {} ({} episodes): SR {:.3} OSR {:.3} SPL {:.3} nDTW {:.3} NE {:.2}",
            il.val_split, s.episodes, s.sr, s.osr, s.spl, s.ndtw, s.ne
        );
        write(&LogLine::RandomBaseline { summary: &s })?;
        Some(s)
    } else {
        None
    };

    // Demonstrations: the expert on the training episodes, streamed turn by turn.
    let (tasks, ids) = episode_tasks(
        cfg,
        dataset,
        "train",
        il.train_episodes,
        PolicyKind::Expert,
        0,
        0,
        next_task,
    )?;
    next_task += tasks.len() as u64;
    let by_id: BTreeMap<&str, &simcore::dataset::Episode> = train
        .episodes
        .iter()
        .map(|e| (e.episode_id.as_str(), e))
        .collect();
    let instr: BTreeMap<u64, Vec<u32>> = tasks
        .iter()
        .zip(&ids)
        .map(|(t, id)| (t.task_id, by_id[id.as_str()].instruction.unpadded_tokens()))
        .collect();
    let mut buffer = DemoBuffer::default();
    let (records, s) = run_tasks(
        endpoint,
        sched,
        cfg,
        tasks,
        &ids,
        run_dir,
        "demonstrations.jsonl",
        &mut |h, f| buffer.push(h, f),
        stop,
    )?;
    let expected: BTreeMap<u64, (Vec<u32>, u32)> = records
        .iter()
        .filter(|r| r.status == "success")
        .map(|r| (r.task_id, (instr[&r.task_id].clone(), r.turns)))
        .collect();
    let (demos, incomplete) = buffer.finish(&expected);
    let turns: usize = demos.iter().map(|d| d.turns.len()).sum();
    println!(
        "demonstrations: {} expert episodes, {turns} turns in {:.1} s ({incomplete} incomplete dropped, {} turn records)",
        demos.len(),
        s.seconds,
        s.turn_records
    );
    anyhow::ensure!(!demos.is_empty(), "no complete demonstration arrived");

    let device = cfg.run.device.device().autodiff();
    // Seed the backend so initial weights (and so the run) follow the run seed.
    device.seed(cfg.run.seed);
    let mut policy = Policy::new(&pcfg, &device)?;
    let mut optim = AdamWConfig::new().with_weight_decay(il.weight_decay).init();
    let mut first_step = 0;
    let mut version = 0u64;
    if opts.resume {
        let newest = Checkpoint::latest_of_stage(run_dir, Stage::Il)
            .with_context(|| format!("resuming from {}", run_dir.display()))?;
        let loaded = newest
            .map(|dir| Checkpoint::load(&dir, &device).map(|(p, st, m)| (dir, p, st, m)))
            .transpose()
            .with_context(|| format!("resuming from {}", run_dir.display()))?;
        match loaded {
            Some((dir, p, state, meta)) => {
                policy = p;
                optim = state
                    .with_context(|| format!("{}: no optimiser state to resume", dir.display()))?
                    .apply(optim);
                first_step = meta.run.step;
                version = first_step.div_ceil(il.val_every) + 1;
                println!(
                    "IL resumed from {} (step {first_step} of {})",
                    dir.display(),
                    il.steps
                );
                write(&LogLine::Resume {
                    step: first_step,
                    checkpoint: dir.display().to_string(),
                })?;
            }
            None => println!(
                "IL: nothing to resume in {}, starting at step 0",
                run_dir.display()
            ),
        }
    }
    let pb = indicatif::ProgressBar::new(il.steps);
    pb.set_style(
        indicatif::ProgressStyle::with_template("IL [{bar:30}] {pos}/{len} steps ({eta}) {msg}")
            .expect("static template"),
    );
    pb.set_position(first_step);
    let mut last_val = CollectSummary::default();
    let t_train = Instant::now();
    let (mut tok_window, mut t_window) = (0usize, Instant::now());
    for step in first_step..il.steps {
        if stop() {
            anyhow::bail!("interrupted at IL step {step}");
        }
        let mut rng = step_rng(cfg.run.seed, step);
        let batch: Vec<&Demo> = (0..il.batch_episodes)
            .map(|_| &demos[rng.random_range(0..demos.len())])
            .collect();
        let (loss, acc, n_tok, grads) = {
            // Every action token is a target; the loss is their mean over the whole batch.
            let targets: Vec<usize> = batch.iter().map(|d| d.target_tokens()).collect();
            let n = (targets.iter().sum::<usize>() as f32).max(1.0);
            let parts: Vec<(Vec<Sequence>, Vec<&[u8]>)> =
                shard_ranges(&targets, cfg.run.grad_shards)
                    .into_iter()
                    .map(|r| {
                        let (mut seqs, mut frames) = (Vec::new(), Vec::<&[u8]>::new());
                        for d in &batch[r] {
                            let base = frames.len();
                            frames.extend(d.frames.iter().map(|f| f.as_slice()));
                            for mut s in episode_sequences(&pcfg, &d.instruction, &d.turns) {
                                s.shift_frames(base);
                                seqs.push(s);
                            }
                        }
                        (seqs, frames)
                    })
                    .collect();
            let (mut grads, shards) = sharded_gradients(&policy, parts, |p, (seqs, frames)| {
                let out = p.forward_sequence(&seqs, &frames)?;
                let loss = out.target_log_probs(1.0).sum().neg().div_scalar(n);
                let hits = token_hits(&out);
                let value = f64::from(loss.clone().into_scalar::<f32>());
                Ok((loss, (value, hits)))
            })?;
            let value: f64 = shards.iter().map(|s| s.0).sum();
            let acc = shards.iter().map(|s| s.1).sum::<f64>() / f64::from(n);
            let norm = crate::grpo::clip_global_norm(&policy, &mut grads, il.max_grad_norm);
            ((value, norm), acc, n as usize, grads)
        };
        let lr = il.lr_at(step);
        policy = optim.step(lr, policy, grads);
        tok_window += n_tok;
        if step % 10 == 0 || step + 1 == il.steps {
            let tps = tok_window as f64 / t_window.elapsed().as_secs_f64().max(1e-9);
            write(&LogLine::Train {
                step,
                loss: loss.0,
                accuracy: acc,
                lr,
                grad_norm: loss.1,
                tokens_per_s: tps,
            })?;
            pb.set_message(format!("loss {:.3} acc {:.2}", loss.0, acc));
            (tok_window, t_window) = (0, Instant::now());
        }
        pb.inc(1);
        let last = step + 1 == il.steps;
        if (step + 1) % il.val_every == 0 || last {
            version += 1;
            pb.suspend(|| -> Result<()> {
                last_val = validate(endpoint, sched, cfg, dataset, &il.val_split, il.val_episodes, &policy, version, &mut next_task, run_dir, stop)?;
                println!(
                    "IL step {}: val ({}, greedy) SR {:.3} OSR {:.3} SPL {:.3} nDTW {:.3} NE {:.2} ({} episodes, {:.1} s)",
                    step + 1,
                    il.val_split,
                    last_val.sr,
                    last_val.osr,
                    last_val.spl,
                    last_val.ndtw,
                    last_val.ne,
                    last_val.episodes,
                    last_val.seconds
                );
                Ok(())
            })?;
            write(&LogLine::Val {
                step: step + 1,
                policy_version: version,
                summary: &last_val,
            })?;
            let state = RunState {
                step: step + 1,
                epoch: 0,
                iteration: 0,
                stage: Stage::Il,
                // Batches come from `step_rng(seed, step)`: the seed and next step are the state.
                rng_state: vec![cfg.run.seed, step + 1],
                schema_version: shm_schema::LAYOUT_VERSION,
                policy_version: version,
                next_task,
                metrics: last_val.as_metrics(),
            };
            Checkpoint::save_step(run_dir, &policy, Some(&optim), &state)
                .context("saving a checkpoint")?;
            opts.checkpoint_written(Stage::Il, step + 1);
        }
    }
    if first_step >= il.steps && il.steps > 0 {
        // Resumed after its last step: only the final policy's validation is left to do.
        version += 1;
        last_val = validate(
            endpoint,
            sched,
            cfg,
            dataset,
            &il.val_split,
            il.val_episodes,
            &policy,
            version,
            &mut next_task,
            run_dir,
            stop,
        )?;
    }
    pb.finish_and_clear();
    println!(
        "IL: {} steps in {:.1} s",
        il.steps,
        t_train.elapsed().as_secs_f64()
    );
    Ok(IlOutcome {
        policy,
        last_val,
        random,
        version,
    })
}

/// Fraction of target positions whose argmax is the target.
fn token_hits(out: &crate::policy::SequenceOutput) -> f64 {
    let pred = out.logits.clone().argmax(2).squeeze_dim::<2>(2);
    let hit = pred.equal(out.targets.clone()).float() * out.mask.clone();
    f64::from(hit.sum().into_scalar::<f32>())
}
