//! Multi-turn GRPO (the paper's stage 2). Each iteration publishes the current policy, hands
//! P training instructions × G rollouts to the actors (sampled at the rollout temperature;
//! staleness 0 asks for exactly that version, k > 0 lets batches be generated up to k versions
//! ahead of their update), collects every turn's frame, action tokens and behaviour log-probs,
//! re-rolls groups without a success (dynamic sampling, [`batch`]), optionally filters
//! zero-variance groups (DAPO), computes group-relative advantages from the episode rewards and
//! minimises the clipped surrogate ([`update`]). Early-stopped rollouts (budget
//! min(α·|τ*|, cap)) are failures with reward 0. Greedy validation runs every K iterations;
//! curves go to PNG.

mod batch;
mod ema;
mod resume;
mod update;

use std::collections::{BTreeMap, VecDeque};
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::optim::{AdamWConfig, ModuleOptimizer};
use policy::{Policy, PolicyConfig};
use rand_pcg::Pcg64Mcg;
use run_contract::reward::{EpisodeOutcome, SUCCESS_DISTANCE};
use run_contract::tasks::TaskRange;
use serde::Serialize;
use shm_schema::{EpisodeStatus, PolicyKind, TaskAssignment, TurnRecordHeader};
use simcore::benchmark::Benchmark;
use simcore::dataset::EpisodeDataset;

use crate::checkpoint::{Checkpoint, RunState, Stage};
use crate::collect::{CollectSummary, Collector, EpisodeRecord, TaskSpec, episode_tasks};
use crate::grpo::batch_advantages;
use crate::grpo::progress::{turn_advantages, turn_progress};
use crate::plots::{Curve, Second, save_panels, success_se};
use crate::scheduler::Scheduler;
use crate::stage::StageCtx;
use crate::streams::{Purpose, stream};
use batch::{BatchGen, TaskSource};
use update::{TrainItem, UpdateSettings, UpdateStats, update};

pub use run_contract::rl::RlSection;

/// One received turn.
#[derive(Clone, Debug)]
struct RolloutTurn {
    /// Action tokens as decoded (chunk and END_OF_TURN).
    tokens: Vec<u32>,
    /// Their behaviour log-probs at the sampling temperature.
    logprobs: Vec<f32>,
    /// The frame the turn observed.
    frame: Vec<u8>,
    /// The position it was taken from.
    position: glam::Vec3,
    /// Geodesic distance from there to the goal (negative when the actor did not know it).
    distance: f32,
    /// Per token, whether it was forced (no loss) rather than sampled.
    forced: Vec<bool>,
    /// The policy version that acted.
    policy_version: u64,
}

impl RolloutTurn {
    /// Decodes a turn record and copies its frame.
    fn from_record(h: &TurnRecordHeader, frame: &[u8]) -> Self {
        Self {
            tokens: h.tokens(),
            logprobs: h.token_logprobs().to_vec(),
            frame: frame.to_vec(),
            position: glam::Vec3::new(h.pose.x, h.pose.y, h.pose.z),
            distance: h.distance_to_goal,
            forced: h.forced(),
            policy_version: h.policy_version,
        }
    }
}

/// One rollout as the learner received it.
#[derive(Clone, Debug, Default)]
struct Rollout {
    turns: BTreeMap<u32, RolloutTurn>,
}

/// Whether a group member can be trained on: no error, and every turn record it announced
/// arrived (a re-issued task's first run may have streamed some).
fn trainable(m: &batch::Member) -> bool {
    let turns = &m.roll.turns;
    m.rec.status != EpisodeStatus::Error
        && !turns.is_empty()
        && turns.keys().copied().eq(0..turns.len() as u32)
        && m.rec.turns as usize == turns.len()
}

/// A line of `rl_log.jsonl`.
#[derive(Serialize)]
struct IterationLog {
    iteration: u64,
    policy_version: u64,
    reward_mean: f64,
    reward_std: f64,
    success_rate: f64,
    mean_steps: f64,
    early_stop_rate: f64,
    /// Mean geodesic metres gained per turn over the batch's trajectories (whatever
    /// `progress_weight` is).
    progress_per_turn: f64,
    groups_rerolled: usize,
    groups_still_failed: usize,
    generation_rounds: usize,
    groups_dapo_dropped: usize,
    trajectories: usize,
    trajectories_dropped: usize,
    policy_lag: u64,
    optimizer_steps: usize,
    /// The learning rate of this iteration's steps.
    lr: f64,
    entropy: f32,
    ref_kl: Option<f32>,
    loss: f32,
    clip_frac_low: f32,
    clip_frac_high: f32,
    approx_kl: f32,
    grad_norm: f32,
    seconds_rollout: f64,
    seconds_update: f64,
    seconds_publish: f64,
    /// Per actor id: its host and the batch's episodes it ran, with env steps per second of
    /// the rollout. Like the `seconds_*` fields it depends on timing (which actor took which
    /// task), not only on the seed.
    actors: BTreeMap<String, crate::actor_stats::ActorThroughput>,
}

/// A line of `rl_trajectories.jsonl`.
#[derive(Serialize)]
struct TrajectoryLog<'a> {
    iteration: u64,
    group_id: u64,
    rollout_index: u32,
    episode_id: &'a str,
    reward: f64,
    /// The trajectory's group-relative advantage; with `progress_weight` β > 0 each turn's
    /// tokens train on it plus β times the turn's progress credit (`grpo::progress`).
    advantage: f64,
    length: u32,
    success: bool,
    early_stopped: bool,
}

/// What the RL stage produced.
pub struct RlOutcome {
    /// The final policy.
    pub policy: Policy,
    /// The last validation.
    pub last_val: CollectSummary,
    /// Validation before the first update (the IL policy's), when run.
    pub first_val: CollectSummary,
    /// The policy `rl.select_split` chose, when set.
    pub selected: Option<Selected>,
    /// The last validation of the weight EMA, when `rl.ema_decay` is set.
    pub last_ema: Option<CollectSummary>,
    /// The last policy version published.
    pub version: u64,
    /// Checkpoint directories (relative to the run directory) of the final policy and, when
    /// kept, of its weight EMA.
    pub final_checkpoint: String,
    /// See [`Self::final_checkpoint`].
    pub final_ema_checkpoint: Option<String>,
}

/// The validated policy with the best SR on `rl.select_split`.
#[derive(Clone, Debug, Serialize)]
pub struct Selected {
    /// Its RL iteration (0: the start policy).
    pub iteration: u64,
    /// Its checkpoint directory, relative to the run directory (none for the start policy,
    /// which is the IL stage's last checkpoint or `rl.init_checkpoint`).
    pub checkpoint: Option<String>,
    /// The split it was chosen on.
    pub select_split: String,
    /// Its metrics there.
    pub select: CollectSummary,
    /// Its metrics on `rl.val_split`.
    pub val: CollectSummary,
}

/// The RL checkpoint directory of iteration `it`, relative to the run directory.
fn checkpoint_dir(it: u64) -> String {
    format!("checkpoints/rl_iter_{it:05}")
}

/// The weight EMA's checkpoint directory at iteration `it`, relative to the run directory.
fn ema_dir(it: u64) -> String {
    format!("checkpoints/rl_ema_{it:05}")
}

/// The validation with the best selection-split SR (the earliest of equals).
fn select_best(vals: &[resume::ValLine], split: &str) -> Option<Selected> {
    let mut best: Option<(&resume::ValLine, &CollectSummary)> = None;
    for v in vals {
        if let Some(s) = &v.select
            && best.is_none_or(|(_, b)| s.sr > b.sr)
        {
            best = Some((v, s));
        }
    }
    best.map(|(v, s)| Selected {
        iteration: v.iteration,
        checkpoint: (v.iteration > 0).then(|| checkpoint_dir(v.iteration)),
        select_split: split.to_owned(),
        select: s.clone(),
        val: v.summary.clone(),
    })
}

fn outcome_of(r: &EpisodeRecord) -> EpisodeOutcome {
    EpisodeOutcome {
        stop_called: r.status.stop_called(),
        distance_to_goal: r.distance_to_goal as f64,
        ndtw: r.ndtw as f64,
        early_stopped: r.status == EpisodeStatus::EarlyStopped,
        success_distance: SUCCESS_DISTANCE,
    }
}

/// Runs GRPO from `policy` (on the autodiff device), continuing the run's policy versions.
/// With `opts.resume` it continues from the run's newest RL checkpoint (`policy` stays the
/// reference of the KL term).
///
/// With `staleness` k > 0 the batches of up to k later iterations are generated while this
/// one trains (never across a validation, which needs the actors to itself): their tasks ask
/// for the policy current when they were made, actors act with the newest snapshot they have,
/// and the surrogate's ratio is taken against the behaviour log-probs they recorded.
pub fn run_rl(ctx: &mut StageCtx, rl: &RlSection, policy: Policy) -> Result<RlOutcome> {
    let mut stage = RlStage::start(ctx, rl, policy)?;
    for it in stage.done + 1..=rl.iterations {
        stage.iteration(it)?;
    }
    stage.finish()
}

/// The per-episode log of RL batches.
const EPISODES_LOG: &str = "rl_episodes.jsonl";

/// The RL stage's JSONL logs, appended to.
struct RlLogs {
    /// `rl_log.jsonl`: one line per iteration.
    iterations: std::fs::File,
    /// `rl_trajectories.jsonl`: one line per trajectory.
    trajectories: std::fs::File,
    /// `rl_val.jsonl`: one line per validation.
    validations: std::fs::File,
    /// The iteration and validation lines as TensorBoard scalars (`rl/...`, `rl_val/...`, at
    /// the iteration).
    tensorboard: crate::tensorboard::EventWriter,
}

impl RlLogs {
    const ITERATIONS: &str = "rl_log.jsonl";
    const TRAJECTORIES: &str = "rl_trajectories.jsonl";
    const VALIDATIONS: &str = "rl_val.jsonl";

    fn open(run_dir: &Path) -> Result<Self> {
        let open = |name: &str| {
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(run_dir.join(name))
                .with_context(|| format!("opening {name}"))
        };
        Ok(Self {
            validations: open(Self::VALIDATIONS)?,
            iterations: open(Self::ITERATIONS)?,
            trajectories: open(Self::TRAJECTORIES)?,
            tensorboard: crate::tensorboard::EventWriter::create(run_dir)?,
        })
    }

    /// Cuts the logs back to `resumed`'s iteration (to nothing without a checkpoint): the
    /// interrupted run may have gone on past it.
    fn cut_back(run_dir: &Path, resumed: Option<&resume::Resumed>) -> Result<()> {
        use crate::jsonl::{field_u64, keep_lines};
        let upto_checkpoint = |v: &serde_json::Value| {
            resumed.is_some_and(|r| field_u64(v, "iteration") <= r.iteration)
        };
        for name in [Self::ITERATIONS, Self::TRAJECTORIES, Self::VALIDATIONS] {
            keep_lines(&run_dir.join(name), upto_checkpoint)?;
        }
        keep_lines(&run_dir.join(EPISODES_LOG), |v| {
            resumed.is_some_and(|r| field_u64(v, "task_id") < r.next_task)
        })
    }
}

/// What one iteration's batch gives the update: items to train on and the figures logged.
struct Scored {
    rewards: Vec<f64>,
    items: Vec<TrainItem>,
    dropped: usize,
    lag: u64,
    progress_per_turn: f64,
}

/// The GRPO stage while it runs: the policy and optimiser, the stage's logs, the
/// batches in flight and the turns received for them.
struct RlStage<'c, 'a> {
    ctx: &'c mut StageCtx<'a>,
    rl: &'c RlSection,
    train: EpisodeDataset,
    /// Prompts are drawn from the first `pool` training episodes.
    pool: usize,
    pcfg: PolicyConfig,
    policy: Policy,
    optim: ModuleOptimizer,
    /// The frozen start (IL) policy, for the optional k3 KL term; inference only.
    reference: Option<Policy>,
    ema: Option<ema::WeightEma>,
    logs: RlLogs,
    /// Task templates of every training episode (budgets, ids), built once.
    templates: Vec<TaskAssignment>,
    template_ids: Vec<String>,
    /// Every validation of the stage (the start policy's first): the curve, the outcome and
    /// model selection all read it.
    vals: Vec<resume::ValLine>,
    /// The last iteration finished before this process started (0 unless resumed).
    done: u64,
    optimizer_steps: u64,
    collector: Collector,
    buffers: BTreeMap<u64, Rollout>,
    inflight: VecDeque<BatchGen>,
    /// The last iteration whose batch was started.
    started: u64,
    /// Rate and ETA of the iterations this process runs.
    eta: crate::console::Eta,
}

impl<'c, 'a> RlStage<'c, 'a> {
    /// Sets the stage up, then either continues from the newest RL checkpoint (`opts.resume`)
    /// or validates the start policy.
    fn start(ctx: &'c mut StageCtx<'a>, rl: &'c RlSection, mut policy: Policy) -> Result<Self> {
        ctx.enter(TaskRange::Rl);
        if rl.freeze_encoder {
            policy = policy.with_frozen_encoder(true);
        }
        let train = ctx.dataset.split("train")?.dataset.clone();
        let pcfg = policy.config().clone();
        let pool = match rl.train_episodes {
            0 => train.episodes.len(),
            n => n.min(train.episodes.len()),
        };
        let device = ctx.cfg.run.device.device();
        let reference = if rl.grpo.kl_coef > 0.0 {
            Some(Policy::from_bytes(&pcfg, &policy.to_bytes()?, &device)?)
        } else {
            None
        };
        let resumed = if ctx.opts.resume {
            resume::load(ctx.run_dir, &pcfg, &device.autodiff())?
        } else {
            None
        };
        if ctx.opts.resume {
            RlLogs::cut_back(ctx.run_dir, resumed.as_ref())?;
        }
        let logs = RlLogs::open(ctx.run_dir)?;
        let every_train_episode = TaskSpec {
            split: "train",
            episodes: 0,
            kind: PolicyKind::LearnerSnapshot,
            policy_version: 0,
            flags: 0,
        };
        let (templates, template_ids) =
            episode_tasks(ctx.cfg, ctx.dataset, &every_train_episode, 0)?;
        let collector = Collector::appending(ctx.cfg, ctx.run_dir, EPISODES_LOG)?;
        let mut stage = Self {
            ctx,
            rl,
            train,
            pool,
            pcfg,
            policy,
            optim: AdamWConfig::new().init(),
            reference,
            ema: None,
            logs,
            templates,
            template_ids,
            vals: Vec::new(),
            done: 0,
            optimizer_steps: 0,
            collector,
            buffers: BTreeMap::new(),
            inflight: VecDeque::new(),
            started: 0,
            eta: crate::console::Eta::new(0, rl.iterations),
        };
        match resumed {
            Some(r) => stage.resume(r)?,
            None => stage.validate_start()?,
        }
        stage.eta = crate::console::Eta::new(stage.done, rl.iterations);
        stage.ema = match rl.ema_decay {
            d if d > 0.0 && stage.done > 0 => Some(ema::WeightEma::resume(
                &stage.ctx.run_dir.join(ema_dir(stage.done)),
                d,
                &stage.policy,
            )?),
            d if d > 0.0 => Some(ema::WeightEma::new(&stage.policy, d)),
            _ => None,
        };
        stage.started = stage.done;
        Ok(stage)
    }

    /// Continues after the checkpoint's iteration.
    fn resume(&mut self, r: resume::Resumed) -> Result<()> {
        println!(
            "RL resumed from {} (iteration {} of {})",
            r.dir.display(),
            r.iteration,
            self.rl.iterations
        );
        self.policy = r.policy;
        self.optim = r.optimizer.apply(AdamWConfig::new().init());
        (self.ctx.version, self.ctx.next_task) = (r.version, r.next_task);
        (self.done, self.optimizer_steps) = (r.iteration, r.optimizer_steps);
        let val_path = self.ctx.run_dir.join(RlLogs::VALIDATIONS);
        self.vals = crate::jsonl::read_lines(&val_path)?;
        if self.vals.is_empty() {
            anyhow::bail!("{}: no validation to resume from", val_path.display());
        }
        Ok(())
    }

    /// Validates the start policy (iteration 0).
    fn validate_start(&mut self) -> Result<()> {
        let v = self.validate_logged(0, None)?;
        println!(
            "RL start: val ({}, greedy) SR {:.3} SPL {:.3}{}",
            self.rl.val_split,
            v.summary.sr,
            v.summary.spl,
            crate::collect::episode_notes(&v.summary)
        );
        self.vals.push(v);
        Ok(())
    }

    /// One iteration: publish, generate, score, update, log, and at validation iterations
    /// draw a group, validate and checkpoint; then redraw the curves.
    fn iteration(&mut self, it: u64) -> Result<()> {
        self.ctx.check_stop(|| format!("at RL iteration {it}"))?;
        // Publish the newest policy; batches started from now on ask for it.
        let t_pub = Instant::now();
        self.ctx.publish(&self.policy)?;
        let seconds_publish = t_pub.elapsed().as_secs_f64();
        let t_roll = Instant::now();
        let (groups, counts) = self.generate(it)?;
        let seconds_rollout = t_roll.elapsed().as_secs_f64();
        let t_upd = Instant::now();
        let scored = self.score(it, &groups)?;
        let st = self.update(it, &scored.items)?;
        let seconds = Seconds {
            rollout: seconds_rollout,
            update: t_upd.elapsed().as_secs_f64(),
            publish: seconds_publish,
        };
        self.log(it, &groups, &counts, &scored, &st, seconds)?;
        let validated = it.is_multiple_of(self.rl.val_every) || it == self.rl.iterations;
        if validated {
            self.draw_group(it, &groups);
            self.validate_and_checkpoint(it)?;
        }
        // The figure goes to TensorBoard at validations only (it is redrawn every iteration).
        self.plot(validated.then_some(it))
    }

    /// Starts the batches up to `staleness` iterations ahead (never past the next validation)
    /// and pumps events until iteration `it`'s batch is complete.
    fn generate(&mut self, it: u64) -> Result<(Vec<batch::Group>, batch::BatchCounts)> {
        let g = &self.rl.grpo;
        let next_val = it.div_ceil(self.rl.val_every) * self.rl.val_every;
        let horizon = (it + g.staleness as u64)
            .min(next_val)
            .min(self.rl.iterations);
        // Every task of the stage draws its id from the context (batches and validations).
        let mut src = TaskSource {
            templates: &self.templates,
            ids: &self.template_ids,
            next_task: self.ctx.next_task,
            version: self.ctx.version,
            temperature: self.rl.temperature,
        };
        let seed = self.ctx.cfg.run.seed;
        while self.started < horizon {
            self.started += 1;
            let (b, tasks) = BatchGen::start(self.started, g, seed, self.pool, &mut src)?;
            submit(&mut self.collector, self.ctx.sched, tasks);
            self.inflight.push_back(b);
        }
        while !self.inflight.front().is_some_and(|b| b.is_done()) {
            self.ctx.check_stop(|| format!("at RL iteration {it}"))?;
            let buffers = &mut self.buffers;
            let records =
                self.collector
                    .pump(self.ctx.endpoint, self.ctx.sched, &mut |h, frame| {
                        let turn = RolloutTurn::from_record(h, frame);
                        buffers
                            .entry(h.task_id)
                            .or_default()
                            .turns
                            .insert(h.turn_index, turn);
                    })?;
            for rec in records {
                let roll = self.buffers.remove(&rec.task_id).unwrap_or_default();
                let Some(b) = self.inflight.iter_mut().find(|b| b.owns(rec.task_id)) else {
                    tracing::warn!(task = rec.task_id, "episode end of no RL batch");
                    continue;
                };
                let tasks = b.on_record(rec, roll, g, self.pool, &mut src)?;
                submit(&mut self.collector, self.ctx.sched, tasks);
            }
        }
        self.ctx.next_task = src.next_task;
        let batch = self
            .inflight
            .pop_front()
            .expect("the loop above waited for it");
        // Turn records that arrived after their episode was counted (a re-issued task's first
        // run, say) belong to no batch any more.
        let inflight = &self.inflight;
        self.buffers
            .retain(|id, _| inflight.iter().any(|b| b.owns(*id)));
        debug_assert_eq!(batch.iteration, it);
        Ok(batch.finish())
    }

    /// Rewards, group-relative advantages and (when on) each turn's progress credit; the
    /// trajectory log; the items the update trains on (complete rollouts only).
    fn score(&mut self, it: u64, groups: &[batch::Group]) -> Result<Scored> {
        let g = &self.rl.grpo;
        let rewards: Vec<f64> = groups.iter().flat_map(|grp| grp.rewards(g)).collect();
        let advantages = batch_advantages(&rewards, g.group_size, g.advantage_norm)?;
        let mut items = Vec::new();
        let (mut dropped, mut lag) = (0, 0u64);
        let mut k = 0;
        let (mut progress_sum, mut progress_turns) = (0.0, 0usize);
        for grp in groups {
            let n = grp.members.len();
            let usable: Vec<bool> = grp.members.iter().map(trainable).collect();
            // Each turn's geodesic progress, once (the log's mean and the credit both use it),
            // over the rollouts trained on: one missing a turn record has no turns.
            let progress: Vec<Vec<f64>> = grp
                .members
                .iter()
                .zip(&usable)
                .map(|(m, &ok)| member_progress(m, ok))
                .collect();
            for p in &progress {
                progress_sum += p.iter().sum::<f64>();
                progress_turns += p.len();
            }
            // Per-turn advantages: the trajectory's, plus the progress credit when it is on.
            let per_turn = turn_advantages(
                &advantages[k..k + n],
                &progress,
                g.progress_weight,
                g.progress_discount,
                g.advantage_norm,
            );
            for ((m, turn_adv), &ok) in grp.members.iter().zip(&per_turn).zip(&usable) {
                let (a, reward) = (advantages[k], rewards[k]);
                k += 1;
                let line = TrajectoryLog {
                    iteration: it,
                    group_id: (it << 16) | grp.slot as u64,
                    rollout_index: m.index,
                    episode_id: &m.rec.episode_id,
                    reward,
                    advantage: a,
                    length: m.rec.steps,
                    success: m.rec.success,
                    early_stopped: m.rec.status == EpisodeStatus::EarlyStopped,
                };
                write_line(&mut self.logs.trajectories, &line)?;
                if !ok {
                    dropped += 1;
                    continue;
                }
                if let Some(v) = m.roll.turns.values().map(|t| t.policy_version).min() {
                    lag = lag.max(self.ctx.version.saturating_sub(v));
                }
                // The group's prompt is known: no search over the split.
                let instruction = self.train.episodes[grp.prompt]
                    .instruction
                    .unpadded_tokens();
                let turns: Vec<&RolloutTurn> = m.roll.turns.values().collect();
                let turn_adv: Vec<f32> = turn_adv.iter().map(|&v| v as f32).collect();
                items.push(TrainItem::new(&self.pcfg, &instruction, &turns, &turn_adv));
            }
        }
        Ok(Scored {
            rewards,
            items,
            dropped,
            lag,
            progress_per_turn: progress_sum / progress_turns.max(1) as f64,
        })
    }

    /// The PPO-style update of iteration `it` (and the weight EMA after it).
    fn update(&mut self, it: u64, items: &[TrainItem]) -> Result<UpdateStats> {
        let g = &self.rl.grpo;
        let lr = g.lr_at(it, self.rl.iterations);
        let policy = self.policy.clone();
        let settings = UpdateSettings {
            grpo: g,
            lr,
            temperature: self.rl.temperature,
            reference: self.reference.as_ref(),
            shards: self.ctx.cfg.run.grad_shards,
        };
        let mut rng = update_rng(self.ctx.cfg.run.seed, it);
        let (new_policy, st) = update(policy, &mut self.optim, items, &settings, &mut rng)
            .with_context(|| {
                let last = crate::il::last_good_checkpoint(self.ctx.run_dir);
                format!("RL iteration {it} (last good checkpoint: {last})")
            })?;
        self.policy = new_policy;
        if let Some(e) = &mut self.ema {
            e.update(&self.policy);
        }
        self.optimizer_steps += st.steps as u64;
        Ok(st)
    }

    /// Writes iteration `it`'s line of `rl_log.jsonl` and prints a summary.
    fn log(
        &mut self,
        it: u64,
        groups: &[batch::Group],
        counts: &batch::BatchCounts,
        scored: &Scored,
        st: &UpdateStats,
        seconds: Seconds,
    ) -> Result<()> {
        let recs: Vec<&EpisodeRecord> = groups
            .iter()
            .flat_map(|grp| grp.members.iter().map(|m| &m.rec))
            .collect();
        let n = recs.len().max(1) as f64;
        let rewards = &scored.rewards;
        let mean = rewards.iter().sum::<f64>() / rewards.len().max(1) as f64;
        let early = |r: &&&EpisodeRecord| r.status == EpisodeStatus::EarlyStopped;
        let line = IterationLog {
            iteration: it,
            policy_version: self.ctx.version,
            reward_mean: mean,
            reward_std: crate::grpo::population_std(rewards),
            success_rate: recs.iter().filter(|r| r.success).count() as f64 / n,
            mean_steps: recs.iter().map(|r| r.steps as f64).sum::<f64>() / n,
            early_stop_rate: recs.iter().filter(early).count() as f64 / n,
            progress_per_turn: scored.progress_per_turn,
            groups_rerolled: counts.rerolls,
            groups_still_failed: counts.still_failed,
            generation_rounds: counts.rounds,
            groups_dapo_dropped: counts.dapo_dropped,
            trajectories: recs.len(),
            trajectories_dropped: scored.dropped,
            policy_lag: scored.lag,
            optimizer_steps: st.steps,
            lr: st.lr,
            entropy: st.entropy,
            ref_kl: st.ref_kl,
            loss: st.loss,
            clip_frac_low: st.clip_frac_low,
            clip_frac_high: st.clip_frac_high,
            approx_kl: st.approx_kl,
            grad_norm: st.grad_norm,
            seconds_rollout: seconds.rollout,
            seconds_update: seconds.update,
            seconds_publish: seconds.publish,
            actors: crate::actor_stats::per_actor(
                recs.iter().copied(),
                seconds.rollout,
                &*self.ctx.endpoint,
            ),
        };
        tracing::info!(
            iteration = it,
            "actors: {}",
            crate::actor_stats::summary(&line.actors)
        );
        write_line(&mut self.logs.iterations, &line)?;
        (self.logs.tensorboard).json_line(it, "rl", &line, &["iteration", "policy_version"])?;
        println!(
            "RL it {it:>3}: reward {:.2}±{:.2} SR {:.2} steps {:.1} early-stop {:.2} re-rolled {} lag {} | rollout {:.1}s update {:.2}s | {}",
            line.reward_mean,
            line.reward_std,
            line.success_rate,
            line.mean_steps,
            line.early_stop_rate,
            line.groups_rerolled,
            line.policy_lag,
            seconds.rollout,
            seconds.update,
            self.eta.line(it)
        );
        Ok(())
    }

    /// `rl_group_<it>.png`: the first group's rollouts against its reference path (a failure
    /// to draw is logged, never fatal).
    fn draw_group(&mut self, it: u64, groups: &[batch::Group]) {
        let Some(grp) = groups.first() else {
            return;
        };
        let ep = &self.train.episodes[grp.prompt];
        let paths: Vec<Vec<glam::Vec3>> = grp
            .members
            .iter()
            .map(|m| m.roll.turns.values().map(|t| t.position).collect())
            .collect();
        let path = self.ctx.run_dir.join(format!("rl_group_{it:04}.png"));
        let drawn = draw_group(self.ctx.dataset, ep, &paths, &path)
            .and_then(|()| (self.logs.tensorboard).image_file(it, "figures/rl_group", &path));
        if let Err(e) = drawn {
            tracing::warn!("drawing {}: {e:#}", path.display());
        }
    }

    /// Validates the policy (and its EMA), then saves the EMA's and the policy's checkpoints:
    /// no batch is in flight here, so the checkpoint is all a resume needs.
    fn validate_and_checkpoint(&mut self, it: u64) -> Result<()> {
        debug_assert!(
            self.inflight.is_empty(),
            "no batch runs across a validation"
        );
        self.collector.flush()?;
        let ema_policy = self
            .ema
            .as_ref()
            .map(|e| e.policy(&self.policy))
            .transpose()?;
        let v = self.validate_logged(it, ema_policy.as_ref())?;
        let split = &self.rl.val_split;
        let m = &v.summary;
        println!(
            "RL it {it:>3}: val ({split}, greedy) SR {:.3} OSR {:.3} SPL {:.3} nDTW {:.3} NE {:.2}",
            m.sr, m.osr, m.spl, m.ndtw, m.ne
        );
        if let Some(m) = &v.ema {
            println!(
                "RL it {it:>3}: weight EMA val ({split}, greedy) SR {:.3} OSR {:.3} SPL {:.3} nDTW {:.3} NE {:.2}",
                m.sr, m.osr, m.spl, m.ndtw, m.ne
            );
        }
        let state = RunState {
            step: self.optimizer_steps,
            epoch: 0,
            iteration: it,
            stage: Stage::Rl,
            // Batches come from (seed, iteration) RNGs, updates from `update_rng`.
            rng_state: vec![self.ctx.cfg.run.seed, it + 1],
            schema_version: shm_schema::LAYOUT_VERSION,
            policy_version: self.ctx.version,
            next_task: self.ctx.next_task,
            metrics: v.summary.as_metrics(),
        };
        // The EMA first: the checkpoint a resume starts from always has its EMA.
        if let (Some(e), Some(m)) = (&self.ema, &v.ema) {
            let state = RunState {
                metrics: m.as_metrics(),
                ..state.clone()
            };
            e.save(&self.ctx.run_dir.join(ema_dir(it)), &self.policy, &state)?;
        }
        Checkpoint::save(
            &self.ctx.run_dir.join(checkpoint_dir(it)),
            &self.policy,
            Some(&self.optim),
            &state,
        )
        .context("saving an RL checkpoint")?;
        self.vals.push(v);
        self.ctx.opts.checkpoint_written(Stage::Rl, it);
        Ok(())
    }

    /// Greedy validation of the policy on `rl.val_split`, on `rl.select_split` when set, and of
    /// the weight EMA `ema` on the validation split when given (a policy version each),
    /// recorded in `rl_val.jsonl` as iteration `it` (0: the start policy).
    fn validate_logged(&mut self, it: u64, ema: Option<&Policy>) -> Result<resume::ValLine> {
        let rl = self.rl;
        let summary = self
            .ctx
            .validate(&self.policy, &rl.val_split, rl.val_episodes)?;
        let policy_version = self.ctx.version;
        let select = match &rl.select_split {
            Some(split) => {
                let s = self.ctx.validate(&self.policy, split, rl.select_episodes)?;
                println!(
                    "RL it {it:>3}: select ({split}, greedy) SR {:.3} SPL {:.3}",
                    s.sr, s.spl
                );
                Some(s)
            }
            None => None,
        };
        let ema = match ema {
            Some(p) => Some(self.ctx.validate(p, &rl.val_split, rl.val_episodes)?),
            None => None,
        };
        let line = resume::ValLine {
            iteration: it,
            policy_version,
            summary,
            select,
            ema,
        };
        write_line(&mut self.logs.validations, &line)?;
        (self.logs.tensorboard).json_line(it, "rl_val", &line, &["iteration", "policy_version"])?;
        Ok(line)
    }

    /// Redraws `rl_curves.png`: training reward (± std), validation SR (± standard error, and
    /// the EMA's), episode length, early-stop rate, and the update's entropy, approx KL, clip
    /// fractions and gradient norm, from `rl_log.jsonl` and the validations.
    /// With `tensorboard_step`, the figure also goes to TensorBoard at that step.
    fn plot(&mut self, tensorboard_step: Option<u64>) -> Result<()> {
        let lines: Vec<serde_json::Value> =
            crate::jsonl::read_lines(&self.ctx.run_dir.join(RlLogs::ITERATIONS))?;
        let field = |key: &str| -> Vec<(f64, f64)> {
            (lines.iter())
                .filter_map(|l| Some((l["iteration"].as_f64()?, l[key].as_f64()?)))
                .collect()
        };
        let reward_band = (lines.iter())
            .filter_map(|l| {
                let (x, m, sd) = (
                    l["iteration"].as_f64()?,
                    l["reward_mean"].as_f64()?,
                    l["reward_std"].as_f64()?,
                );
                Some((x, m - sd, m + sd))
            })
            .collect();
        let sr_se = |s: &CollectSummary| success_se(s.sr, s.episodes);
        let ema_points: Vec<(f64, f64)> = (self.vals.iter())
            .filter_map(|v| v.ema.as_ref().map(|e| (v.iteration as f64, e.sr)))
            .collect();
        let panels = [
            Curve {
                band: reward_band,
                ..Curve::line(
                    "training reward (mean ± std)",
                    "reward per episode",
                    field("reward_mean"),
                )
            },
            Curve {
                band: (self.vals.iter())
                    .map(|v| {
                        (
                            v.iteration as f64,
                            v.summary.sr - sr_se(&v.summary),
                            v.summary.sr + sr_se(&v.summary),
                        )
                    })
                    .collect(),
                second: (!ema_points.is_empty()).then_some(Second {
                    label: "weight EMA",
                    first_label: "policy",
                    points: ema_points,
                }),
                ..Curve::line(
                    "val SR (greedy, ± standard error)",
                    "success rate",
                    (self.vals.iter())
                        .map(|v| (v.iteration as f64, v.summary.sr))
                        .collect(),
                )
            },
            Curve::line("episode length", "primitive steps", field("mean_steps")),
            Curve::line(
                "early-stop rate",
                "share of rollouts",
                field("early_stop_rate"),
            ),
            Curve::line("policy entropy", "nats per action token", field("entropy")),
            Curve::line(
                "approx KL to the behaviour policy",
                "nats",
                field("approx_kl"),
            ),
            Curve {
                second: Some(Second {
                    label: "ratio above 1 + ε",
                    first_label: "ratio below 1 − ε",
                    points: field("clip_frac_high"),
                }),
                ..Curve::line(
                    "clipped share of tokens",
                    "share of tokens",
                    field("clip_frac_low"),
                )
            },
            Curve::line(
                "gradient norm (before clipping)",
                "global L2 norm",
                field("grad_norm"),
            ),
        ];
        let path = self.ctx.run_dir.join("rl_curves.png");
        if save_panels(&path, "RL iteration", &panels)?
            && let Some(step) = tensorboard_step
        {
            (self.logs.tensorboard).image_file(step, "figures/rl_curves", &path)?;
        }
        Ok(())
    }

    /// `rl_episode_lengths.png`, the paper's figure of rollout against expert episode lengths
    /// with the early-stop threshold, from every rollout of the stage (`rl_episodes.jsonl`), and
    /// the early-stopped share on the terminal.
    fn draw_lengths(&self) -> Result<()> {
        let run_dir = self.ctx.run_dir;
        let text = std::fs::read_to_string(run_dir.join(EPISODES_LOG)).unwrap_or_default();
        // A split without gt actions (the expert's trajectories stand in at the actors) has no
        // |τ*| here: no figure.
        let train = self.ctx.dataset.split("train")?;
        let gt = &train.gt;
        let mut points = Vec::new();
        for line in text.lines().filter(|l| !l.trim().is_empty()) {
            let v: serde_json::Value =
                serde_json::from_str(line).with_context(|| format!("reading {EPISODES_LOG}"))?;
            let (Some(id), Some(steps)) = (v["episode_id"].as_str(), v["steps"].as_f64()) else {
                continue;
            };
            let Some(g) = gt.get(id) else { continue };
            points.push(crate::plots::Length {
                expert: g.actions.len() as f64,
                rollout: steps,
                success: v["status"] == "success",
                early_stopped: v["status"] == "early_stopped",
            });
        }
        if points.is_empty() {
            return Ok(());
        }
        let early = points.iter().filter(|p| p.early_stopped).count();
        let share = 100.0 * early as f64 / points.len() as f64;
        println!(
            "RL rollouts: {early} of {} early-stopped ({share:.1} %)",
            points.len()
        );
        let actor = &self.ctx.cfg.actor;
        crate::plots::save_lengths(
            &run_dir.join("rl_episode_lengths.png"),
            &format!("RL rollouts vs the expert ({share:.1} % early-stopped)"),
            &points,
            |x| f64::from(actor.training_budget(x.round() as usize)),
        )?;
        Ok(())
    }

    /// The stage's result: the last policy, its validations and, when asked, the selected one.
    fn finish(mut self) -> Result<RlOutcome> {
        self.collector.flush()?;
        self.draw_lengths()?;
        let rl = self.rl;
        let selected =
            (rl.select_split.as_deref()).and_then(|split| select_best(&self.vals, split));
        if let Some(s) = &selected {
            println!(
                "RL selected iteration {} by {} SR {:.3}: {} SR {:.3}",
                s.iteration, s.select_split, s.select.sr, rl.val_split, s.val.sr
            );
        }
        let summary =
            |v: Option<&resume::ValLine>| v.expect("the start policy is validated").summary.clone();
        Ok(RlOutcome {
            last_val: summary(self.vals.last()),
            first_val: summary(self.vals.first()),
            selected,
            last_ema: self.vals.last().and_then(|v| v.ema.clone()),
            version: self.ctx.version,
            final_checkpoint: checkpoint_dir(rl.iterations),
            final_ema_checkpoint: self.ema.is_some().then(|| ema_dir(rl.iterations)),
            policy: self.policy,
        })
    }
}

/// Wall time of an iteration's phases, in seconds.
#[derive(Clone, Copy)]
struct Seconds {
    rollout: f64,
    update: f64,
    publish: f64,
}

/// One member's geodesic progress per turn (none for a member not trained on).
fn member_progress(m: &batch::Member, trained: bool) -> Vec<f64> {
    let d: Vec<f64> = if trained {
        m.roll
            .turns
            .values()
            .map(|t| f64::from(t.distance))
            .collect()
    } else {
        Vec::new()
    };
    turn_progress(&d, f64::from(m.rec.distance_to_goal))
}

/// The RNG that shuffles iteration `it`'s mini-batches: a function of the run seed and the
/// iteration only, so a resumed run shuffles as the uninterrupted one did.
fn update_rng(seed: u64, it: u64) -> Pcg64Mcg {
    stream(seed, Purpose::RlShuffle, it)
}

/// Appends `value` to a JSONL log.
fn write_line(log: &mut std::fs::File, value: &impl Serialize) -> Result<()> {
    serde_json::to_writer(&mut *log, value)?;
    log.write_all(b"\n")?;
    Ok(())
}

/// Hands a batch's new tasks to the collector.
fn submit(collector: &mut Collector, sched: &mut Scheduler, tasks: Vec<(TaskAssignment, String)>) {
    if tasks.is_empty() {
        return;
    }
    let (tasks, ids): (Vec<_>, Vec<_>) = tasks.into_iter().unzip();
    collector.submit(sched, tasks, &ids);
}

/// A top-down map of one group's rollouts (turn start positions, colours 2–5) against the
/// episode's reference path (green, thick), with the 3 m success circle around the goal.
fn draw_group(
    dataset: &Benchmark,
    ep: &simcore::dataset::Episode,
    paths: &[Vec<glam::Vec3>],
    out: &Path,
) -> Result<()> {
    use simcore::topdown::{MapMarker, MapPath, PATH_COLORS, render_topdown, save_png};
    let world = dataset.scenes.world(&ep.scene_id, &dataset.navmesh)?;
    let mut lines = vec![MapPath {
        points: ep.reference_path.clone(),
        color: PATH_COLORS[0],
        width_px: 5.0,
    }];
    for (i, p) in paths.iter().enumerate() {
        lines.push(MapPath {
            points: p.clone(),
            color: PATH_COLORS[1 + i % (PATH_COLORS.len() - 1)],
            width_px: 2.0,
        });
    }
    let Some(goal) = ep.goals.first() else {
        anyhow::bail!("episode {} has no goal", ep.episode_id);
    };
    let markers = [MapMarker {
        position: goal.position,
        color: PATH_COLORS[0],
        radius_m: SUCCESS_DISTANCE as f32,
        filled: false,
    }];
    save_png(&render_topdown(&world, &lines, &markers, 40.0), out)?;
    Ok(())
}
