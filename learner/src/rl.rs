//! Multi-turn GRPO (the paper's stage 2). Each iteration publishes the current policy, hands
//! P training instructions × G rollouts to the actors (sampled at the rollout temperature from
//! exactly that version: staleness 0, strictly on-policy), collects every turn's frame, action
//! tokens and behaviour log-probs, re-rolls groups without a success (dynamic sampling, up to
//! `max_attempts` attempts in all), computes group-relative advantages from the episode rewards
//! and takes a clipped-surrogate step. Early-stopped rollouts (budget min(α·|τ*|, cap)) are
//! failures with reward 0. Greedy validation runs every K iterations; curves go to PNG.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::optim::{AdamWConfig, GradientsParams};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use shm_schema::{PolicyKind, TurnRecordHeader};
use simcore::datagen::{DatasetConfig, split_files};
use simcore::dataset::EpisodeDataset;
use transport::LearnerEndpoint;

use crate::checkpoint::{Checkpoint, RunState, Stage};
use crate::collect::{CollectSummary, EpisodeRecord, episode_tasks, run_tasks};
use crate::config::RunConfig;
use crate::grpo::{GroupDecision, GrpoConfig, LossBatch, batch_advantages, policy_loss};
use crate::il::{shape_hash, validate};
use crate::plots::{Curve, save_panels};
use crate::policy::{Policy, Sequence, episode_sequences};
use crate::reward::EpisodeOutcome;
use crate::scheduler::Scheduler;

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
    /// Start from this checkpoint directory instead of this run's IL stage (e.g. a previous
    /// run's `checkpoints/step_002000`); the run may then have no `[il]` section.
    pub init_checkpoint: Option<std::path::PathBuf>,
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
            init_checkpoint: None,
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
        if let Err(e) = self.grpo.validate() {
            p.push(format!("rl.grpo: {e}"));
        }
        if self.grpo.staleness != 0 {
            p.push(format!(
                "rl.grpo.staleness {}: only strictly on-policy rollouts (0) are implemented",
                self.grpo.staleness
            ));
        }
        if self.grpo.dapo_filter {
            p.push("rl.grpo.dapo_filter: the DAPO refill loop is not wired into the RL stage yet; use dynamic_sampling".into());
        }
        p
    }
}

/// One received turn: action tokens, their behaviour log-probs, the frame, the pose it was
/// taken from, and per token whether it was forced (no loss) rather than sampled.
type RolloutTurn = (Vec<u32>, Vec<f32>, Vec<u8>, glam::Vec3, Vec<bool>);

/// One rollout as the learner received it.
#[derive(Clone, Debug, Default)]
struct Rollout {
    turns: BTreeMap<u32, RolloutTurn>,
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
    groups_rerolled: usize,
    groups_still_failed: usize,
    trajectories: usize,
    trajectories_dropped: usize,
    policy_lag: u64,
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

/// Runs GRPO starting from `policy` (on the autodiff device); `version` is the last published
/// policy version.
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
    stop: &dyn Fn() -> bool,
) -> Result<RlOutcome> {
    let g = &rl.grpo;
    let (ep_path, _) = split_files(&dataset.out_dir, "train");
    let train = EpisodeDataset::read(&ep_path)?;
    let pcfg = policy.config().clone();
    let lcfg = g.loss_config();
    let mut optim = AdamWConfig::new().init();
    let mut rng = Pcg64Mcg::seed_from_u64(cfg.run.seed ^ 0x2222);
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(run_dir.join("rl_log.jsonl"))
        .context("opening rl_log.jsonl")?;
    let mut tlog = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(run_dir.join("rl_trajectories.jsonl"))
        .context("opening rl_trajectories.jsonl")?;
    let mut next_task = 10_000_000u64;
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
    let mut curves: Vec<(f64, f64, f64, f64)> = Vec::new();
    let mut val_curve: Vec<(f64, f64)> = Vec::new();
    version += 1;
    let first_val = validate(
        endpoint,
        sched,
        cfg,
        dataset,
        &rl.val_split,
        rl.val_episodes,
        &policy,
        version,
        next_task,
        run_dir,
        stop,
    )?;
    next_task += rl.val_episodes as u64 + 1;
    val_curve.push((0.0, first_val.sr));
    println!(
        "RL start: val ({}, greedy) SR {:.3} SPL {:.3}",
        rl.val_split, first_val.sr, first_val.spl
    );
    let mut last_val = first_val.clone();
    for it in 1..=rl.iterations {
        if stop() {
            anyhow::bail!("interrupted at RL iteration {it}");
        }
        // Publish the version the rollouts must come from.
        let t_pub = Instant::now();
        version += 1;
        let bytes = policy.to_bytes()?;
        endpoint
            .publish_policy(version, shape_hash(&policy), &bytes)
            .context("publishing the policy")?;
        let seconds_publish = t_pub.elapsed().as_secs_f64();
        let t_roll = Instant::now();
        let prompts: Vec<usize> = (0..g.prompts_per_iteration)
            .map(|_| rng.random_range(0..train.episodes.len()))
            .collect();
        let mut sampler = g.group_sampler()?;
        let mut accepted: BTreeMap<usize, Vec<(EpisodeRecord, Rollout, u32)>> = BTreeMap::new();
        let mut pending: Vec<usize> = (0..prompts.len()).collect();
        while !pending.is_empty() {
            let mut tasks = Vec::new();
            let mut ids = Vec::new();
            let mut owner = BTreeMap::new();
            for &gi in &pending {
                let ep = &train.episodes[prompts[gi]];
                let (mut t, id) = (templates[prompts[gi]], template_ids[prompts[gi]].clone());
                t.policy_version = version;
                t.temperature = rl.temperature;
                for r in 0..g.group_size {
                    t.task_id = next_task;
                    next_task += 1;
                    t.group_id = (it << 16) | gi as u64;
                    t.rollout_index = r as u32;
                    t.seed = rng.random();
                    owner.insert(t.task_id, (gi, r as u32));
                    tasks.push(t);
                    ids.push(id.clone());
                }
                debug_assert_eq!(ep.episode_id, id);
            }
            let mut buf: BTreeMap<u64, Rollout> = BTreeMap::new();
            let mut on_turn = |h: &TurnRecordHeader, frame: &[u8]| {
                let n = (h.n_tokens as usize).min(h.action_tokens.len());
                let toks = h.action_tokens[..n].iter().map(|&t| u32::from(t)).collect();
                let lps = h.logprobs[..n].to_vec();
                buf.entry(h.task_id).or_default().turns.insert(
                    h.turn_index,
                    (
                        toks,
                        lps,
                        frame.to_vec(),
                        glam::Vec3::new(h.pose.x, h.pose.y, h.pose.z),
                        (0..n).map(|k| h.flags & (1 << k) != 0).collect(),
                    ),
                );
            };
            let (records, _) = run_tasks(
                endpoint,
                sched,
                cfg,
                tasks,
                &ids,
                run_dir,
                "rl_episodes.jsonl",
                &mut on_turn,
                stop,
            )?;
            let mut per_group: BTreeMap<usize, Vec<(EpisodeRecord, Rollout, u32)>> =
                BTreeMap::new();
            for rec in records {
                let (gi, r) = owner[&rec.task_id];
                let roll = buf.remove(&rec.task_id).unwrap_or_default();
                per_group.entry(gi).or_default().push((rec, roll, r));
            }
            let mut still = Vec::new();
            for gi in pending {
                let mut members = per_group.remove(&gi).unwrap_or_default();
                members.sort_by_key(|m| m.2);
                let success = members.iter().any(|m| outcome_of(&m.0).success());
                match sampler.report(gi, success)? {
                    GroupDecision::Accept => {
                        accepted.insert(gi, members);
                    }
                    GroupDecision::Reroll => still.push(gi),
                }
            }
            pending = still;
        }
        let seconds_rollout = t_roll.elapsed().as_secs_f64();
        let summary = sampler.summary();

        // Rewards and group-relative advantages.
        let t_upd = Instant::now();
        let groups: Vec<&Vec<(EpisodeRecord, Rollout, u32)>> = accepted.values().collect();
        let rewards: Vec<f64> = groups
            .iter()
            .flat_map(|m| {
                m.iter()
                    .map(|(r, _, _)| g.reward.reward(&outcome_of(r)).total)
            })
            .collect();
        let advantages = batch_advantages(&rewards, g.group_size, g.advantage_norm)?;
        let mut seqs: Vec<Sequence> = Vec::new();
        let mut frames: Vec<Vec<u8>> = Vec::new();
        let (mut old, mut adv, mut keep) = (Vec::new(), Vec::new(), Vec::new());
        let mut dropped = 0;
        let mut k = 0;
        for (gi, members) in accepted.iter() {
            for (rec, roll, ri) in members {
                let a = advantages[k];
                let reward = rewards[k];
                k += 1;
                let line = TrajectoryLog {
                    iteration: it,
                    group_id: (it << 16) | *gi as u64,
                    rollout_index: *ri,
                    episode_id: &rec.episode_id,
                    reward,
                    advantage: a,
                    length: rec.steps,
                    success: rec.success,
                    early_stopped: rec.status == "early_stopped",
                };
                serde_json::to_writer(&mut tlog, &line)?;
                tlog.write_all(b"\n")?;
                let complete = !roll.turns.is_empty()
                    && roll.turns.keys().copied().eq(0..roll.turns.len() as u32)
                    && rec.turns as usize == roll.turns.len();
                if !complete || rec.status == "error" {
                    dropped += 1;
                    continue;
                }
                // The group's prompt is known: no search over the split.
                let instruction = train.episodes[prompts[*gi]].instruction.unpadded_tokens();
                let turns: Vec<Vec<u32>> = roll.turns.values().map(|t| t.0.clone()).collect();
                let base = frames.len();
                frames.extend(roll.turns.values().map(|t| t.2.clone()));
                for mut s in episode_sequences(&pcfg, &instruction, &turns) {
                    for item in &mut s.items {
                        if let crate::policy::SeqItem::Frame(f) = item {
                            *f += base;
                        }
                    }
                    seqs.push(s);
                }
                keep.push(
                    roll.turns
                        .values()
                        .flat_map(|t| t.4.iter().map(|&forced| if forced { 0.0 } else { 1.0 }))
                        .collect::<Vec<f32>>(),
                );
                old.push(
                    roll.turns
                        .values()
                        .flat_map(|t| t.1.iter().copied())
                        .collect::<Vec<f32>>(),
                );
                adv.push(a as f32);
            }
        }
        let (mut loss_v, mut stats_v, mut norm) = (0.0, None, 0.0);
        let useful = adv.iter().any(|a| a.abs() > 1e-6);
        if !seqs.is_empty() && useful {
            let frame_refs: Vec<&[u8]> = frames.iter().map(|f| f.as_slice()).collect();
            let out = policy.forward_sequence(&seqs, &frame_refs)?;
            let mut batch = LossBatch::from_output(&out, rl.temperature, &old, adv.clone(), None)?;
            // Forced END_OF_TURN tokens were not the policy's choice: no loss on them.
            batch.mask = batch.mask * crate::grpo::per_token_tensor(&out, &keep)?;
            let pl = policy_loss(&lcfg, batch)?;
            loss_v = pl.loss.clone().into_scalar::<f32>();
            let mut grads = GradientsParams::from_grads(pl.loss.backward(), &policy);
            norm = crate::grpo::clip_global_norm(&policy, &mut grads, g.max_grad_norm);
            if norm.is_finite() {
                policy = optim.step(g.lr, policy, grads);
            }
            stats_v = Some(pl.stats);
        }
        let seconds_update = t_upd.elapsed().as_secs_f64();
        let recs: Vec<&EpisodeRecord> = groups
            .iter()
            .flat_map(|m| m.iter().map(|(r, _, _)| r))
            .collect();
        let n = recs.len().max(1) as f64;
        let mean = rewards.iter().sum::<f64>() / rewards.len().max(1) as f64;
        let std = (rewards.iter().map(|r| (r - mean).powi(2)).sum::<f64>()
            / rewards.len().max(1) as f64)
            .sqrt();
        let st = stats_v.unwrap_or_default();
        let line = IterationLog {
            iteration: it,
            policy_version: version,
            reward_mean: mean,
            reward_std: std,
            success_rate: recs.iter().filter(|r| r.success).count() as f64 / n,
            mean_steps: recs.iter().map(|r| r.steps as f64).sum::<f64>() / n,
            early_stop_rate: recs.iter().filter(|r| r.status == "early_stopped").count() as f64 / n,
            groups_rerolled: summary.rerolls,
            groups_still_failed: summary.still_failed,
            trajectories: recs.len(),
            trajectories_dropped: dropped,
            policy_lag: 0,
            loss: loss_v,
            clip_frac_low: st.clip_frac_low,
            clip_frac_high: st.clip_frac_high,
            approx_kl: st.approx_kl,
            grad_norm: norm,
            seconds_rollout,
            seconds_update,
            seconds_publish,
        };
        serde_json::to_writer(&mut log, &line)?;
        log.write_all(b"\n")?;
        curves.push((
            it as f64,
            line.reward_mean,
            line.mean_steps,
            line.early_stop_rate,
        ));
        println!(
            "RL it {it:>3}: reward {:.2}±{:.2} SR {:.2} steps {:.1} early-stop {:.2} re-rolled {} | rollout {:.1}s update {:.2}s",
            line.reward_mean,
            line.reward_std,
            line.success_rate,
            line.mean_steps,
            line.early_stop_rate,
            line.groups_rerolled,
            seconds_rollout,
            seconds_update
        );
        if (it % rl.val_every == 0 || it == rl.iterations)
            && let Some((gi, members)) = accepted.iter().next()
        {
            let ep = &train.episodes[prompts[*gi]];
            let paths: Vec<Vec<glam::Vec3>> = members
                .iter()
                .map(|(_, roll, _)| roll.turns.values().map(|t| t.3).collect())
                .collect();
            let path = run_dir.join(format!("rl_group_{it:04}.png"));
            if let Err(e) = draw_group(dataset, ep, &paths, &path) {
                tracing::warn!("drawing {}: {e:#}", path.display());
            }
        }
        if it % rl.val_every == 0 || it == rl.iterations {
            version += 1;
            last_val = validate(
                endpoint,
                sched,
                cfg,
                dataset,
                &rl.val_split,
                rl.val_episodes,
                &policy,
                version,
                next_task,
                run_dir,
                stop,
            )?;
            next_task += rl.val_episodes as u64 + 1;
            val_curve.push((it as f64, last_val.sr));
            println!(
                "RL it {it:>3}: val ({}, greedy) SR {:.3} OSR {:.3} SPL {:.3} nDTW {:.3} NE {:.2}",
                rl.val_split, last_val.sr, last_val.osr, last_val.spl, last_val.ndtw, last_val.ne
            );
            let state = RunState {
                step: it,
                epoch: 0,
                iteration: it,
                stage: Stage::Rl,
                rng_state: vec![rng.random()],
                schema_version: shm_schema::LAYOUT_VERSION,
                metrics: last_val.as_metrics(),
            };
            Checkpoint::save(
                &run_dir.join("checkpoints").join(format!("rl_iter_{it:05}")),
                &policy,
                Some(&optim),
                &state,
            )
            .context("saving an RL checkpoint")?;
        }
        let panels = [
            Curve {
                title: "training reward (mean)",
                points: curves.iter().map(|c| (c.0, c.1)).collect(),
            },
            Curve {
                title: "val SR (greedy)",
                points: val_curve.clone(),
            },
            Curve {
                title: "episode length (primitive steps)",
                points: curves.iter().map(|c| (c.0, c.2)).collect(),
            },
            Curve {
                title: "early-stop rate",
                points: curves.iter().map(|c| (c.0, c.3)).collect(),
            },
        ];
        save_panels(&run_dir.join("rl_curves.png"), "RL iteration", &panels)?;
    }
    Ok(RlOutcome {
        policy,
        last_val,
        first_val,
    })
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
