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
use burn::optim::AdamWConfig;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use shm_schema::{PolicyKind, TaskAssignment};
use simcore::datagen::{DatasetConfig, split_files};
use simcore::dataset::EpisodeDataset;
use transport::LearnerEndpoint;

use crate::checkpoint::{Checkpoint, RunState, Stage};
use crate::collect::{CollectSummary, Collector, EpisodeRecord, episode_tasks};
use crate::config::RunConfig;
use crate::grpo::progress::{turn_advantages, turn_progress};
use crate::grpo::{GrpoConfig, batch_advantages};
use crate::il::{StageOptions, shape_hash, validate};
use crate::plots::{Curve, Second, save_panels};
use crate::policy::Policy;
use crate::reward::EpisodeOutcome;
use crate::scheduler::Scheduler;
use batch::{BatchGen, TaskSource};
use update::{TrainItem, update};

/// The RL stage's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RlSection {
    /// RL iterations (default 30).
    pub iterations: u64,
    /// Rollout sampling temperature (default 1.0).
    pub temperature: f32,
    /// Validate every this many iterations (default 10; the last always validates).
    pub val_every: u64,
    /// Validation split (default val_unseen).
    pub val_split: String,
    /// Validation episodes (default 100).
    pub val_episodes: usize,
    /// Model selection: with a split here (e.g. `val_seen`), every validation also evaluates
    /// the policy greedily on it, and the stage's result is the validated policy (the start
    /// included) with the best SR there; `val_split` stays untouched by the choice. Default
    /// none: the result is the last iteration's policy.
    pub select_split: Option<String>,
    /// Episodes of `select_split` per evaluation (default 0 = all of them).
    pub select_episodes: usize,
    /// Draw prompts from the first this many training episodes (default 0 = all of them); a
    /// small pool is a diagnostic: GRPO should then fit those prompts.
    pub train_episodes: usize,
    /// Start from this checkpoint directory instead of this run's IL stage (e.g. a previous
    /// run's `checkpoints/step_002000`); the run may then have no `[il]` section.
    pub init_checkpoint: Option<std::path::PathBuf>,
    /// Freeze the image encoder for the RL stage only (default false): the update then trains
    /// the transformer and heads, and skips the CNN's backward pass.
    pub freeze_encoder: bool,
    /// Keep an exponential moving average of the weights, updated after every iteration with
    /// this decay (default 0: off; 0.95 averages over ~20 iterations). Every validation after
    /// the start then also scores the averaged policy on `val_split`, and it is saved beside
    /// each RL checkpoint as `checkpoints/rl_ema_<iteration>` (a policy checkpoint like any).
    pub ema_decay: f64,
    /// GRPO numerics (group size, clip, loss aggregation, dynamic sampling, reward, lr).
    pub grpo: GrpoConfig,
}

impl Default for RlSection {
    fn default() -> Self {
        Self {
            iterations: 30,
            temperature: 1.0,
            val_every: 10,
            val_split: "val_unseen".into(),
            val_episodes: 100,
            select_split: None,
            select_episodes: 0,
            train_episodes: 0,
            init_checkpoint: None,
            freeze_encoder: false,
            ema_decay: 0.0,
            grpo: GrpoConfig::default(),
        }
    }
}

impl RlSection {
    /// Lists every problem.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        if self.iterations == 0 || self.val_every == 0 || self.val_episodes == 0 {
            p.push("rl.iterations, rl.val_every and rl.val_episodes must be at least 1".into());
        }
        if self.temperature.is_nan() || self.temperature <= 0.0 {
            p.push(format!(
                "rl.temperature {} must be positive",
                self.temperature
            ));
        }
        if self.select_split.as_deref() == Some(self.val_split.as_str()) {
            p.push(format!(
                "rl.select_split {} is the validation split: choosing the policy on the split it is reported on would overstate it",
                self.val_split
            ));
        }
        if !(0.0..1.0).contains(&self.ema_decay) {
            p.push(format!(
                "rl.ema_decay {} is outside [0, 1) (0 turns the weight EMA off)",
                self.ema_decay
            ));
        }
        if let Err(e) = self.grpo.validate() {
            p.push(format!("rl.grpo: {e}"));
        }
        p
    }
}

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

/// One rollout as the learner received it.
#[derive(Clone, Debug, Default)]
struct Rollout {
    turns: BTreeMap<u32, RolloutTurn>,
}

/// Whether a group member can be trained on: no error, and every turn record it announced
/// arrived (a re-issued task's first run may have streamed some).
fn trainable(m: &batch::Member) -> bool {
    let turns = &m.roll.turns;
    m.rec.status != "error"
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
        stop_called: r.status == "success" || r.status == "failed",
        distance_to_goal: r.distance_to_goal as f64,
        ndtw: r.ndtw as f64,
        early_stopped: r.status == "early_stopped",
        success_distance: 3.0,
    }
}

/// The RNG that shuffles iteration `it`'s mini-batches: a function of the run seed and the
/// iteration only, so a resumed run shuffles as the uninterrupted one did.
fn update_rng(seed: u64, it: u64) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64((seed ^ 0x2222).wrapping_add(it.wrapping_mul(0x9e37_79b9_7f4a_7c15)))
}

/// Runs GRPO starting from `policy` (on the autodiff device); `version` is the last published
/// policy version. With `opts.resume` it continues from the run's newest RL checkpoint
/// (`policy` stays the reference of the KL term).
///
/// With `staleness` k > 0 the batches of up to k later iterations are generated while this
/// one trains (never across a validation, which needs the actors to itself): their tasks ask
/// for the policy current when they were made, actors act with the newest snapshot they have,
/// and the surrogate's ratio is taken against the behaviour log-probs they recorded.
#[allow(clippy::too_many_arguments)]
pub fn run_rl(
    endpoint: &mut dyn LearnerEndpoint,
    sched: &mut Scheduler,
    cfg: &RunConfig,
    rl: &RlSection,
    dataset: &DatasetConfig,
    mut policy: Policy,
    mut version: u64,
    run_dir: &Path,
    opts: &StageOptions,
    stop: &dyn Fn() -> bool,
) -> Result<RlOutcome> {
    let g = &rl.grpo;
    if rl.freeze_encoder {
        policy = policy.with_frozen_encoder(true);
    }
    let (ep_path, _) = split_files(&dataset.out_dir, "train");
    let train = EpisodeDataset::read(&ep_path)?;
    let pcfg = policy.config().clone();
    let pool = match rl.train_episodes {
        0 => train.episodes.len(),
        n => n.min(train.episodes.len()),
    };
    let mut optim = AdamWConfig::new().init();
    // The frozen start (IL) policy, for the optional k3 KL term; inference only.
    let reference = if g.kl_coef > 0.0 {
        Some(Policy::from_bytes(
            &pcfg,
            &policy.to_bytes()?,
            &cfg.run.device.device(),
        )?)
    } else {
        None
    };
    let resumed = if opts.resume {
        resume::load(run_dir, &pcfg, &cfg.run.device.device().autodiff())?
    } else {
        None
    };
    let (log_path, tlog_path, val_path) = (
        run_dir.join("rl_log.jsonl"),
        run_dir.join("rl_trajectories.jsonl"),
        run_dir.join("rl_val.jsonl"),
    );
    if opts.resume {
        // Cut the logs back to the checkpoint (to nothing without one): the interrupted run
        // may have gone on past it.
        use resume::{field_u64, keep_lines};
        let r = resumed.as_ref();
        let upto_checkpoint =
            |v: &serde_json::Value| r.is_some_and(|r| field_u64(v, "iteration") <= r.iteration);
        for path in [&log_path, &tlog_path, &val_path] {
            keep_lines(path, upto_checkpoint)?;
        }
        keep_lines(&run_dir.join(EPISODES_LOG), |v| {
            r.is_some_and(|r| field_u64(v, "task_id") < r.next_task)
        })?;
    }
    let mut val_log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&val_path)
        .context("opening rl_val.jsonl")?;
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .context("opening rl_log.jsonl")?;
    let mut tlog = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&tlog_path)
        .context("opening rl_trajectories.jsonl")?;
    // Task templates of every training episode (budgets, ids), built once.
    let (templates, template_ids) = episode_tasks(
        cfg,
        dataset,
        "train",
        0,
        PolicyKind::LearnerSnapshot,
        0,
        0,
        0,
    )?;
    // Every task of the stage draws its id from here (batches and validations alike).
    let mut src = TaskSource {
        templates: &templates,
        ids: &template_ids,
        next_task: FIRST_TASK,
        version,
        temperature: rl.temperature,
    };
    let mut curves: Vec<(f64, f64, f64, f64)> = Vec::new();
    // Every validation of the stage (the start policy's first): the curve, the outcome and
    // model selection all read it.
    let mut vals: Vec<resume::ValLine> = Vec::new();
    let (done, mut optimizer_steps);
    if let Some(r) = resumed {
        // Continue after the checkpoint's iteration; the curves so far come from the logs.
        println!(
            "RL resumed from {} (iteration {} of {})",
            r.dir.display(),
            r.iteration,
            rl.iterations
        );
        policy = r.policy;
        optim = r.optimizer.apply(optim);
        (version, src.next_task, done, optimizer_steps) =
            (r.version, r.next_task, r.iteration, r.optimizer_steps);
        vals = resume::read_lines(&val_path)?;
        if vals.is_empty() {
            anyhow::bail!("{}: no validation to resume from", val_path.display());
        }
        let lines: Vec<resume::CurveLine> = resume::read_lines(&log_path)?;
        curves.extend(lines.iter().map(|l| {
            (
                l.iteration as f64,
                l.reward_mean,
                l.mean_steps,
                l.early_stop_rate,
            )
        }));
    } else {
        let v = validate_logged(
            endpoint,
            sched,
            cfg,
            dataset,
            rl,
            &policy,
            None,
            0,
            &mut version,
            &mut src.next_task,
            &mut val_log,
            run_dir,
            stop,
        )?;
        println!(
            "RL start: val ({}, greedy) SR {:.3} SPL {:.3}",
            rl.val_split, v.summary.sr, v.summary.spl
        );
        vals.push(v);
        (done, optimizer_steps) = (0, 0);
    }
    let mut ema = match rl.ema_decay {
        d if d > 0.0 && done > 0 => Some(ema::WeightEma::resume(
            &run_dir.join(ema_dir(done)),
            d,
            &policy,
        )?),
        d if d > 0.0 => Some(ema::WeightEma::new(&policy, d)),
        _ => None,
    };
    let mut collector = Collector::new(cfg, run_dir, EPISODES_LOG)?;
    let mut buffers: BTreeMap<u64, Rollout> = BTreeMap::new();
    let mut inflight: VecDeque<BatchGen> = VecDeque::new();
    let mut started = done;
    for it in done + 1..=rl.iterations {
        if stop() {
            anyhow::bail!("interrupted at RL iteration {it}");
        }
        // Publish the newest policy; batches started from now on ask for it.
        let t_pub = Instant::now();
        version += 1;
        let bytes = policy.to_bytes()?;
        endpoint
            .publish_policy(version, shape_hash(&policy), &bytes)
            .context("publishing the policy")?;
        let seconds_publish = t_pub.elapsed().as_secs_f64();
        let t_roll = Instant::now();
        let next_val = it.div_ceil(rl.val_every) * rl.val_every;
        let horizon = (it + g.staleness as u64).min(next_val).min(rl.iterations);
        while started < horizon {
            started += 1;
            src.version = version;
            let (b, tasks) = BatchGen::start(started, g, cfg.run.seed, pool, &mut src)?;
            submit(&mut collector, sched, tasks);
            inflight.push_back(b);
        }
        while !inflight.front().is_some_and(|b| b.is_done()) {
            if stop() {
                anyhow::bail!("interrupted at RL iteration {it}");
            }
            let records = collector.pump(endpoint, sched, &mut |h, frame| {
                let n = (h.n_tokens as usize).min(h.action_tokens.len());
                buffers.entry(h.task_id).or_default().turns.insert(
                    h.turn_index,
                    RolloutTurn {
                        tokens: h.action_tokens[..n].iter().map(|&t| u32::from(t)).collect(),
                        logprobs: h.logprobs[..n].to_vec(),
                        frame: frame.to_vec(),
                        position: glam::Vec3::new(h.pose.x, h.pose.y, h.pose.z),
                        distance: h.distance_to_goal,
                        forced: (0..n).map(|k| h.flags & (1 << k) != 0).collect(),
                        policy_version: h.policy_version,
                    },
                );
            })?;
            for rec in records {
                let roll = buffers.remove(&rec.task_id).unwrap_or_default();
                let Some(b) = inflight.iter_mut().find(|b| b.owns(rec.task_id)) else {
                    tracing::warn!(task = rec.task_id, "episode end of no RL batch");
                    continue;
                };
                src.version = version;
                let tasks = b.on_record(rec, roll, g, pool, &mut src)?;
                submit(&mut collector, sched, tasks);
            }
        }
        let batch = inflight.pop_front().expect("the loop above waited for it");
        // Turn records that arrived after their episode was counted (a re-issued task's first
        // run, say) belong to no batch any more.
        buffers.retain(|id, _| inflight.iter().any(|b| b.owns(*id)));
        debug_assert_eq!(batch.iteration, it);
        let (groups, counts) = batch.finish();
        let seconds_rollout = t_roll.elapsed().as_secs_f64();

        // Rewards and group-relative advantages.
        let t_upd = Instant::now();
        let rewards: Vec<f64> = groups.iter().flat_map(|grp| grp.rewards(g)).collect();
        let advantages = batch_advantages(&rewards, g.group_size, g.advantage_norm)?;
        let mut items = Vec::new();
        let (mut dropped, mut lag) = (0, 0u64);
        let mut k = 0;
        let (mut progress_sum, mut progress_turns) = (0.0, 0usize);
        for grp in &groups {
            let n = grp.members.len();
            let usable: Vec<bool> = grp.members.iter().map(trainable).collect();
            // Each turn's geodesic progress, once (the log's mean and the credit both use it),
            // over the rollouts trained on: one missing a turn record has no turns.
            let progress: Vec<Vec<f64>> = grp
                .members
                .iter()
                .zip(&usable)
                .map(|(m, &ok)| {
                    let d: Vec<f64> = if ok {
                        m.roll
                            .turns
                            .values()
                            .map(|t| f64::from(t.distance))
                            .collect()
                    } else {
                        Vec::new()
                    };
                    turn_progress(&d, f64::from(m.rec.distance_to_goal))
                })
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
                    early_stopped: m.rec.status == "early_stopped",
                };
                write_line(&mut tlog, &line)?;
                let roll = &m.roll;
                if !ok {
                    dropped += 1;
                    continue;
                }
                if let Some(v) = roll.turns.values().map(|t| t.policy_version).min() {
                    lag = lag.max(version.saturating_sub(v));
                }
                // The group's prompt is known: no search over the split.
                let instruction = train.episodes[grp.prompt].instruction.unpadded_tokens();
                let turns: Vec<&RolloutTurn> = roll.turns.values().collect();
                let turn_adv: Vec<f32> = turn_adv.iter().map(|&v| v as f32).collect();
                items.push(TrainItem::new(&pcfg, &instruction, &turns, &turn_adv));
            }
        }
        let lr = g.lr_at(it, rl.iterations);
        let (new_policy, st) = update(
            policy,
            &mut optim,
            &items,
            g,
            lr,
            rl.temperature,
            reference.as_ref(),
            cfg.run.grad_shards,
            &mut update_rng(cfg.run.seed, it),
        )?;
        policy = new_policy;
        if let Some(e) = &mut ema {
            e.update(&policy);
        }
        optimizer_steps += st.steps as u64;
        let seconds_update = t_upd.elapsed().as_secs_f64();
        let recs: Vec<&EpisodeRecord> = groups
            .iter()
            .flat_map(|grp| grp.members.iter().map(|m| &m.rec))
            .collect();
        let n = recs.len().max(1) as f64;
        let mean = rewards.iter().sum::<f64>() / rewards.len().max(1) as f64;
        let line = IterationLog {
            iteration: it,
            policy_version: version,
            reward_mean: mean,
            reward_std: crate::grpo::population_std(&rewards),
            success_rate: recs.iter().filter(|r| r.success).count() as f64 / n,
            mean_steps: recs.iter().map(|r| r.steps as f64).sum::<f64>() / n,
            early_stop_rate: recs.iter().filter(|r| r.status == "early_stopped").count() as f64 / n,
            progress_per_turn: progress_sum / progress_turns.max(1) as f64,
            groups_rerolled: counts.rerolls,
            groups_still_failed: counts.still_failed,
            generation_rounds: counts.rounds,
            groups_dapo_dropped: counts.dapo_dropped,
            trajectories: recs.len(),
            trajectories_dropped: dropped,
            policy_lag: lag,
            optimizer_steps: st.steps,
            lr,
            entropy: st.entropy,
            ref_kl: st.ref_kl,
            loss: st.loss,
            clip_frac_low: st.clip_frac_low,
            clip_frac_high: st.clip_frac_high,
            approx_kl: st.approx_kl,
            grad_norm: st.grad_norm,
            seconds_rollout,
            seconds_update,
            seconds_publish,
        };
        write_line(&mut log, &line)?;
        curves.push((
            it as f64,
            line.reward_mean,
            line.mean_steps,
            line.early_stop_rate,
        ));
        println!(
            "RL it {it:>3}: reward {:.2}±{:.2} SR {:.2} steps {:.1} early-stop {:.2} re-rolled {} lag {} | rollout {:.1}s update {:.2}s",
            line.reward_mean,
            line.reward_std,
            line.success_rate,
            line.mean_steps,
            line.early_stop_rate,
            line.groups_rerolled,
            line.policy_lag,
            seconds_rollout,
            seconds_update
        );
        let validating = it % rl.val_every == 0 || it == rl.iterations;
        if validating && let Some(grp) = groups.first() {
            let ep = &train.episodes[grp.prompt];
            let paths: Vec<Vec<glam::Vec3>> = grp
                .members
                .iter()
                .map(|m| m.roll.turns.values().map(|t| t.position).collect())
                .collect();
            let path = run_dir.join(format!("rl_group_{it:04}.png"));
            if let Err(e) = draw_group(dataset, ep, &paths, &path) {
                tracing::warn!("drawing {}: {e:#}", path.display());
            }
        }
        if validating {
            debug_assert!(inflight.is_empty(), "no batch runs across a validation");
            collector.flush()?;
            let ema_policy = ema.as_ref().map(|e| e.policy(&policy)).transpose()?;
            let v = validate_logged(
                endpoint,
                sched,
                cfg,
                dataset,
                rl,
                &policy,
                ema_policy.as_ref(),
                it,
                &mut version,
                &mut src.next_task,
                &mut val_log,
                run_dir,
                stop,
            )?;
            let m = &v.summary;
            println!(
                "RL it {it:>3}: val ({}, greedy) SR {:.3} OSR {:.3} SPL {:.3} nDTW {:.3} NE {:.2}",
                rl.val_split, m.sr, m.osr, m.spl, m.ndtw, m.ne
            );
            if let Some(m) = &v.ema {
                println!(
                    "RL it {it:>3}: weight EMA val ({}, greedy) SR {:.3} OSR {:.3} SPL {:.3} nDTW {:.3} NE {:.2}",
                    rl.val_split, m.sr, m.osr, m.spl, m.ndtw, m.ne
                );
            }
            // No batch is in flight here: the checkpoint is all a resume needs.
            let state = RunState {
                step: optimizer_steps,
                epoch: 0,
                iteration: it,
                stage: Stage::Rl,
                // Batches come from (seed, iteration) RNGs, updates from `update_rng`.
                rng_state: vec![cfg.run.seed, it + 1],
                schema_version: shm_schema::LAYOUT_VERSION,
                policy_version: version,
                next_task: src.next_task,
                metrics: v.summary.as_metrics(),
            };
            // The EMA first: the checkpoint a resume starts from always has its EMA.
            if let (Some(e), Some(m)) = (&ema, &v.ema) {
                let state = RunState {
                    metrics: m.as_metrics(),
                    ..state.clone()
                };
                e.save(&run_dir.join(ema_dir(it)), &policy, &state)?;
            }
            Checkpoint::save(
                &run_dir.join(checkpoint_dir(it)),
                &policy,
                Some(&optim),
                &state,
            )
            .context("saving an RL checkpoint")?;
            vals.push(v);
            opts.checkpoint_written(Stage::Rl, it);
        }
        let ema_points: Vec<(f64, f64)> = vals
            .iter()
            .filter_map(|v| v.ema.as_ref().map(|e| (v.iteration as f64, e.sr)))
            .collect();
        let panels = [
            Curve {
                title: "training reward (mean)",
                points: curves.iter().map(|c| (c.0, c.1)).collect(),
                second: None,
            },
            Curve {
                title: "val SR (greedy)",
                points: vals
                    .iter()
                    .map(|v| (v.iteration as f64, v.summary.sr))
                    .collect(),
                second: (!ema_points.is_empty()).then_some(Second {
                    label: "weight EMA",
                    first_label: "policy",
                    points: ema_points,
                }),
            },
            Curve {
                title: "episode length (primitive steps)",
                points: curves.iter().map(|c| (c.0, c.2)).collect(),
                second: None,
            },
            Curve {
                title: "early-stop rate",
                points: curves.iter().map(|c| (c.0, c.3)).collect(),
                second: None,
            },
        ];
        save_panels(&run_dir.join("rl_curves.png"), "RL iteration", &panels)?;
    }
    collector.flush()?;
    let selected = rl
        .select_split
        .as_deref()
        .and_then(|split| select_best(&vals, split));
    if let Some(s) = &selected {
        println!(
            "RL selected iteration {} by {} SR {:.3}: {} SR {:.3}",
            s.iteration, s.select_split, s.select.sr, rl.val_split, s.val.sr
        );
    }
    let summary =
        |v: Option<&resume::ValLine>| v.expect("the start policy is validated").summary.clone();
    Ok(RlOutcome {
        policy,
        last_val: summary(vals.last()),
        first_val: summary(vals.first()),
        selected,
        last_ema: vals.last().and_then(|v| v.ema.clone()),
        version,
        final_checkpoint: checkpoint_dir(rl.iterations),
        final_ema_checkpoint: ema.is_some().then(|| ema_dir(rl.iterations)),
    })
}

/// The stage's first task id (IL's start at 1,000,000, so the two never share one).
const FIRST_TASK: u64 = 10_000_000;

/// The per-episode log of RL batches.
const EPISODES_LOG: &str = "rl_episodes.jsonl";

/// Greedy validation of `policy` as the next policy version after `*version` (advanced to it),
/// on `rl.select_split` when set (one more version) and of the weight EMA `ema` on the
/// validation split when given (one more), recorded in `rl_val.jsonl` as iteration `it` (0: the
/// start policy).
#[allow(clippy::too_many_arguments)]
fn validate_logged(
    endpoint: &mut dyn LearnerEndpoint,
    sched: &mut Scheduler,
    cfg: &RunConfig,
    dataset: &DatasetConfig,
    rl: &RlSection,
    policy: &Policy,
    ema: Option<&Policy>,
    it: u64,
    version: &mut u64,
    next_task: &mut u64,
    val_log: &mut std::fs::File,
    run_dir: &Path,
    stop: &dyn Fn() -> bool,
) -> Result<resume::ValLine> {
    let mut greedy = |policy: &Policy, split: &str, episodes: usize, version: &mut u64| {
        *version += 1;
        validate(
            endpoint, sched, cfg, dataset, split, episodes, policy, *version, next_task, run_dir,
            stop,
        )
    };
    let summary = greedy(policy, &rl.val_split, rl.val_episodes, version)?;
    let policy_version = *version;
    let select = match &rl.select_split {
        Some(split) => {
            let s = greedy(policy, split, rl.select_episodes, version)?;
            println!(
                "RL it {it:>3}: select ({split}, greedy) SR {:.3} SPL {:.3}",
                s.sr, s.spl
            );
            Some(s)
        }
        None => None,
    };
    let ema = match ema {
        Some(p) => Some(greedy(p, &rl.val_split, rl.val_episodes, version)?),
        None => None,
    };
    let line = resume::ValLine {
        iteration: it,
        policy_version,
        summary,
        select,
        ema,
    };
    write_line(val_log, &line)?;
    Ok(line)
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
    dataset: &DatasetConfig,
    ep: &simcore::dataset::Episode,
    paths: &[Vec<glam::Vec3>],
    out: &Path,
) -> Result<()> {
    use simcore::topdown::{MapMarker, MapPath, PATH_COLORS, render_topdown, save_png};
    let source = simcore::source::SceneSource {
        scenes_dir: None,
        procgen: dataset.procgen.clone(),
    };
    let world = simcore::World::build(source.load(&ep.scene_id)?, &dataset.navmesh)?;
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
    let goal = ep.goals[0].position;
    let markers = [MapMarker {
        position: goal,
        color: PATH_COLORS[0],
        radius_m: 3.0,
        filled: false,
    }];
    save_png(&render_topdown(&world, &lines, &markers, 40.0), out)?;
    Ok(())
}
