//! DAgger post-training (Ross et al. 2011), the paper's baseline beside GRPO. Each round:
//!
//! 1. **roll out** the current policy on training episodes drawn for the round, each turn
//!    replaced by the expert's chunk with probability β (`PolicyKind::Dagger`; β decays over
//!    rounds);
//! 2. **label** every visited state with the expert's chunk from there — the actor that owns
//!    the world answers it (`actor::drivers::ExpertTeacher`) and streams it as the turn's tokens;
//! 3. **aggregate** the labelled episodes with the demonstrations and every earlier round
//!    ([`Aggregate`]);
//! 4. **train** `steps_per_round` imitation steps on the aggregate ([`ImitationStep`], IL's
//!    loss), then validate greedily and checkpoint (`checkpoints/dagger_round_<r>`).
//!
//! A labelled episode keeps what was executed beside the labels: each turn trains on its label
//! in the context of the frames and executed tokens before it (`policy::labelled_sequences`),
//! the history the policy sees when it acts. (Putting the labels in that history instead, as a
//! demonstration-shaped episode would, contradicts the frames wherever the two differ — 80–87 %
//! of turns here — and lowered val_unseen SR from 0.172 to 0.103 in the one seed tried.)
//!
//! Resume: DAgger's aggregate lives in memory, so `--resume` restarts the stage from its start
//! policy (IL itself resumes exactly), with the stage's logs of the interrupted attempt removed.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use burn::optim::{AdamWConfig, ModuleOptimizer};
use rand::seq::SliceRandom;
use serde::Serialize;
use shm_schema::{PolicyKind, TaskAssignment, TurnRecordHeader};

use crate::checkpoint::{CHECKPOINTS_DIR, Checkpoint, RunState, Stage};
use crate::collect::{CollectSummary, TaskSpec, episode_tasks};
use crate::il::{Demo, DemoBuffer, ImitationStep, expected_turns, task_instructions};
use crate::stage::StageCtx;
use crate::streams::{Purpose, stream};
use policy::Policy;
use run_contract::dagger::DaggerSection;
use run_contract::tasks::TaskRange;

/// The stage's log, `dagger_log.jsonl`.
pub const LOG_FILE: &str = "dagger_log.jsonl";

/// DAgger's dataset D: the demonstrations (always kept) followed by the labelled rollouts of
/// every round, the oldest rollouts dropped first beyond `max_rollouts` (0: unbounded).
#[derive(Default)]
pub struct Aggregate {
    episodes: Vec<Demo>,
    demos: usize,
    max_rollouts: usize,
}

impl Aggregate {
    /// D₀: the demonstrations.
    pub fn new(demos: Vec<Demo>, max_rollouts: usize) -> Self {
        Self {
            demos: demos.len(),
            episodes: demos,
            max_rollouts,
        }
    }

    /// Adds a round's labelled episodes; returns how many old rollouts were dropped.
    pub fn add_round(&mut self, round: Vec<Demo>) -> usize {
        self.episodes.extend(round);
        let rollouts = self.episodes.len() - self.demos;
        if self.max_rollouts == 0 || rollouts <= self.max_rollouts {
            return 0;
        }
        let drop = rollouts - self.max_rollouts;
        self.episodes.drain(self.demos..self.demos + drop);
        drop
    }

    /// Every episode, demonstrations first.
    pub fn episodes(&self) -> &[Demo] {
        &self.episodes
    }

    /// How many of them are demonstrations.
    pub fn demonstrations(&self) -> usize {
        self.demos
    }
}

/// What the stage produced.
pub struct DaggerOutcome {
    /// The final policy (on the training device).
    pub policy: Policy,
    /// The start policy's validation.
    pub first_val: CollectSummary,
    /// The last round's validation.
    pub last_val: CollectSummary,
    /// The last round's checkpoint, relative to the run directory.
    pub final_checkpoint: PathBuf,
    /// Primitive environment steps of all rounds' rollouts (the budget RL is matched on).
    pub env_steps: u64,
}

/// A line of `dagger_log.jsonl`.
#[derive(Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum LogLine<'a> {
    /// A round's rollouts and what they added.
    Round {
        round: u64,
        beta: f64,
        policy_version: u64,
        /// Rollout metrics (the mixed policy, sampled).
        rollouts: &'a CollectSummary,
        /// Labelled turns received, and the share where the policy's own chunk differed.
        labelled_turns: usize,
        disagreed: f64,
        /// Complete labelled episodes added, episodes in D after, old rollouts dropped.
        added: usize,
        aggregate: usize,
        dropped: usize,
        /// All rounds' environment steps so far.
        env_steps: u64,
    },
    /// Every 10th training step.
    Train {
        round: u64,
        step: u64,
        loss: f64,
        accuracy: f64,
        lr: f64,
        grad_norm: f32,
    },
    /// The greedy validation after a round (round 0: the start policy).
    Val {
        round: u64,
        policy_version: u64,
        summary: &'a CollectSummary,
        seconds_rollout: f64,
        seconds_train: f64,
    },
}

/// Appends lines to `dagger_log.jsonl`, and writes them as TensorBoard scalars:
/// `dagger/...` at the training step, `dagger_round/...` and `dagger_val/...` at the round.
struct DaggerLog(std::fs::File, crate::tensorboard::EventWriter);

impl DaggerLog {
    fn open(run_dir: &Path) -> Result<Self> {
        let path = run_dir.join(LOG_FILE);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .with_context(|| format!("opening {}", path.display()))?;
        Ok(Self(
            file,
            crate::tensorboard::EventWriter::create(run_dir)?,
        ))
    }

    fn write(&mut self, line: &LogLine) -> Result<()> {
        serde_json::to_writer(&mut self.0, line)?;
        self.0.write_all(b"\n")?;
        let skip = ["round", "step", "policy_version"];
        match line {
            LogLine::Round { round, .. } => self.1.json_line(*round, "dagger_round", line, &skip),
            LogLine::Train { step, .. } => self.1.json_line(*step, "dagger", line, &skip),
            LogLine::Val { round, .. } => self.1.json_line(*round, "dagger_val", line, &skip),
        }
    }
}

/// Runs the DAgger stage from `policy`; `demos` are IL's demonstrations (collected here when
/// the run has no IL stage and `keep_demonstrations` is set).
pub fn run_dagger(
    ctx: &mut StageCtx,
    d: &DaggerSection,
    mut policy: Policy,
    demos: Option<Vec<Demo>>,
) -> Result<DaggerOutcome> {
    ctx.enter(TaskRange::Dagger);
    if ctx.opts.resume {
        forget_interrupted_attempt(ctx.run_dir, ctx.version)?;
        println!("DAgger: its aggregate is not checkpointed; the stage restarts from round 1");
    }
    let train = ctx.dataset.split("train")?;
    let pool = match d.train_episodes {
        0 => train.dataset.episodes.len(),
        n => n.min(train.dataset.episodes.len()),
    };
    let demos = match (d.keep_demonstrations, demos) {
        (false, _) => Vec::new(),
        (true, Some(demos)) => demos,
        (true, None) => crate::il::demonstrations(ctx, pool, &train.dataset)?,
    };
    let mut aggregate = Aggregate::new(demos, d.max_rollouts);
    let mut log = DaggerLog::open(ctx.run_dir)?;
    let first_val = ctx.validate(&policy, &d.val_split, d.val_episodes)?;
    print_val(d, 0, &first_val);
    log.write(&LogLine::Val {
        round: 0,
        policy_version: ctx.version,
        summary: &first_val,
        seconds_rollout: 0.0,
        seconds_train: 0.0,
    })?;
    let pcfg = policy.config().clone();
    let recipe = ImitationStep {
        pcfg: &pcfg,
        batch_episodes: d.batch_episodes,
        shards: ctx.cfg.run.grad_shards,
        max_grad_norm: d.max_grad_norm,
    };
    let mut optim: ModuleOptimizer = AdamWConfig::new().with_weight_decay(d.weight_decay).init();
    let (templates, template_ids) = episode_tasks(
        ctx.cfg,
        ctx.dataset,
        &TaskSpec {
            split: "train",
            episodes: pool,
            kind: PolicyKind::Dagger,
            policy_version: 0,
            flags: 0,
        },
        0,
    )?;
    let (mut env_steps, mut last_val) = (0u64, first_val.clone());
    let mut final_checkpoint = PathBuf::new();
    for round in 1..=d.rounds {
        let t_roll = Instant::now();
        let beta = d.beta_at(round);
        let version = ctx.publish(&policy)?;
        let picks = round_episodes(ctx.cfg.run.seed, round, pool, d.episodes_per_round);
        let (tasks, ids) = round_tasks(ctx, d, &templates, &template_ids, &picks, version, beta);
        let instructions = task_instructions(&tasks, &train.dataset);
        let mut buffer = DemoBuffer::default();
        let (mut turns, mut disagreed) = (0usize, 0usize);
        let log_name = format!("dagger_round_{round:03}.jsonl");
        let (records, rollouts) = ctx.run_tasks(tasks, &ids, &log_name, &mut |h, f| {
            turns += 1;
            disagreed += usize::from(h.flags & TurnRecordHeader::FLAG_DISAGREED != 0);
            buffer.push(h, f);
        })?;
        let labelled = buffer.finish(&expected_turns(&records, &instructions)).0;
        let added = labelled.len();
        let dropped = aggregate.add_round(labelled);
        env_steps += rollouts.env_steps;
        log.write(&LogLine::Round {
            round,
            beta,
            policy_version: version,
            rollouts: &rollouts,
            labelled_turns: turns,
            disagreed: disagreed as f64 / turns.max(1) as f64,
            added,
            aggregate: aggregate.episodes().len(),
            dropped,
            env_steps,
        })?;
        println!(
            "DAgger round {round}: beta {beta:.3}, {} rollouts (SR {:.3}, {} env steps), {turns} labelled turns ({:.0}% disagreed), D = {} episodes ({} demonstrations)",
            rollouts.episodes,
            rollouts.sr,
            rollouts.env_steps,
            100.0 * disagreed as f64 / turns.max(1) as f64,
            aggregate.episodes().len(),
            aggregate.demonstrations()
        );
        let seconds_rollout = t_roll.elapsed().as_secs_f64();
        let t_train = Instant::now();
        policy = train_round(
            ctx, d, &recipe, round, policy, &mut optim, &aggregate, &mut log,
        )?;
        let seconds_train = t_train.elapsed().as_secs_f64();
        last_val = ctx.validate(&policy, &d.val_split, d.val_episodes)?;
        print_val(d, round, &last_val);
        log.write(&LogLine::Val {
            round,
            policy_version: ctx.version,
            summary: &last_val,
            seconds_rollout,
            seconds_train,
        })?;
        final_checkpoint = checkpoint(ctx, d, round, &policy, &optim, &last_val)?;
    }
    Ok(DaggerOutcome {
        policy,
        first_val,
        last_val,
        final_checkpoint,
        env_steps,
    })
}

/// Round `round`'s training episodes: `n` indices of the pool, each pass over it a fresh
/// permutation drawn from (run seed, round), so no episode repeats before all have run.
pub fn round_episodes(seed: u64, round: u64, pool: usize, n: usize) -> Vec<usize> {
    let mut rng = stream(seed, Purpose::DaggerRound, round);
    let mut out = Vec::with_capacity(n);
    while out.len() < n && pool > 0 {
        let mut perm: Vec<usize> = (0..pool).collect();
        perm.shuffle(&mut rng);
        out.extend(perm.into_iter().take(n - out.len()));
    }
    out
}

/// The round's tasks: one per picked episode, the snapshot `version` mixed with the expert at
/// `beta`, ids from the stage's counter, seeds from the run seed and the task id.
fn round_tasks(
    ctx: &mut StageCtx,
    d: &DaggerSection,
    templates: &[TaskAssignment],
    template_ids: &[String],
    picks: &[usize],
    version: u64,
    beta: f64,
) -> (Vec<TaskAssignment>, Vec<String>) {
    let mut tasks = Vec::with_capacity(picks.len());
    let mut ids = Vec::with_capacity(picks.len());
    for &i in picks {
        let mut t = templates[i];
        t.task_id = ctx.next_task;
        ctx.next_task += 1;
        t.seed = ctx
            .cfg
            .run
            .seed
            .wrapping_mul(0x9e37_79b9_7f4a_7c15)
            .wrapping_add(t.task_id);
        t.policy_version = version;
        t.temperature = d.temperature;
        t.expert_mix = beta as f32;
        if d.greedy {
            t.flags |= TaskAssignment::FLAG_GREEDY;
        }
        tasks.push(t);
        ids.push(template_ids[i].clone());
    }
    (tasks, ids)
}

/// `steps_per_round` imitation steps on the aggregate, with a progress bar.
#[allow(clippy::too_many_arguments)]
fn train_round(
    ctx: &StageCtx,
    d: &DaggerSection,
    recipe: &ImitationStep,
    round: u64,
    mut policy: Policy,
    optim: &mut ModuleOptimizer,
    aggregate: &Aggregate,
    log: &mut DaggerLog,
) -> Result<Policy> {
    let pb = crate::console::bar(
        d.steps_per_round,
        &format!(
            "DAgger round {round} [{{bar:30}}] {{pos}}/{{len}} steps, {{per_sec}} ({{eta}}) {{msg}}"
        ),
    );
    let first = (round - 1) * d.steps_per_round;
    for step in first..first + d.steps_per_round {
        ctx.check_stop(|| format!("at DAgger step {step}"))?;
        let mut rng = stream(ctx.cfg.run.seed, Purpose::DaggerBatch, step);
        let (grads, st) = recipe.gradients(&policy, aggregate.episodes(), &mut rng)?;
        let what = format!("DAgger round {round} step {step}");
        crate::il::ensure_finite(&what, st.loss, st.grad_norm, ctx.run_dir)?;
        let lr = d.lr_at(step);
        policy = optim.step(lr, policy, grads);
        if step % 10 == 0 || step + 1 == first + d.steps_per_round {
            log.write(&LogLine::Train {
                round,
                step,
                loss: st.loss,
                accuracy: st.accuracy,
                lr,
                grad_norm: st.grad_norm,
            })?;
            pb.set_message(format!("loss {:.3} acc {:.2}", st.loss, st.accuracy));
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(policy)
}

fn print_val(d: &DaggerSection, round: u64, v: &CollectSummary) {
    let what = if round == 0 {
        "start".to_string()
    } else {
        format!("round {round}")
    };
    println!(
        "{}",
        crate::il::val_line(&format!("DAgger {what}"), &d.val_split, v)
    );
}

/// `checkpoints/dagger_round_<round>` (weights, AdamW state, the validation's metrics).
fn checkpoint(
    ctx: &StageCtx,
    d: &DaggerSection,
    round: u64,
    policy: &Policy,
    optim: &ModuleOptimizer,
    val: &CollectSummary,
) -> Result<PathBuf> {
    let state = RunState {
        step: round * d.steps_per_round,
        epoch: 0,
        iteration: round,
        stage: Stage::Dagger,
        rng_state: vec![ctx.cfg.run.seed, round],
        schema_version: shm_schema::LAYOUT_VERSION,
        policy_version: ctx.version,
        next_task: ctx.next_task,
        metrics: val.as_metrics(),
    };
    let rel = Path::new(CHECKPOINTS_DIR).join(format!("dagger_round_{round:03}"));
    Checkpoint::save(&ctx.run_dir.join(&rel), policy, Some(optim), &state)
        .context("saving a DAgger checkpoint")?;
    Ok(rel)
}

/// Removes what an interrupted attempt of the stage wrote (its log, its rounds' episode logs,
/// and validations newer than `version`), so a restarted stage records everything once.
fn forget_interrupted_attempt(run_dir: &Path, version: u64) -> Result<()> {
    for entry in std::fs::read_dir(run_dir).with_context(|| format!("{}", run_dir.display()))? {
        let path = entry?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        let newer_val = name
            .strip_prefix("val_")
            .and_then(|n| n.strip_suffix(".jsonl"))
            .and_then(|v| v.parse::<u64>().ok())
            .is_some_and(|v| v > version);
        if name == LOG_FILE || name.starts_with("dagger_round_") || newer_val {
            std::fs::remove_file(&path).with_context(|| format!("removing {}", path.display()))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::collect::EpisodeRecord;
    use shm_schema::EpisodeStatus;
    use std::collections::BTreeMap;

    fn demo(tag: u32, turns: usize) -> Demo {
        Demo {
            instruction: vec![tag],
            turns: vec![vec![tag, 9]; turns],
            frames: vec![vec![tag as u8; 3]; turns],
            labels: None,
            perturbed: Vec::new(),
        }
    }

    fn tags(a: &Aggregate) -> Vec<u32> {
        a.episodes().iter().map(|d| d.instruction[0]).collect()
    }

    #[test]
    fn the_aggregate_keeps_demonstrations_and_drops_the_oldest_rollouts() {
        let mut a = Aggregate::new(vec![demo(1, 2), demo(2, 3)], 3);
        assert_eq!(a.add_round(vec![demo(10, 1), demo(11, 1)]), 0);
        assert_eq!(tags(&a), [1, 2, 10, 11]);
        // Round 2 brings the rollouts to 4 > 3: the oldest (10) goes, the demonstrations stay.
        assert_eq!(a.add_round(vec![demo(20, 1), demo(21, 1)]), 1);
        assert_eq!(tags(&a), [1, 2, 11, 20, 21]);
        assert_eq!(a.demonstrations(), 2);
        let mut unbounded = Aggregate::new(vec![demo(1, 1)], 0);
        for r in 0..5 {
            unbounded.add_round(vec![demo(100 + r, 1)]);
        }
        assert_eq!(unbounded.episodes().len(), 6);
    }

    #[test]
    fn labelled_turns_become_episodes_and_errors_carry_none() {
        // Turn records of two tasks arrive interleaved and out of order; task 7's episode
        // errored after one turn.
        let mut buffer = DemoBuffer::default();
        let turn = |task, index, tokens: &[u32]| {
            let mut h = TurnRecordHeader {
                task_id: task,
                turn_index: index,
                ..Default::default()
            };
            h.set_tokens(shm_schema::TurnTokens {
                tokens,
                logprobs: &vec![0.0; tokens.len()],
                forced: &[],
            });
            h.flags |= TurnRecordHeader::FLAG_DISAGREED;
            h
        };
        let labelled = |task, index, tokens: &[u32], label: &[u32]| {
            let mut h = turn(task, index, tokens);
            h.set_label(label);
            h
        };
        buffer.push(&labelled(5, 1, &[0], &[2, 11]), &[1]);
        buffer.push(&labelled(7, 0, &[3, 11], &[3, 11]), &[9]);
        buffer.push(&labelled(5, 0, &[1, 11], &[0]), &[0]);
        let record = |task_id, status, turns| EpisodeRecord {
            task_id,
            episode_id: format!("ep{task_id}"),
            actor_id: 0,
            status,
            reason: String::new(),
            turns,
            collisions: 0,
            distance_to_goal: 0.0,
            success: false,
            oracle_success: false,
            spl: 0.0,
            ndtw: 0.0,
            sdtw: 0.0,
            path_length: 0.0,
            steps: 0,
        };
        let records = [
            record(5, EpisodeStatus::EarlyStopped, 2),
            record(7, EpisodeStatus::Error, 1),
        ];
        let instructions = BTreeMap::from([(5, vec![42]), (7, vec![43])]);
        let expected = expected_turns(&records, &instructions);
        assert_eq!(expected.len(), 1, "the errored episode is not expected");
        let (eps, incomplete) = buffer.finish(&expected);
        assert_eq!(incomplete, 0);
        assert_eq!(eps.len(), 1);
        // A failed (early-stopped) rollout is labelled data like any: turns in order.
        assert_eq!(eps[0].instruction, vec![42]);
        assert_eq!(
            eps[0].turns,
            vec![vec![1, 11], vec![0]],
            "what was executed"
        );
        assert_eq!(
            eps[0].labels,
            Some(vec![vec![0], vec![2, 11]]),
            "the expert's chunks"
        );
        assert_eq!(eps[0].frames, vec![vec![0], vec![1]]);
        assert_eq!(eps[0].target_tokens(), 3, "the labels are the targets");
    }

    #[test]
    fn rounds_draw_distinct_episodes_until_the_pool_is_spent() {
        let r1 = round_episodes(3, 1, 10, 10);
        let mut sorted = r1.clone();
        sorted.sort();
        assert_eq!(sorted, (0..10).collect::<Vec<_>>(), "a permutation");
        assert_ne!(
            r1,
            round_episodes(3, 2, 10, 10),
            "another round, another draw"
        );
        assert_eq!(
            r1,
            round_episodes(3, 1, 10, 10),
            "a function of seed and round"
        );
        let long = round_episodes(3, 1, 4, 10);
        assert_eq!(long.len(), 10);
        for pass in long.chunks(4).take(2) {
            let mut p = pass.to_vec();
            p.sort();
            assert_eq!(p, vec![0, 1, 2, 3]);
        }
        assert!(round_episodes(3, 1, 0, 5).is_empty());
    }
}
