//! What every stage of the learner process (collect, IL, RL, eval) works through: the rollout
//! plane (transport endpoint and task scheduler), the run's configs and directory, the stop
//! flag, the run-wide policy version counter and the current stage's task ids. A stage holds a
//! `&mut StageCtx` and calls its methods to make tasks, run them, publish and validate.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use run_contract::RunConfig;
use run_contract::tasks::TaskRange;
use shm_schema::{PolicyKind, TaskAssignment, TurnRecordHeader};
use simcore::benchmark::Benchmark;
use transport::LearnerEndpoint;

use crate::checkpoint::Stage;
use crate::collect::{CollectSummary, Collector, EpisodeRecord, TaskSpec, episode_tasks};
use crate::il::shape_hash;
use crate::scheduler::Scheduler;
use policy::Policy;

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

/// The learner's surroundings while it runs a stage.
pub struct StageCtx<'a> {
    /// The learner's end of the rollout plane.
    pub endpoint: &'a mut dyn LearnerEndpoint,
    /// Task bookkeeping across the whole run (it remembers the actors between stages).
    pub sched: &'a mut Scheduler,
    /// The run's resolved config.
    pub cfg: &'a RunConfig,
    /// The dataset: split files, scenes and agent settings.
    pub dataset: &'a Benchmark,
    /// Where logs, results and checkpoints go.
    pub run_dir: &'a Path,
    /// Polled between events: true once Ctrl-C (or SIGTERM) arrived.
    pub stop: &'a dyn Fn() -> bool,
    /// Resume and testing hooks.
    pub opts: &'a StageOptions,
    /// The last policy version published; snapshots are numbered across the whole run.
    pub version: u64,
    /// The next free task id of the current stage's range ([`Self::enter`]).
    pub next_task: u64,
    /// The actors' evaluation trajectories not yet written into a submission file.
    pub trajectories: crate::predictions::Trajectories,
}

impl StageCtx<'_> {
    /// Starts numbering tasks from `range`'s first id.
    pub fn enter(&mut self, range: TaskRange) {
        self.next_task = range.first();
    }

    /// Fails with `what` when the run was interrupted.
    pub fn check_stop(&self, what: impl FnOnce() -> String) -> Result<()> {
        if (self.stop)() {
            anyhow::bail!("interrupted {}", what());
        }
        Ok(())
    }

    /// The tasks of `spec`, numbered from the next free id (advanced past them).
    pub fn episode_tasks(&mut self, spec: TaskSpec) -> Result<(Vec<TaskAssignment>, Vec<String>)> {
        let (tasks, ids) = episode_tasks(self.cfg, self.dataset, &spec, self.next_task)?;
        self.next_task += tasks.len() as u64;
        Ok((tasks, ids))
    }

    /// Runs `tasks` through the actors until every one has ended exactly once, a line per
    /// episode in `<run_dir>/<log_name>`, with a progress bar. `on_turn` sees every turn
    /// record as it arrives (the frame borrowed from the transport); Ctrl-C aborts.
    pub fn run_tasks(
        &mut self,
        tasks: Vec<TaskAssignment>,
        episode_ids: &[String],
        log_name: &str,
        on_turn: &mut dyn FnMut(&TurnRecordHeader, &[u8]),
    ) -> Result<(Vec<EpisodeRecord>, CollectSummary)> {
        let t0 = Instant::now();
        let total = tasks.len();
        let before = self.sched.stats();
        // Evaluation episodes leave trajectories for a submission file.
        let eval_split = (tasks.iter())
            .find(|t| t.flags & TaskAssignment::FLAG_EVAL != 0)
            .and_then(|t| run_contract::splits::split_name(t.episode.split));
        // An evaluation's records are written as `<log>.partial` and renamed when the last
        // episode is in, so a run killed mid-evaluation leaves no file that looks complete.
        let writing = match eval_split {
            Some(_) => format!("{log_name}.partial"),
            None => log_name.to_string(),
        };
        let mut collector = Collector::new(self.cfg, self.run_dir, &writing)?;
        collector.submit(self.sched, tasks, episode_ids);
        let pb = crate::console::bar(
            total as u64,
            "{msg} [{bar:30}] {pos}/{len} episodes, {per_sec} ({eta})",
        );
        pb.set_message(log_name.trim_end_matches(".jsonl").to_string());
        let mut records = Vec::new();
        while collector.outstanding() > 0 {
            self.check_stop(|| format!("with {} of {total} episodes done", records.len()))?;
            let new = collector.pump(self.endpoint, self.sched, on_turn)?;
            pb.inc(new.len() as u64);
            records.extend(new);
        }
        pb.finish_and_clear();
        collector.flush()?;
        if writing != log_name {
            let (from, to) = (self.run_dir.join(&writing), self.run_dir.join(log_name));
            std::fs::rename(&from, &to)
                .with_context(|| format!("renaming {} to {}", from.display(), to.display()))?;
        }
        let mut summary = CollectSummary::from_records(&records);
        let st = self.sched.stats();
        summary.reissued = st.reissued - before.reissued;
        summary.restarts = st.restarts - before.restarts;
        summary.revived = st.revived - before.revived;
        summary.turn_records = collector.turn_records();
        summary.seconds = t0.elapsed().as_secs_f64();
        summary.env_steps = records.iter().map(|r| r.steps as u64).sum();
        summary.env_steps_per_s = summary.env_steps as f64 / summary.seconds.max(1e-9);
        summary.log = log_name.to_string();
        if let Some(split) = eval_split {
            let traj = self.trajectories.take(self.run_dir, &records)?;
            let ok = records.len() - summary.errors;
            let videos = crate::videos::write_eval_videos(
                self.run_dir,
                log_name,
                self.dataset,
                split,
                &self.cfg.actor.camera,
                &traj,
                self.cfg.run.eval_videos,
            );
            if let Err(e) = videos {
                tracing::warn!("{log_name}: episode videos not drawn: {e:#}");
            }
            crate::predictions::write_submission(
                self.run_dir,
                log_name,
                self.dataset,
                split,
                traj,
                ok,
            )?;
        }
        Ok((records, summary))
    }

    /// Publishes `policy` as the next version and returns that version.
    pub fn publish(&mut self, policy: &Policy) -> Result<u64> {
        self.version += 1;
        let bytes = policy.to_bytes()?;
        self.endpoint
            .publish_policy(self.version, shape_hash(policy), &bytes)
            .context("publishing the policy snapshot")?;
        Ok(self.version)
    }

    /// Publishes `policy` as the next version and runs the first `episodes` episodes of
    /// `split` greedily through the actors (`val_<version>.jsonl`).
    pub fn validate(
        &mut self,
        policy: &Policy,
        split: &str,
        episodes: usize,
    ) -> Result<CollectSummary> {
        let version = self.publish(policy)?;
        let (tasks, ids) = self.episode_tasks(TaskSpec {
            split,
            episodes,
            kind: PolicyKind::LearnerSnapshot,
            policy_version: version,
            flags: TaskAssignment::FLAG_EVAL | TaskAssignment::FLAG_GREEDY,
        })?;
        let log = format!("val_{version:04}.jsonl");
        let (_, summary) = self.run_tasks(tasks, &ids, &log, &mut |_, _| {})?;
        Ok(summary)
    }
}
