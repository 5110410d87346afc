//! The learner's side of the rollout plane: the tasks of a split ([`TaskSpec`], budgets and
//! seeds), the event loop that hands them to the actors and counts each episode end once
//! ([`Collector`]), the record of every episode and the summaries of a group of them. Every stage
//! (collect, IL, RL, eval) runs its episodes through it, via `StageCtx`.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use shm_schema::{EpisodeEnd, EpisodeRef, EpisodeStatus, PolicyKind, SceneId, TaskAssignment};
use simcore::benchmark::Benchmark;
use transport::{LearnerEndpoint, LearnerEvent};

use crate::scheduler::{Ignored, Scheduler};
use run_contract::config::RunConfig;
use run_contract::splits::{split_code, split_names};

/// One finished episode as recorded in `episodes.jsonl`.
#[derive(Clone, Debug, Serialize)]
pub struct EpisodeRecord {
    /// Task id.
    pub task_id: u64,
    /// Dataset episode id.
    pub episode_id: String,
    /// The actor that ran it.
    pub actor_id: u32,
    /// How it ended (logged as "success", "failed", "early_stopped" or "error").
    #[serde(serialize_with = "status_name")]
    pub status: EpisodeStatus,
    /// Why it failed, for errors.
    pub reason: String,
    /// Turns taken.
    pub turns: u32,
    /// Collided forward moves.
    pub collisions: u32,
    /// Final geodesic distance to the goal (NE).
    pub distance_to_goal: f32,
    /// Whether it ended within 3 m after STOP.
    pub success: bool,
    /// Oracle success.
    pub oracle_success: bool,
    /// SPL.
    pub spl: f32,
    /// nDTW.
    pub ndtw: f32,
    /// SDTW.
    pub sdtw: f32,
    /// Path length.
    pub path_length: f32,
    /// Primitive steps taken.
    pub steps: u32,
}

/// Writes a status by its name.
fn status_name<S: serde::Serializer>(s: &EpisodeStatus, out: S) -> Result<S::Ok, S::Error> {
    out.serialize_str(s.name())
}

impl EpisodeRecord {
    /// Builds the record of an episode end.
    pub fn new(end: &EpisodeEnd, episode_id: &str) -> Self {
        // An undecodable status is an error the actor could not even report properly.
        let status = end.status().unwrap_or(EpisodeStatus::Error);
        let m = &end.metrics;
        Self {
            task_id: end.task_id,
            episode_id: episode_id.to_string(),
            actor_id: end.actor_id,
            status,
            reason: end.reason.as_str().unwrap_or("<undecodable>").to_string(),
            turns: end.n_turns,
            collisions: end.collisions,
            distance_to_goal: m.distance_to_goal,
            success: status == EpisodeStatus::Success,
            oracle_success: m.oracle_success != 0,
            spl: m.spl,
            ndtw: m.ndtw,
            sdtw: m.sdtw,
            path_length: m.path_length,
            steps: m.steps,
        }
    }
}

/// Means of the recorded episodes that did not fail with an error.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct CollectSummary {
    /// Episodes finished.
    pub episodes: usize,
    /// Episodes that ended in an error (missing scene, bad task...).
    pub errors: usize,
    /// Mean NE over finite values.
    #[serde(deserialize_with = "f64_or_nan")]
    pub ne: f64,
    /// Oracle success rate.
    #[serde(deserialize_with = "f64_or_nan")]
    pub osr: f64,
    /// Success rate.
    #[serde(deserialize_with = "f64_or_nan")]
    pub sr: f64,
    /// Mean SPL.
    #[serde(deserialize_with = "f64_or_nan")]
    pub spl: f64,
    /// Mean nDTW.
    #[serde(deserialize_with = "f64_or_nan")]
    pub ndtw: f64,
    /// Share of episodes that ended without STOP: the step budget ran out (an evaluation's:
    /// the step limit) or the policy's context was full.
    #[serde(deserialize_with = "f64_or_nan")]
    pub early_stop_rate: f64,
    /// Episodes that ended because the policy's context was full (training rollouts only:
    /// an evaluation's context slides).
    #[serde(default)]
    pub context_full: usize,
    /// Evaluated episodes that ran on after their context filled, the context sliding over
    /// recent turns (a decoder without the window would have ended them there).
    #[serde(default)]
    pub context_slid: usize,
    /// Tasks re-issued after an actor restart or timeout.
    pub reissued: u64,
    /// Actor restarts seen.
    pub restarts: u64,
    /// Actors declared dead for silence that were heard from again and given work.
    #[serde(default)]
    pub revived: u64,
    /// Turn records received.
    pub turn_records: u64,
    /// Wall time of the stage in seconds.
    #[serde(deserialize_with = "f64_or_nan")]
    pub seconds: f64,
    /// Primitive environment steps taken by all episodes.
    pub env_steps: u64,
    /// Environment steps per wall-clock second (rendering, motion, policy, transport).
    #[serde(deserialize_with = "f64_or_nan")]
    pub env_steps_per_s: f64,
    /// Episodes whose start or goal is off simcore's navmesh, or whose goal is unreachable
    /// (each named in the learner's log as it ends).
    #[serde(default)]
    pub off_navmesh: usize,
    /// The run-directory file holding these episodes' records (`val_0004.jsonl`, …): what a
    /// study or `learner compare` reads them back from.
    #[serde(default)]
    pub log: String,
}

use run_contract::tasks::{CONTEXT_FULL_REASON, CONTEXT_SLID_REASON, NAVMESH_REASON_PREFIX};

/// An `f64` that JSON wrote as `null` (serde_json's spelling of NaN) reads back as NaN.
fn f64_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

impl CollectSummary {
    /// The validation metrics a checkpoint records (`val_sr`, `val_spl`, `val_ndtw`, `val_ne`).
    pub fn as_metrics(&self) -> BTreeMap<String, f64> {
        [
            ("val_sr", self.sr),
            ("val_spl", self.spl),
            ("val_ndtw", self.ndtw),
            ("val_ne", self.ne),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }

    /// Aggregates records.
    pub fn from_records(records: &[EpisodeRecord]) -> Self {
        let ok: Vec<&EpisodeRecord> = records
            .iter()
            .filter(|r| r.status != EpisodeStatus::Error)
            .collect();
        let n = ok.len().max(1) as f64;
        let mean = |f: &dyn Fn(&EpisodeRecord) -> f64| ok.iter().map(|r| f(r)).sum::<f64>() / n;
        let finite: Vec<f64> = ok
            .iter()
            .map(|r| r.distance_to_goal as f64)
            .filter(|d| d.is_finite())
            .collect();
        // No finite distance at all (every goal unreachable) is not an NE of 0.
        let ne = if finite.is_empty() && !ok.is_empty() {
            f64::INFINITY
        } else {
            finite.iter().sum::<f64>() / finite.len().max(1) as f64
        };
        Self {
            episodes: records.len(),
            errors: records.len() - ok.len(),
            off_navmesh: ok
                .iter()
                .filter(|r| r.reason.starts_with(NAVMESH_REASON_PREFIX))
                .count(),
            context_full: ok
                .iter()
                .filter(|r| r.reason == CONTEXT_FULL_REASON)
                .count(),
            context_slid: (ok.iter())
                .filter(|r| r.reason.starts_with(CONTEXT_SLID_REASON))
                .count(),
            ne,
            osr: mean(&|r| r.oracle_success as u8 as f64),
            sr: mean(&|r| r.success as u8 as f64),
            spl: mean(&|r| r.spl as f64),
            ndtw: mean(&|r| r.ndtw as f64),
            early_stop_rate: mean(&|r| (r.status == EpisodeStatus::EarlyStopped) as u8 as f64),
            ..Default::default()
        }
    }
}

/// Which episodes a group of tasks runs, and how.
#[derive(Clone, Copy, Debug)]
pub struct TaskSpec<'s> {
    /// The dataset split.
    pub split: &'s str,
    /// The first this many episodes of the split (0: all of them).
    pub episodes: usize,
    /// The policy the actors drive them with.
    pub kind: PolicyKind,
    /// The snapshot version a learner-policy task asks for (0 otherwise).
    pub policy_version: u64,
    /// [`TaskAssignment`] flags (eval, greedy).
    pub flags: u32,
}

/// The tasks of `spec`, numbered from `first_id`, seeds from the run seed and the task id. An
/// evaluation task's step budget is the step limit (VLN-CE's protocol: its ground truth is
/// never read here); a training task's is the early-stop budget from the expert's length.
pub fn episode_tasks(
    cfg: &RunConfig,
    dataset: &Benchmark,
    spec: &TaskSpec,
    first_id: u64,
) -> crate::Result<(Vec<TaskAssignment>, Vec<String>)> {
    let TaskSpec {
        split,
        episodes: n,
        kind,
        policy_version,
        flags,
    } = *spec;
    let bad = |e: simcore::Error| crate::Error::InvalidConfig(e.to_string());
    let data = dataset.split(split).map_err(bad)?;
    let (ds, gt) = (&data.dataset, &data.gt);
    let code = split_code(split)
        .ok_or_else(|| crate::Error::InvalidConfig(format!("unknown split {split}")))?;
    let n = if n == 0 { ds.episodes.len() } else { n };
    let mut tasks = Vec::new();
    let mut ids = Vec::new();
    let eval = flags & TaskAssignment::FLAG_EVAL != 0;
    for (i, e) in ds.episodes.iter().take(n).enumerate() {
        let step_budget = if eval {
            cfg.actor.eval_budget()
        } else {
            let expert_len = (gt.get(&e.episode_id))
                .map_or(cfg.actor.max_episode_steps as usize, |g| g.actions.len());
            cfg.actor.training_budget(expert_len)
        };
        let episode_id = SceneId::new(&e.episode_id)
            .map_err(|err| crate::Error::InvalidConfig(err.to_string()))?;
        let task_id = first_id + i as u64;
        tasks.push(TaskAssignment {
            task_id,
            episode: EpisodeRef {
                split: code,
                reserved: 0,
                index: i as u64,
                episode_id,
            },
            seed: cfg
                .run
                .seed
                .wrapping_mul(0x9e37_79b9_7f4a_7c15)
                .wrapping_add(task_id),
            step_budget,
            temperature: 1.0,
            policy_kind: kind as u32,
            policy_version,
            flags,
            ..Default::default()
        });
        ids.push(e.episode_id.clone());
    }
    Ok((tasks, ids))
}

/// A scheduler for a whole run (it remembers the actors across stages), with the scene of
/// every episode of `dataset`'s splits, so that a scene's episodes go to one actor.
pub fn run_scheduler(cfg: &RunConfig, dataset: &Benchmark) -> Scheduler {
    let mut s = Scheduler::new(
        cfg.run.tasks_per_actor as usize,
        Duration::from_secs_f64(cfg.run.heartbeat_timeout_s),
    );
    s.set_scene_keys(scene_keys(dataset));
    s
}

/// A key per (split code, episode index) naming the episode's scene (FNV-1a of its id); splits
/// whose files are missing are skipped (their tasks then go anywhere).
pub fn scene_keys(dataset: &Benchmark) -> BTreeMap<(u32, u64), u64> {
    let mut keys = BTreeMap::new();
    let present = dataset.present_splits();
    for (code, split) in split_names().iter().enumerate() {
        if !present.contains(split) {
            continue;
        }
        let Ok(data) = dataset.split(split) else {
            continue;
        };
        for (i, e) in data.dataset.episodes.iter().enumerate() {
            let key = e.scene_id.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
            });
            keys.insert((code as u32, i as u64), key);
        }
    }
    keys
}

/// The learner's side of the rollout plane for one log: tasks go in with [`Collector::submit`]
/// and come back as episode records from [`Collector::pump`], each counted once; turn records
/// are handed to a callback as they arrive. Several groups of tasks may be in flight at once
/// (RL's look-ahead batches); one collector must then see all events, as the transport hands
/// each event out once.
pub struct Collector {
    id_of: BTreeMap<u64, String>,
    outstanding: std::collections::BTreeSet<u64>,
    log: std::fs::File,
    log_path: std::path::PathBuf,
    timeout: Duration,
    actor_wait: Duration,
    last_progress: Instant,
    turns: u64,
}

impl Collector {
    /// A collector writing one line per episode to a fresh `<run_dir>/<log_name>`: a log a
    /// resumed run writes again (its demonstrations, a validation it re-runs) replaces the
    /// interrupted attempt's, torn last line included, instead of doubling it.
    pub fn new(cfg: &RunConfig, run_dir: &Path, log_name: &str) -> anyhow::Result<Self> {
        Self::open(cfg, run_dir, log_name, false)
    }

    /// A collector appending to `<run_dir>/<log_name>` (RL's episode log, which a resume has
    /// cut back to its checkpoint first).
    pub fn appending(cfg: &RunConfig, run_dir: &Path, log_name: &str) -> anyhow::Result<Self> {
        Self::open(cfg, run_dir, log_name, true)
    }

    fn open(cfg: &RunConfig, run_dir: &Path, log_name: &str, append: bool) -> anyhow::Result<Self> {
        use anyhow::Context;
        let log_path = run_dir.join(log_name);
        let log = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(append)
            .truncate(!append)
            .open(&log_path)
            .with_context(|| format!("opening {}", log_path.display()))?;
        Ok(Self {
            id_of: BTreeMap::new(),
            outstanding: Default::default(),
            log,
            log_path,
            timeout: Duration::from_secs_f64(cfg.run.heartbeat_timeout_s),
            actor_wait: Duration::from_secs_f64(cfg.run.actor_wait_s),
            last_progress: Instant::now(),
            turns: 0,
        })
    }

    /// Hands tasks (with their dataset episode ids) to the scheduler.
    pub fn submit(&mut self, sched: &mut Scheduler, tasks: Vec<TaskAssignment>, ids: &[String]) {
        for (t, id) in tasks.iter().zip(ids) {
            self.id_of.insert(t.task_id, id.clone());
            self.outstanding.insert(t.task_id);
        }
        if self.outstanding.len() == tasks.len() {
            self.last_progress = Instant::now();
        }
        sched.submit(tasks);
    }

    /// Tasks submitted whose episode end has not been counted yet.
    pub fn outstanding(&self) -> usize {
        self.outstanding.len()
    }

    /// Turn records seen so far.
    pub fn turn_records(&self) -> u64 {
        self.turns
    }

    /// One round of the event loop: takes every pending event, counts episode ends (each
    /// once), re-issues the tasks of silent actors, dispatches queued tasks, and waits up to
    /// 20 ms when nothing happened. Fails when no episode has ended for six heartbeat
    /// timeouts while tasks are outstanding.
    pub fn pump(
        &mut self,
        endpoint: &mut dyn LearnerEndpoint,
        sched: &mut Scheduler,
        on_turn: &mut dyn FnMut(&shm_schema::TurnRecordHeader, &[u8]),
    ) -> anyhow::Result<Vec<EpisodeRecord>> {
        use anyhow::Context;
        let now = Instant::now();
        let mut new_records = Vec::new();
        let id_of = &self.id_of;
        let turns = &mut self.turns;
        let n = endpoint.poll(&mut |ev| match ev {
            LearnerEvent::Hello(h) => {
                tracing::info!(actor = h.actor_id, pid = h.pid, "actor connected");
                sched.on_hello(h.actor_id, h.pid, now);
            }
            LearnerEvent::HelloRefused { hello, error } => {
                tracing::error!(actor = hello.actor_id, pid = hello.pid, "refused actor: {error}");
            }
            LearnerEvent::Heartbeat(h) => {
                if sched.on_heartbeat(h.actor_id, now) {
                    tracing::warn!(actor = h.actor_id, "actor heard from again after falling silent; giving it work");
                }
            }
            // Only turns of unfinished tasks, from an actor each was given to.
            LearnerEvent::Turn(t) if !sched.was_given(t.header.task_id, t.header.actor_id) => {
                tracing::debug!(task = t.header.task_id, actor = t.header.actor_id, "turn record not taken");
            }
            LearnerEvent::Turn(t) => match turn_record_problem(t.header) {
                // An actor of this build never sends one; the episode then lacks the turn
                // and is not trained on.
                Some(why) => tracing::warn!(task = t.header.task_id, actor = t.header.actor_id, "turn record refused: {why}"),
                None => {
                    *turns += 1;
                    on_turn(t.header, t.frame);
                }
            },
            LearnerEvent::EpisodeEnd(end) => {
                if sched.on_heartbeat(end.actor_id, now) {
                    tracing::warn!(actor = end.actor_id, "actor heard from again after falling silent; giving it work");
                }
                match sched.on_episode_end(&end) {
                    Ok(()) => {
                        let rec = EpisodeRecord::new(&end, id_of.get(&end.task_id).map_or("?", |s| s.as_str()));
                        if rec.status == EpisodeStatus::Error {
                            tracing::warn!(task = end.task_id, episode = %rec.episode_id, actor = end.actor_id, "episode failed: {}", rec.reason);
                        } else if rec.reason.starts_with(NAVMESH_REASON_PREFIX) {
                            tracing::warn!(task = end.task_id, episode = %rec.episode_id, actor = end.actor_id, "{}", rec.reason);
                        }
                        new_records.push(rec);
                    }
                    Err(Ignored::NotLeased) => tracing::warn!(task = end.task_id, actor = end.actor_id, "episode end from an actor the task was never given to: not counted"),
                    Err(why) => tracing::debug!(task = end.task_id, ?why, "episode end not counted"),
                }
            }
        })?;
        let name = self.log_path.display();
        for r in &new_records {
            self.outstanding.remove(&r.task_id);
            serde_json::to_writer(&mut self.log, r).with_context(|| format!("writing {name}"))?;
            self.log
                .write_all(b"\n")
                .with_context(|| format!("writing {name}"))?;
            self.last_progress = Instant::now();
        }
        for dead in sched.check_timeouts(now) {
            tracing::warn!(
                actor = dead,
                "actor silent for {:?}; re-issuing its tasks",
                self.timeout
            );
        }
        let sent = sched.dispatch(|actor, task| endpoint.send_task(actor, task));
        if n == 0 && sent == 0 {
            endpoint.wait(Duration::from_millis(20))?;
        }
        // Live actors that finish nothing are stuck; with every actor silent the run waits
        // longer for one to come back (a stalled or paused process resumes, launch restarts a
        // crashed one).
        let stuck_for = self.last_progress.elapsed();
        if !self.outstanding.is_empty() {
            let live = sched.live_actors();
            let limit = if live == 0 {
                self.actor_wait
            } else {
                self.timeout * 6
            };
            if stuck_for > limit {
                let silent = sched
                    .silent_for(Instant::now())
                    .map_or("no actor ever connected".to_string(), |d| {
                        format!("the last actor heard from {:.0} s ago", d.as_secs_f64())
                    });
                anyhow::bail!(
                    "no episode finished for {:.0} s ({live} live actors, {silent}, {} tasks outstanding); giving up",
                    stuck_for.as_secs_f64(),
                    self.outstanding.len()
                );
            }
        }
        Ok(new_records)
    }

    /// Flushes the episode log.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        use anyhow::Context;
        self.log
            .flush()
            .with_context(|| format!("writing {}", self.log_path.display()))
    }
}

/// `", N off the navmesh or unreachable (named in logs/learner.log)"` and `", N ran on past a
/// full context"` when any, else nothing: what a printed summary line adds so such episodes
/// never pass unremarked.
pub fn episode_notes(s: &CollectSummary) -> String {
    let mut note = String::new();
    if s.off_navmesh > 0 {
        note += &format!(
            ", {} off the navmesh or unreachable (named in logs/learner.log)",
            s.off_navmesh
        );
    }
    if s.context_slid > 0 {
        note += &format!(", {} ran on past a full context", s.context_slid);
    }
    note
}

/// Why a turn record cannot be trained on, if it cannot: its action tokens (and a DAgger
/// label) must parse as a turn, its behaviour log-probs and pose be finite. Anything else would
/// index past the action embedding or turn the loss non-finite, so such a record (from a
/// buggy or forged actor) is dropped at the door, named in the log.
pub fn turn_record_problem(h: &shm_schema::TurnRecordHeader) -> Option<String> {
    use policy::actions::tokens_to_turn;
    let tokens = h.tokens();
    if let Err(e) = tokens_to_turn(&tokens) {
        return Some(format!("its action tokens {tokens:?}: {e}"));
    }
    if let Some(label) = h.label()
        && let Err(e) = tokens_to_turn(&label)
    {
        return Some(format!("its label {label:?}: {e}"));
    }
    if let Some(lp) = h.token_logprobs().iter().find(|lp| !lp.is_finite()) {
        return Some(format!("a behaviour log-prob of {lp}"));
    }
    let p = h.pose;
    if ![p.x, p.y, p.z, p.yaw].iter().all(|v| v.is_finite()) {
        return Some(format!(
            "its pose ({}, {}, {}, yaw {})",
            p.x, p.y, p.z, p.yaw
        ));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::turn_record_problem;
    use shm_schema::{TurnRecordHeader, TurnTokens};

    fn header(tokens: &[u32], logprob: f32) -> TurnRecordHeader {
        let mut h = TurnRecordHeader::default();
        h.set_tokens(TurnTokens {
            tokens,
            logprobs: &vec![logprob; tokens.len()],
            forced: &[],
        });
        h
    }

    #[test]
    fn records_an_actor_could_not_have_sent_are_named() {
        use policy::actions::{END_OF_TURN, FORWARD_50, STOP};
        assert_eq!(
            turn_record_problem(&header(&[FORWARD_50, END_OF_TURN], -0.3)),
            None
        );
        assert_eq!(turn_record_problem(&header(&[STOP], 0.0)), None);
        assert_eq!(turn_record_problem(&header(&[END_OF_TURN], -1.0)), None);
        let why = turn_record_problem(&header(&[FORWARD_50, 200], -0.3)).unwrap();
        assert!(why.contains("200"), "{why}");
        let why = turn_record_problem(&header(&[END_OF_TURN, FORWARD_50], -0.3)).unwrap();
        assert!(why.contains("action tokens"), "{why}");
        let why = turn_record_problem(&header(&[FORWARD_50], f32::NAN)).unwrap();
        assert!(why.contains("NaN"), "{why}");
        let mut labelled = header(&[FORWARD_50], -0.1);
        labelled.set_label(&[99]);
        assert!(turn_record_problem(&labelled).unwrap().contains("label"));
        let mut lost = header(&[FORWARD_50], -0.1);
        lost.pose.x = f32::INFINITY;
        assert!(turn_record_problem(&lost).unwrap().contains("pose"));
    }
}
