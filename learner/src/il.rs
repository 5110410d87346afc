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
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use rand::Rng;
use rand_pcg::Pcg64Mcg;
use serde::Serialize;
use shm_schema::{EpisodeStatus, PolicyKind, TaskAssignment, TurnRecordHeader};
use simcore::dataset::EpisodeDataset;

use crate::checkpoint::{Checkpoint, RunState, Stage};
use crate::collect::{CollectSummary, EpisodeRecord, TaskSpec};
use crate::shards::{shard_ranges, sharded_gradients};
use crate::stage::StageCtx;
use crate::streams::{Purpose, stream};
use policy::{Policy, PolicyConfig, Sequence, episode_sequences};
use run_contract::config::IlSection;
use run_contract::tasks::TaskRange;

/// One labelled episode as the learner received it: an expert demonstration (the executed
/// tokens are the targets), a recovery demonstration (the same, less the perturbed turns) or
/// a DAgger rollout (each turn also carries the expert's label).
#[derive(Clone, Debug)]
pub struct Demo {
    /// Instruction token ids (padding removed).
    pub instruction: Vec<u32>,
    /// Action tokens executed per turn.
    pub turns: Vec<Vec<u32>>,
    /// The frame each turn observed.
    pub frames: Vec<Vec<u8>>,
    /// DAgger: the expert's chunk per turn, the targets (none for a demonstration).
    pub labels: Option<Vec<Vec<u32>>>,
    /// Recovery demonstration: per turn, whether a random chunk acted instead of the expert
    /// (then its tokens are context, not a target). Empty for the other kinds.
    pub perturbed: Vec<bool>,
}

impl Demo {
    /// Action tokens the loss predicts: every token of every turn (of every label for a DAgger
    /// rollout), in either paradigm.
    pub fn target_tokens(&self) -> usize {
        let targets = self.labels.as_ref().unwrap_or(&self.turns);
        let trained = |t: usize| !self.perturbed.get(t).copied().unwrap_or(false);
        (targets.iter().enumerate())
            .filter(|&(t, _)| trained(t))
            .map(|(_, turn)| turn.len())
            .sum()
    }

    /// A recovery demonstration from a labelled noisy-expert episode: a turn whose executed
    /// chunk is not its label was the perturbation's. `None` when no turn was the expert's.
    pub fn into_recovery(self) -> Option<Self> {
        let labels = self.labels?;
        let perturbed: Vec<bool> = (self.turns.iter().zip(&labels))
            .map(|(exec, label)| exec != label)
            .collect();
        perturbed.contains(&false).then_some(Self {
            labels: None,
            perturbed,
            ..self
        })
    }

    /// The episode's training sequences ([`episode_sequences`], or for a DAgger rollout
    /// [`policy::labelled_sequences`]), frame indices from 0.
    pub fn sequences(&self, pcfg: &PolicyConfig) -> Vec<Sequence> {
        match &self.labels {
            None if !self.perturbed.is_empty() => {
                policy::perturbed_sequences(pcfg, &self.instruction, &self.turns, &self.perturbed)
            }
            None => episode_sequences(pcfg, &self.instruction, &self.turns),
            Some(labels) => {
                policy::labelled_sequences(pcfg, &self.instruction, &self.turns, labels)
            }
        }
    }
}

/// One received turn: executed tokens, the label if any, and the frame.
type TurnData = (Vec<u32>, Option<Vec<u32>>, Vec<u8>);

/// Collects turn records into per-task demonstrations (a re-issued task's turns overwrite the
/// same slots: the expert is deterministic).
#[derive(Default)]
pub struct DemoBuffer {
    turns: BTreeMap<u64, BTreeMap<u32, TurnData>>,
}

impl DemoBuffer {
    /// Stores one turn record.
    pub fn push(&mut self, h: &TurnRecordHeader, frame: &[u8]) {
        self.turns
            .entry(h.task_id)
            .or_default()
            .insert(h.turn_index, (h.tokens(), h.label(), frame.to_vec()));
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
            let (mut tokens, mut labels, mut frames) = (Vec::new(), Vec::new(), Vec::new());
            for (t, l, f) in turns.into_values() {
                tokens.push(t);
                labels.push(l);
                frames.push(f);
            }
            // Labelled only when every turn is (a DAgger rollout).
            let labels = labels.into_iter().collect::<Option<Vec<_>>>();
            out.push(Demo {
                instruction: instruction.clone(),
                turns: tokens,
                frames,
                labels,
                perturbed: Vec::new(),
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
    /// The expert's demonstrations IL trained on (DAgger's aggregate starts with them).
    pub demos: Vec<Demo>,
}

/// A 64-bit digest of the model's parameter shapes (snapshots carry it, so an actor can tell a
/// snapshot of another architecture from its own).
pub fn shape_hash(policy: &Policy) -> u64 {
    let hex = crate::checkpoint::shape_hash(&crate::checkpoint::model_shape(policy));
    u64::from_str_radix(&hex[..16.min(hex.len())], 16).unwrap_or(0)
}

/// The RNG that draws IL step `step`'s batch: a function of the run seed and the step only.
fn step_rng(seed: u64, step: u64) -> Pcg64Mcg {
    stream(seed, Purpose::IlBatch, step)
}

/// Runs the IL stage: the random baseline (when asked), the expert's demonstrations, then the
/// training steps with a validation and checkpoint every `il.val_every`.
pub fn run_il(ctx: &mut StageCtx, il: &IlSection) -> Result<IlOutcome> {
    ctx.enter(TaskRange::Il);
    let train = ctx.dataset.split("train")?;
    let train = &train.dataset;
    let pcfg = ctx.cfg.policy_for_vocab(ctx.dataset.vocab()?.len());
    if ctx.opts.resume {
        IlLog::cut_back(ctx.run_dir)?;
    }
    let mut log = IlLog::open(ctx.run_dir)?;
    let random = random_baseline(ctx, il, &mut log)?;
    let mut demos = demonstrations(ctx, il.train_episodes, train)?;
    demos.extend(recovery_demonstrations(ctx, il, train)?);
    let trainer = Trainer::start(ctx, il, &pcfg, &mut log)?;
    let t_train = Instant::now();
    let (policy, last_val) = trainer.train(ctx, &demos, &mut log)?;
    log.plot(ctx.run_dir, il.steps)?;
    println!(
        "IL: {} steps in {:.1} s",
        il.steps,
        t_train.elapsed().as_secs_f64()
    );
    Ok(IlOutcome {
        policy,
        last_val,
        random,
        version: ctx.version,
        demos,
    })
}

/// `il_log.jsonl`, appended to, and the same lines as TensorBoard scalars (`il/...` for
/// training lines, `il_val/...` for validations, at the IL step).
struct IlLog(std::fs::File, crate::tensorboard::EventWriter);

impl IlLog {
    const NAME: &str = "il_log.jsonl";

    /// Cuts the log back to the newest IL checkpoint (to nothing without one) before a resume
    /// writes on: the random baseline, which the resumed run measures again, and the steps after
    /// the checkpoint, which it trains again, would otherwise appear twice.
    fn cut_back(run_dir: &Path) -> Result<()> {
        let step = match Checkpoint::latest_of_stage(run_dir, Stage::Il)? {
            Some(dir) => Checkpoint::read_meta(&dir)?.run.step,
            None => 0,
        };
        crate::jsonl::keep_lines(&run_dir.join(Self::NAME), |v| {
            let at = crate::jsonl::field_u64(v, "step");
            match v.get("kind").and_then(|k| k.as_str()) {
                Some("train") => at < step,
                Some("val") => at <= step,
                Some("resume") => at < step,
                _ => false,
            }
        })
    }

    fn open(run_dir: &Path) -> Result<Self> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(run_dir.join(Self::NAME))
            .context("opening il_log.jsonl")?;
        Ok(Self(
            file,
            crate::tensorboard::EventWriter::create(run_dir)?,
        ))
    }

    /// Draws `il_curves.png` from the log: training loss and token accuracy per step, and the
    /// validations' SR (± standard error, the random baseline beside it) and SPL; the figure
    /// also goes to TensorBoard at `step`.
    fn plot(&mut self, run_dir: &Path, step: u64) -> Result<()> {
        use crate::plots::{Curve, Second, save_panels, success_se};
        let lines: Vec<serde_json::Value> = crate::jsonl::read_lines(&run_dir.join(Self::NAME))?;
        let of_kind =
            |kind: &'static str| (lines.iter()).filter(move |l| l["kind"].as_str() == Some(kind));
        let train = |key: &str| -> Vec<(f64, f64)> {
            (of_kind("train"))
                .filter_map(|l| Some((l["step"].as_f64()?, l[key].as_f64()?)))
                .collect()
        };
        // (step, SR, SPL, episodes) of each validation.
        let vals: Vec<(f64, f64, f64, f64)> = (of_kind("val"))
            .filter_map(|l| {
                let s = &l["summary"];
                Some((
                    l["step"].as_f64()?,
                    s["sr"].as_f64()?,
                    s["spl"].as_f64()?,
                    s["episodes"].as_f64()?,
                ))
            })
            .collect();
        let random_sr = of_kind("random_baseline").find_map(|l| l["summary"]["sr"].as_f64());
        let span = |v: f64| {
            vals.first()
                .zip(vals.last())
                .map(|(a, b)| vec![(a.0, v), (b.0, v)])
        };
        let panels = [
            Curve::line(
                "IL loss",
                "cross-entropy, nats per action token",
                train("loss"),
            ),
            Curve::line(
                "action-token accuracy (training batch)",
                "share of tokens",
                train("accuracy"),
            ),
            Curve {
                band: (vals.iter())
                    .map(|&(x, sr, _, n)| {
                        let se = success_se(sr, n as usize);
                        (x, sr - se, sr + se)
                    })
                    .collect(),
                second: random_sr.and_then(span).map(|points| Second {
                    label: "random policy",
                    first_label: "policy (greedy)",
                    points,
                }),
                ..Curve::line(
                    "val SR (± standard error)",
                    "success rate",
                    vals.iter().map(|v| (v.0, v.1)).collect(),
                )
            },
            Curve::line("val SPL", "SPL", vals.iter().map(|v| (v.0, v.2)).collect()),
        ];
        let path = run_dir.join("il_curves.png");
        if save_panels(&path, "IL step", &panels)? {
            self.1.image_file(step, "figures/il_curves", &path)?;
        }
        Ok(())
    }

    fn write(&mut self, line: &LogLine) -> Result<()> {
        serde_json::to_writer(&mut self.0, line)?;
        self.0.write_all(b"\n")?;
        match line {
            LogLine::Train { step, .. } => self.1.json_line(*step, "il", line, &["step"]),
            LogLine::Val { step, summary, .. } => self.1.json_line(*step, "il_val", summary, &[]),
            LogLine::RandomBaseline { summary } => self.1.json_line(0, "random", summary, &[]),
            LogLine::Resume { .. } => Ok(()),
        }
    }
}

/// The uniform-random policy on the validation episodes, when `il.random_baseline` is set.
fn random_baseline(
    ctx: &mut StageCtx,
    il: &IlSection,
    log: &mut IlLog,
) -> Result<Option<CollectSummary>> {
    if !il.random_baseline {
        return Ok(None);
    }
    let (tasks, ids) = ctx.episode_tasks(TaskSpec {
        split: &il.val_split,
        episodes: il.val_episodes,
        kind: PolicyKind::Random,
        policy_version: 0,
        flags: TaskAssignment::FLAG_EVAL,
    })?;
    let (_, s) = ctx.run_tasks(tasks, &ids, "random_baseline.jsonl", &mut |_, _| {})?;
    println!(
        "random policy on {} ({} episodes): SR {:.3} OSR {:.3} SPL {:.3} nDTW {:.3} NE {:.2}",
        il.val_split, s.episodes, s.sr, s.osr, s.spl, s.ndtw, s.ne
    );
    log.write(&LogLine::RandomBaseline { summary: &s })?;
    Ok(Some(s))
}

/// Each task's instruction tokens (padding removed) by task id; `split` holds the tasks'
/// episodes.
pub fn task_instructions(
    tasks: &[TaskAssignment],
    split: &EpisodeDataset,
) -> BTreeMap<u64, Vec<u32>> {
    (tasks.iter())
        .map(|t| {
            let e = &split.episodes[t.episode.index as usize];
            (t.task_id, e.instruction.unpadded_tokens())
        })
        .collect()
}

/// The expert on the first `episodes` training episodes (0: all), streamed turn by turn:
/// every complete episode.
pub fn demonstrations(
    ctx: &mut StageCtx,
    episodes: usize,
    train: &EpisodeDataset,
) -> Result<Vec<Demo>> {
    let (tasks, ids) = ctx.episode_tasks(TaskSpec {
        split: "train",
        episodes,
        kind: PolicyKind::Expert,
        policy_version: 0,
        flags: 0,
    })?;
    let instr = task_instructions(&tasks, train);
    let mut buffer = DemoBuffer::default();
    let (records, s) = ctx.run_tasks(tasks, &ids, "demonstrations.jsonl", &mut |h, f| {
        buffer.push(h, f)
    })?;
    let expected: BTreeMap<u64, (Vec<u32>, u32)> = records
        .iter()
        .filter(|r| r.status == EpisodeStatus::Success)
        .map(|r| (r.task_id, (instr[&r.task_id].clone(), r.turns)))
        .collect();
    let (demos, incomplete) = buffer.finish(&expected);
    let turns: usize = demos.iter().map(|d| d.turns.len()).sum();
    // Where a split has gt actions the actors replay them on simcore's navmesh, which may not
    // reach the goal (habitat's navmesh differs): such episodes are no demonstration.
    let source = match ctx.dataset.split("train")?.gt_source {
        simcore::benchmark::GtSource::Dataset => "the dataset's gt actions",
        simcore::benchmark::GtSource::Expert => "simcore's expert",
    };
    println!(
        "demonstrations: {} of {} episodes succeeded replaying {source}, {turns} turns in {:.1} s ({incomplete} incomplete dropped, {} turn records)",
        expected.len(),
        records.len(),
        s.seconds,
        s.turn_records
    );
    anyhow::ensure!(!demos.is_empty(), "no complete demonstration arrived");
    Ok(demos)
}

/// The turns expected of each labelled episode that ran, whatever its end (errors carry no
/// labels): DAgger's rollouts and recovery demonstrations.
pub fn expected_turns(
    records: &[EpisodeRecord],
    instructions: &BTreeMap<u64, Vec<u32>>,
) -> BTreeMap<u64, (Vec<u32>, u32)> {
    records
        .iter()
        .filter(|r| r.status != EpisodeStatus::Error && r.turns > 0)
        .map(|r| (r.task_id, (instructions[&r.task_id].clone(), r.turns)))
        .collect()
}

/// `il.recovery_passes` noisy passes of the expert over the same training episodes (DART):
/// every complete episode, each turn labelled with the expert's chunk from its pose. Episodes
/// that end early (a perturbation left too few steps) still teach every turn they took.
pub fn recovery_demonstrations(
    ctx: &mut StageCtx,
    il: &IlSection,
    train: &EpisodeDataset,
) -> Result<Vec<Demo>> {
    if il.recovery_passes == 0 {
        return Ok(Vec::new());
    }
    let mut tasks = Vec::new();
    let mut ids = Vec::new();
    // A pass's task ids are new, and so are the episodes' seeds drawn from them.
    for _ in 0..il.recovery_passes {
        let (t, i) = ctx.episode_tasks(TaskSpec {
            split: "train",
            episodes: il.train_episodes,
            kind: PolicyKind::NoisyExpert,
            policy_version: 0,
            flags: 0,
        })?;
        tasks.extend(t);
        ids.extend(i);
    }
    for t in &mut tasks {
        t.expert_mix = 1.0 - il.recovery_noise;
    }
    let instr = task_instructions(&tasks, train);
    let mut buffer = DemoBuffer::default();
    let log = "recovery_demonstrations.jsonl";
    let (records, s) = ctx.run_tasks(tasks, &ids, log, &mut |h, f| buffer.push(h, f))?;
    let (labelled, incomplete) = buffer.finish(&expected_turns(&records, &instr));
    anyhow::ensure!(
        labelled.iter().all(|d| d.labels.is_some()),
        "a recovery demonstration arrived without the expert's labels"
    );
    let demos: Vec<Demo> = labelled
        .into_iter()
        .filter_map(Demo::into_recovery)
        .collect();
    let turns: usize = demos.iter().map(|d| d.turns.len()).sum();
    let perturbed: usize = demos
        .iter()
        .flat_map(|d| &d.perturbed)
        .filter(|&&p| p)
        .count();
    println!(
        "recovery demonstrations: {} episodes ({} passes, noise {}), SR {:.3}, {turns} turns of which {perturbed} perturbed, in {:.1} s ({incomplete} incomplete dropped)",
        demos.len(),
        il.recovery_passes,
        il.recovery_noise,
        s.sr,
        s.seconds
    );
    Ok(demos)
}

/// The policy being trained, its optimiser and where training starts.
struct Trainer<'s> {
    il: &'s IlSection,
    pcfg: PolicyConfig,
    policy: Policy,
    optim: ModuleOptimizer,
    first_step: u64,
    seed: u64,
    shards: usize,
}

/// One training step's figures.
pub struct StepStats {
    /// Mean cross-entropy per action token.
    pub loss: f64,
    /// Share of action tokens whose argmax is the target.
    pub accuracy: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
    /// Action tokens in the batch.
    pub tokens: usize,
}

/// Stops training on a non-finite loss or gradient norm: the error says where (`what`), the
/// values, and the newest checkpoint of the run, the last good state.
pub fn ensure_finite(what: &str, loss: f64, grad_norm: f32, run_dir: &Path) -> Result<()> {
    if loss.is_finite() && grad_norm.is_finite() {
        return Ok(());
    }
    let last = last_good_checkpoint(run_dir);
    anyhow::bail!(
        "{what}: non-finite training signal (loss {loss}, gradient norm {grad_norm}); training stopped before applying it; last good checkpoint: {last}"
    )
}

/// The run's newest checkpoint, for an error that stops training ("none yet" before the first).
pub fn last_good_checkpoint(run_dir: &Path) -> String {
    Checkpoint::latest(run_dir)
        .ok()
        .flatten()
        .map_or_else(|| "none yet".to_string(), |p| p.display().to_string())
}

/// A validation's one-line report: `<what>: val (<split>, greedy) SR … (<n> episodes, <s> s)`.
pub fn val_line(what: &str, split: &str, v: &CollectSummary) -> String {
    format!(
        "{what}: val ({split}, greedy) SR {:.3} OSR {:.3} SPL {:.3} nDTW {:.3} NE {:.2} ({} episodes{}, {:.1} s)",
        v.sr,
        v.osr,
        v.spl,
        v.ndtw,
        v.ne,
        v.episodes,
        crate::collect::episode_notes(v),
        v.seconds
    )
}

/// One imitation step, as IL and DAgger take it: a batch of `batch_episodes` episodes drawn
/// uniformly (with replacement) from the labelled episodes, every action token a target, the
/// loss their mean over the whole batch, back-propagated in `shards` and clipped to
/// `max_grad_norm`.
pub struct ImitationStep<'c> {
    /// The policy's architecture (paradigm and history frames shape the sequences).
    pub pcfg: &'c PolicyConfig,
    /// Episodes per batch.
    pub batch_episodes: usize,
    /// Gradient shards (threads).
    pub shards: usize,
    /// Global gradient-norm clip.
    pub max_grad_norm: f32,
}

impl ImitationStep<'_> {
    /// The clipped gradients of a batch drawn from `episodes` by `rng`.
    pub fn gradients(
        &self,
        policy: &Policy,
        episodes: &[Demo],
        rng: &mut Pcg64Mcg,
    ) -> Result<(GradientsParams, StepStats)> {
        anyhow::ensure!(!episodes.is_empty(), "no labelled episode to train on");
        let batch: Vec<&Demo> = (0..self.batch_episodes)
            .map(|_| &episodes[rng.random_range(0..episodes.len())])
            .collect();
        let targets: Vec<usize> = batch.iter().map(|d| d.target_tokens()).collect();
        let n = (targets.iter().sum::<usize>() as f32).max(1.0);
        let parts: Vec<(Vec<Sequence>, Vec<&[u8]>)> = shard_ranges(&targets, self.shards)
            .into_iter()
            .map(|r| shard_inputs(self.pcfg, &batch[r]))
            .collect();
        let (mut grads, shards) = sharded_gradients(policy, parts, |p, (seqs, frames)| {
            let out = p.forward_sequence(&seqs, &frames)?;
            let loss = out.target_log_probs(1.0).sum().neg().div_scalar(n);
            let hits = token_hits(&out);
            let value = f64::from(loss.clone().into_scalar::<f32>());
            Ok((loss, (value, hits)))
        })?;
        let loss: f64 = shards.iter().map(|s| s.0).sum();
        let accuracy = shards.iter().map(|s| s.1).sum::<f64>() / f64::from(n);
        let grad_norm = crate::grpo::clip_global_norm(policy, &mut grads, self.max_grad_norm);
        let st = StepStats {
            loss,
            accuracy,
            grad_norm,
            tokens: n as usize,
        };
        Ok((grads, st))
    }
}

impl<'s> Trainer<'s> {
    /// A fresh policy seeded by the run seed, or with `opts.resume` the newest IL checkpoint's
    /// weights, optimiser state and step (the policy version follows from the step).
    fn start(
        ctx: &mut StageCtx,
        il: &'s IlSection,
        pcfg: &PolicyConfig,
        log: &mut IlLog,
    ) -> Result<Self> {
        let device = ctx.cfg.run.device.device().autodiff();
        // Seed the backend so initial weights (and so the run) follow the run seed.
        device.seed(ctx.cfg.run.seed);
        let mut t = Self {
            il,
            pcfg: pcfg.clone(),
            policy: Policy::new(pcfg, &device)?,
            optim: il_optimizer(il),
            first_step: 0,
            seed: ctx.cfg.run.seed,
            shards: ctx.cfg.run.grad_shards,
        };
        if ctx.opts.resume {
            t.resume(ctx, &device, log)?;
        }
        Ok(t)
    }

    fn resume(&mut self, ctx: &mut StageCtx, device: &Device, log: &mut IlLog) -> Result<()> {
        let run_dir = ctx.run_dir;
        let newest = Checkpoint::latest_of_stage(run_dir, Stage::Il)
            .with_context(|| format!("resuming from {}", run_dir.display()))?;
        let loaded = newest
            .map(|dir| Checkpoint::load(&dir, device).map(|(p, st, m)| (dir, p, st, m)))
            .transpose()
            .with_context(|| format!("resuming from {}", run_dir.display()))?;
        let Some((dir, p, state, meta)) = loaded else {
            println!(
                "IL: nothing to resume in {}, starting at step 0",
                run_dir.display()
            );
            return Ok(());
        };
        self.policy = p;
        self.optim = state
            .with_context(|| format!("{}: no optimiser state to resume", dir.display()))?
            .apply(il_optimizer(self.il));
        self.first_step = meta.run.step;
        // The version the checkpoint's validation published: the resumed run publishes the
        // next validations under the numbers the uninterrupted run gives them.
        ctx.version = meta.run.policy_version;
        // Likewise task ids (an episode's seed derives from its task id): the demonstrations
        // collected again took the ids they had, the validations before the checkpoint are not
        // run again.
        ctx.next_task = ctx.next_task.max(meta.run.next_task);
        println!(
            "IL resumed from {} (step {} of {})",
            dir.display(),
            self.first_step,
            self.il.steps
        );
        log.write(&LogLine::Resume {
            step: self.first_step,
            checkpoint: dir.display().to_string(),
        })
    }

    /// Steps from `first_step` to `il.steps`, validating and checkpointing on the way; returns
    /// the trained policy and the last validation.
    fn train(
        mut self,
        ctx: &mut StageCtx,
        demos: &[Demo],
        log: &mut IlLog,
    ) -> Result<(Policy, CollectSummary)> {
        let il = self.il;
        let pb = crate::console::bar(
            il.steps,
            "IL [{bar:30}] {pos}/{len} steps, {per_sec} ({eta}) {msg}",
        );
        pb.set_position(self.first_step);
        let mut last_val = CollectSummary::default();
        let (mut tok_window, mut t_window) = (0usize, Instant::now());
        for step in self.first_step..il.steps {
            ctx.check_stop(|| format!("at IL step {step}"))?;
            let (grads, st) = self.gradients(demos, step)?;
            ensure_finite(
                &format!("IL step {step}"),
                st.loss,
                st.grad_norm,
                ctx.run_dir,
            )?;
            let lr = il.lr_at(step);
            self.policy = self.optim.step(lr, self.policy, grads);
            tok_window += st.tokens;
            if step % 10 == 0 || step + 1 == il.steps {
                let tps = tok_window as f64 / t_window.elapsed().as_secs_f64().max(1e-9);
                log.write(&LogLine::Train {
                    step,
                    loss: st.loss,
                    accuracy: st.accuracy,
                    lr,
                    grad_norm: st.grad_norm,
                    tokens_per_s: tps,
                })?;
                pb.set_message(format!("loss {:.3} acc {:.2}", st.loss, st.accuracy));
                (tok_window, t_window) = (0, Instant::now());
            }
            pb.inc(1);
            if (step + 1) % il.val_every == 0 || step + 1 == il.steps {
                last_val = pb.suspend(|| self.validate(ctx, step + 1))?;
                log.write(&LogLine::Val {
                    step: step + 1,
                    policy_version: ctx.version,
                    summary: &last_val,
                })?;
                self.checkpoint(ctx, step + 1, &last_val)?;
            }
        }
        if self.first_step >= il.steps && il.steps > 0 {
            // Resumed after its last step: only the final policy's validation is left to do.
            last_val = ctx.validate(&self.policy, &il.val_split, il.val_episodes)?;
        }
        pb.finish_and_clear();
        Ok((self.policy, last_val))
    }

    /// The clipped gradients of step `step`'s batch (drawn by `step_rng(seed, step)`).
    fn gradients(&self, demos: &[Demo], step: u64) -> Result<(GradientsParams, StepStats)> {
        let recipe = ImitationStep {
            pcfg: &self.pcfg,
            batch_episodes: self.il.batch_episodes,
            shards: self.shards,
            max_grad_norm: self.il.max_grad_norm,
        };
        recipe.gradients(&self.policy, demos, &mut step_rng(self.seed, step))
    }

    /// Validates the policy after `steps` steps and prints the result.
    fn validate(&self, ctx: &mut StageCtx, steps: u64) -> Result<CollectSummary> {
        let il = self.il;
        let v = ctx.validate(&self.policy, &il.val_split, il.val_episodes)?;
        println!(
            "{}",
            val_line(&format!("IL step {steps}"), &il.val_split, &v)
        );
        Ok(v)
    }

    /// Saves the checkpoint of step `steps` (then the testing hook may exit).
    fn checkpoint(&self, ctx: &StageCtx, steps: u64, val: &CollectSummary) -> Result<()> {
        let state = RunState {
            step: steps,
            epoch: 0,
            iteration: 0,
            stage: Stage::Il,
            // Batches come from `step_rng(seed, step)`: the seed and next step are the state.
            rng_state: vec![self.seed, steps],
            schema_version: shm_schema::LAYOUT_VERSION,
            policy_version: ctx.version,
            next_task: ctx.next_task,
            metrics: val.as_metrics(),
        };
        Checkpoint::save_step(ctx.run_dir, &self.policy, Some(&self.optim), &state)
            .context("saving a checkpoint")?;
        ctx.opts.checkpoint_written(Stage::Il, steps);
        Ok(())
    }
}

/// IL's AdamW, before any step (a resume applies its saved state to it).
fn il_optimizer(il: &IlSection) -> ModuleOptimizer {
    AdamWConfig::new().with_weight_decay(il.weight_decay).init()
}

/// One shard's sequences and frames: each demonstration's sequences with their frame indices
/// shifted past the frames of the demonstrations before it.
fn shard_inputs<'d>(pcfg: &PolicyConfig, demos: &[&'d Demo]) -> (Vec<Sequence>, Vec<&'d [u8]>) {
    let (mut seqs, mut frames) = (Vec::new(), Vec::<&[u8]>::new());
    for d in demos {
        let base = frames.len();
        frames.extend(d.frames.iter().map(|f| f.as_slice()));
        for mut s in d.sequences(pcfg) {
            s.shift_frames(base);
            seqs.push(s);
        }
    }
    (seqs, frames)
}

/// Fraction of target positions whose argmax is the target.
fn token_hits(out: &policy::SequenceOutput) -> f64 {
    let pred = out.logits.clone().argmax(2).squeeze_dim::<2>(2);
    let hit = pred.equal(out.targets.clone()).float() * out.mask.clone();
    f64::from(hit.sum().into_scalar::<f32>())
}

#[cfg(test)]
mod tests {
    use super::*;
    use policy::{Paradigm, SeqItem};

    #[test]
    fn a_recovery_demonstration_trains_on_the_expert_turns_only() {
        // Turn 1 was the perturbation's (executed 3, labelled 0 0), turn 0 and 2 the expert's.
        let noisy = Demo {
            instruction: vec![5, 6],
            turns: vec![vec![0, 10], vec![3, 10], vec![9]],
            frames: vec![vec![0; 3]; 3],
            labels: Some(vec![vec![0, 10], vec![0, 0, 10], vec![9]]),
            perturbed: Vec::new(),
        };
        let demo = noisy.clone().into_recovery().unwrap();
        assert_eq!(demo.perturbed, vec![false, true, false]);
        assert_eq!(demo.labels, None);
        assert_eq!(demo.target_tokens(), 3, "turns 0 and 2");
        let pcfg = PolicyConfig::default();
        assert_eq!(pcfg.paradigm, Paradigm::MultiTurn);
        let seqs = demo.sequences(&pcfg);
        use SeqItem::{Action as A, Frame as F, Given as G};
        assert_eq!(seqs.len(), 1, "one sequence, as a demonstration");
        assert_eq!(
            seqs[0].items,
            vec![F(0), A(0), A(10), F(1), G(3), G(10), F(2), A(9)],
            "the perturbed turn is context, as executed"
        );
        let single = PolicyConfig {
            paradigm: Paradigm::SingleTurn,
            ..pcfg
        };
        assert_eq!(demo.sequences(&single).len(), 2, "one per expert turn");
        // An episode whose every turn was perturbed teaches nothing.
        let all_random = Demo {
            labels: Some(vec![vec![1, 10], vec![1, 10], vec![2, 10]]),
            ..noisy
        };
        assert!(all_random.into_recovery().is_none());
    }
}
