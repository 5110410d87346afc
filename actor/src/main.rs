//! The `actor` binary: one rollout worker of a run (started by `launch`). It connects to the
//! learner, keeps a scene cache that a preloader fills with the scenes of queued tasks, runs
//! each task's episode with the policy it names, streams every turn and reports the episode end.
//! A task that cannot run (missing scene or episode) ends with an error the learner logs; the
//! actor keeps serving.

use std::collections::VecDeque;

use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant};

use actor::drivers::{
    DaggerDriver, ExpertDriver, ExpertTeacher, PolicyDriver, RandomDriver, TurnPolicy,
};
use actor::runner::{EndReason, EpisodeRules, run_episode};
use anyhow::Result;
use clap::Parser;
use run_contract::RunConfig;
use run_contract::process::{EXIT_BAD_SETUP, EXIT_SCHEMA_MISMATCH, ProcessArgs};
use run_contract::splits::split_name;
use run_contract::tasks::{CONTEXT_FULL_REASON, CONTEXT_SLID_REASON, NAVMESH_REASON_PREFIX};
use shm_schema::{
    ControlCommand, EpisodeEnd, EpisodeMetrics, EpisodeStatus, Heartbeat, PolicyKind,
    Pose as WirePose, Reason, TaskAssignment, TurnRecordHeader, TurnTokens,
};
use simcore::benchmark::{Benchmark, GtSource, SplitData};
use simcore::cache::{Preloader, SceneCache};
use simcore::metrics::MetricsConfig;
use simcore::motion::Action;
use transport::{ActorEndpoint, TransportError};

#[derive(Parser)]
#[command(
    name = "actor",
    version,
    about = "An activevln-rs rollout worker (started by launch)",
    after_help = run_contract::process::RUN_EXIT_CODES
)]
struct Args {
    #[command(flatten)]
    process: ProcessArgs,
    /// This actor's id (0-based); required for local actors. A remote actor (`--connect`)
    /// without one gets the learner's next free id.
    #[arg(long, required_unless_present = "connect")]
    actor_id: Option<u32>,
    /// Join a running learner on another machine over Zenoh at this endpoint
    /// (`tcp/<host>:<port>`, the learner's `[remote] listen`), whatever the config's
    /// transport. Needs the run's config (`--config`), id (`--run-id`) and secret
    /// (`--secret-file`); `--run-dir` is a local directory for this actor's files. A generated
    /// dataset is generated here when missing.
    #[arg(long)]
    connect: Option<String>,
}

struct Actor {
    id: u32,
    cfg: RunConfig,
    dataset: Benchmark,
    cache: Arc<SceneCache>,
    /// Builds a world from a scene id (what the cache calls; used directly without a cache).
    loader: simcore::cache::Loader,
    preloader: Option<Preloader>,
    done: u64,
    /// The newest policy snapshot loaded, with its version.
    policy: Option<(u64, policy::Policy)>,
    /// `<run>/trajectories/actor-<id>.jsonl`: every evaluation episode's trajectory, from
    /// which the learner writes each evaluation's submission file. Opened on first use.
    trajectories: Trajectories,
}

/// Appends evaluation trajectories, one JSON line per episode.
struct Trajectories {
    path: std::path::PathBuf,
    file: Option<std::fs::File>,
}

impl Trajectories {
    fn append(&mut self, line: &serde_json::Value) -> Result<(), String> {
        use std::io::Write;
        if self.file.is_none() {
            if let Some(dir) = self.path.parent() {
                std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
            }
            let f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&self.path)
                .map_err(|e| format!("{}: {e}", self.path.display()))?;
            self.file = Some(f);
        }
        let mut text = line.to_string();
        text.push('\n');
        // One write per line: with O_APPEND a reader never sees half of another line's bytes.
        (self.file.as_mut().expect("just opened"))
            .write_all(text.as_bytes())
            .map_err(|e| format!("{}: {e}", self.path.display()))
    }
}

fn main() -> ExitCode {
    let args = Args::parse();
    run_contract::process::init_tracing();
    let _ = nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM);
    match run(args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            if let Some(TransportError::Schema(_)) = e.downcast_ref::<TransportError>() {
                return ExitCode::from(EXIT_SCHEMA_MISMATCH as u8);
            }
            ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> Result<ExitCode> {
    let p = &args.process;
    let remote = args.connect.is_some();
    let (cfg, dataset) = match RunConfig::load(&p.config)
        .map_err(anyhow::Error::from)
        .and_then(|c| {
            if remote {
                prepare_generated_dataset(&c)?;
            }
            Ok((c.dataset.open()?, c))
        }) {
        Ok((d, c)) => (c, d),
        Err(e) => {
            eprintln!("error: {e:#}");
            return Ok(ExitCode::from(EXIT_BAD_SETUP as u8));
        }
    };
    let mut tcfg = p.transport(&cfg);
    let id = match &args.connect {
        Some(endpoint) => {
            tcfg.kind = transport::TransportKind::Zenoh;
            tcfg.zenoh_connect = endpoint.clone();
            args.actor_id.unwrap_or(transport::ANY_ACTOR)
        }
        None => args
            .actor_id
            .expect("clap requires --actor-id without --connect"),
    };
    let mut endpoint = connect(&tcfg, id)?;
    let id = endpoint.actor_id();
    let loader = dataset.scenes.clone().loader(dataset.navmesh.clone());
    let cache = Arc::new(SceneCache::new(
        cfg.actor.scene_cache_mb << 20,
        loader.clone(),
    ));
    let preloader =
        (cfg.actor.preload && cfg.actor.scene_cache).then(|| Preloader::spawn(cache.clone()));
    let mut actor = Actor {
        id,
        cfg,
        dataset,
        cache,
        loader,
        preloader,
        done: 0,
        policy: None,
        trajectories: Trajectories {
            path: p
                .run_dir
                .join(run_contract::process::TRAJECTORIES_DIR)
                .join(format!("actor-{id}.jsonl")),
            file: None,
        },
    };
    tracing::info!(actor = actor.id, pid = std::process::id(), "actor up");
    loop {
        let served = actor.serve(
            endpoint.as_mut(),
            &tcfg.hello(shm_schema::Role::Actor, actor.id),
        );
        // A remote actor that lost the learner (link cut, learner restarted) joins again, with
        // its scene cache; its queued tasks were re-issued by the learner meanwhile.
        let lost = matches!(
            served
                .as_ref()
                .err()
                .and_then(|e| e.downcast_ref::<TransportError>()),
            Some(TransportError::Disconnected(_))
        );
        if !(lost && remote) {
            served?;
            break;
        }
        tracing::warn!(actor = actor.id, "{:#}; joining again", served.unwrap_err());
        drop(endpoint);
        endpoint = match connect(&tcfg, id) {
            Ok(e) => e,
            Err(e) => {
                tracing::info!("no learner to join ({e:#}): the run is over or out of reach");
                break;
            }
        };
        actor.id = endpoint.actor_id();
        tracing::info!(actor = actor.id, "actor joined again");
    }
    let st = actor.cache.stats();
    tracing::info!(
        actor = actor.id,
        episodes = actor.done,
        hits = st.hits,
        misses = st.misses,
        preloads = st.preloads,
        "actor done"
    );
    Ok(ExitCode::SUCCESS)
}

/// A remote actor's generated dataset: generated here when missing (deterministic, so it is
/// the learner's), reused when present.
fn prepare_generated_dataset(cfg: &RunConfig) -> Result<()> {
    if let Some(gen_cfg) = cfg.dataset.generator()? {
        let report = simcore::datagen::generate(&gen_cfg, false, &|_, _| {})?;
        tracing::info!(
            dataset = %gen_cfg.out_dir.display(),
            cached = report.cached,
            "dataset ready"
        );
    }
    Ok(())
}

/// The expert that labels every pose `episode` visits in `world` (DAgger, recovery
/// demonstrations), with STOP within `stop_radius` of the goal when given.
fn teacher<'w>(
    world: &'w simcore::World,
    dataset: &'w Benchmark,
    episode: &simcore::dataset::Episode,
    max_chunk: usize,
    stop_radius: Option<f32>,
) -> Result<ExpertTeacher<'w>, String> {
    Ok(ExpertTeacher {
        paths: &world.paths,
        goal: simcore::evaluate::first_goal(episode).map_err(|e| e.to_string())?,
        motion: &dataset.motion,
        expert: &dataset.expert,
        max_chunk,
        stop_radius,
    })
}

/// Connects, retrying while the learner is not up yet; a schema mismatch or a refused join is
/// final.
fn connect(cfg: &transport::TransportConfig, id: u32) -> Result<Box<dyn ActorEndpoint>> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        match transport::connect_actor(cfg, id) {
            Ok(e) => return Ok(e),
            Err(e @ (TransportError::Schema(_) | TransportError::Refused(_))) => {
                return Err(e.into());
            }
            Err(e) if Instant::now() > deadline => {
                return Err(anyhow::Error::from(e).context("connecting to the learner"));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    }
}

impl Actor {
    fn serve(&mut self, ep: &mut dyn ActorEndpoint, hello: &shm_schema::Hello) -> Result<()> {
        let mut queue: VecDeque<TaskAssignment> = VecDeque::new();
        let mut paused = false;
        let mut last_beat = Instant::now() - Duration::from_secs(1);
        // The hello sent on connecting is lost if the learner was not listening yet; repeat it
        // until the first task shows the learner knows us.
        let (mut known, mut last_hello) = (false, Instant::now());
        loop {
            if !known && last_hello.elapsed() >= Duration::from_millis(300) {
                ep.send_hello(hello)?;
                last_hello = Instant::now();
            }
            while let Some(c) = ep.try_recv_control()? {
                match c.command() {
                    Ok(ControlCommand::Shutdown) => return Ok(()),
                    Ok(ControlCommand::Pause) => paused = true,
                    Ok(ControlCommand::Resume) => paused = false,
                    Err(e) => tracing::warn!("ignoring control message: {e}"),
                }
            }
            while let Some(t) = ep.try_recv_task()? {
                known = true;
                self.enqueue(&mut queue, t);
            }
            if last_beat.elapsed() >= Duration::from_millis(250) {
                let hb = Heartbeat {
                    actor_id: self.id,
                    pid: std::process::id(),
                    tasks_done: self.done,
                    timestamp_us: transport::now_us(),
                };
                ep.send_heartbeat(&hb)?;
                last_beat = Instant::now();
            }
            match (paused, queue.pop_front()) {
                (false, Some(task)) => {
                    let end = self.run_task(ep, &task);
                    ep.send_episode_end(&end)?;
                    self.done += 1;
                }
                (paused, front) => {
                    if let Some(t) = front {
                        queue.push_front(t);
                    }
                    let wait = if paused {
                        Duration::from_millis(50)
                    } else {
                        Duration::from_millis(100)
                    };
                    if let Some(t) = ep.recv_task(wait)? {
                        known = true;
                        self.enqueue(&mut queue, t);
                    }
                }
            }
        }
    }

    fn enqueue(&mut self, queue: &mut VecDeque<TaskAssignment>, task: TaskAssignment) {
        if self.preloader.is_some()
            && let Ok((split, idx)) = self.locate(&task)
            && let Some(pre) = &self.preloader
        {
            pre.request(&split.dataset.episodes[idx].scene_id);
        }
        queue.push_back(task);
    }

    /// The newest snapshot and its version, waiting (up to 30 s) until that version is at
    /// least `wanted`.
    fn policy_at_least(
        &mut self,
        ep: &mut dyn ActorEndpoint,
        wanted: u64,
        vocab: usize,
    ) -> Result<(u64, &policy::Policy), String> {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(snap) = ep
                .latest_policy()
                .map_err(|e| format!("policy snapshot: {e}"))?
            {
                let cfg = self.cfg.policy_for_vocab(vocab);
                let p =
                    policy::Policy::from_bytes(&cfg, &snap.bytes, &burn::prelude::Device::flex())
                        .map_err(|e| format!("policy snapshot v{}: {e}", snap.header.version))?;
                self.policy = Some((snap.header.version, p));
            }
            if self.policy.as_ref().is_some_and(|(v, _)| *v >= wanted) {
                let (v, p) = self.policy.as_ref().expect("just checked");
                return Ok((*v, p));
            }
            if Instant::now() > deadline {
                return Err(format!(
                    "no policy snapshot of version {wanted} arrived within 30 s"
                ));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn split(&mut self, code: u32) -> Result<Arc<SplitData>, String> {
        let name = split_name(code).ok_or_else(|| format!("unknown split code {code}"))?;
        self.dataset.split(name).map_err(|e| e.to_string())
    }

    fn locate(&mut self, task: &TaskAssignment) -> Result<(Arc<SplitData>, usize), String> {
        let split = self.split(task.episode.split)?;
        let id = task
            .episode
            .episode_id
            .as_str()
            .map_err(|e| e.to_string())?;
        let idx = *split.by_id.get(id).ok_or_else(|| {
            format!(
                "episode {id:?} is not in split {}",
                split_name(task.episode.split).unwrap_or("?")
            )
        })?;
        Ok((split, idx))
    }

    /// Runs one task; any failure becomes an error episode end naming the reason.
    fn run_task(&mut self, ep: &mut dyn ActorEndpoint, task: &TaskAssignment) -> EpisodeEnd {
        let mut end = EpisodeEnd {
            task_id: task.task_id,
            policy_version: task.policy_version,
            actor_id: self.id,
            ..Default::default()
        };
        match self.try_run(ep, task, &mut end) {
            Ok(()) => {}
            Err(reason) => {
                tracing::warn!(task = task.task_id, "task failed: {reason}");
                end.status = EpisodeStatus::Error as u32;
                end.error_code = 1;
                end.reason = Reason::truncated(&reason);
            }
        }
        end
    }

    fn try_run(
        &mut self,
        ep: &mut dyn ActorEndpoint,
        task: &TaskAssignment,
        end: &mut EpisodeEnd,
    ) -> Result<(), String> {
        let (split, idx) = self.locate(task)?;
        let episode = &split.dataset.episodes[idx];
        // Without the cache (the efficiency ablation) every episode builds its world anew.
        let world = if self.cfg.actor.scene_cache {
            self.cache.get(&episode.scene_id)
        } else {
            (self.loader)(&episode.scene_id).map(Arc::new)
        }
        .map_err(|e| format!("scene {}: {e}", episode.scene_id))?;
        // An episode starting or ending off simcore's navmesh still runs (habitat would snap
        // it too), but says so: the learner names it and counts it.
        if let Some(problem) = simcore::evaluate::Reachability::of(&world, episode).problem() {
            end.reason = Reason::truncated(&format!("{NAVMESH_REASON_PREFIX}{problem}"));
        }
        // Datasets without ground truth (R2R_VLNCE_v1-3, test splits): the expert's trajectory
        // on this world stands in (its actions drive demonstrations, its path is nDTW's
        // reference).
        let expert_gt;
        let gt = match split.gt.get(&episode.episode_id) {
            Some(g) => g,
            // A gt file that lacks the episode is an inconsistent dataset, not a missing file.
            None if split.gt_source == GtSource::Dataset => {
                return Err(format!(
                    "episode {} has no ground truth",
                    episode.episode_id
                ));
            }
            None => {
                expert_gt = simcore::evaluate::expert_gt(
                    &world,
                    episode,
                    &self.dataset.motion,
                    &self.dataset.expert,
                )
                .map_err(|e| e.to_string())?;
                &expert_gt
            }
        };
        let max_chunk = self.cfg.actor.max_chunk;
        // The version that actually acts: the newest snapshot at least as new as the task's
        // (RL with staleness > 0 may find a newer one than it asked for).
        let mut acting_version = task.policy_version;
        let mut driver: Box<dyn TurnPolicy + '_> =
            match task.policy_kind().map_err(|e| e.to_string())? {
                PolicyKind::Expert => {
                    let prims: Vec<Action> = gt
                        .actions
                        .iter()
                        .filter_map(|&a| Action::from_id(a as u8))
                        .collect();
                    Box::new(ExpertDriver::new(&prims, max_chunk))
                }
                PolicyKind::Random => Box::new(RandomDriver::new(task.seed, max_chunk)),
                // DAgger's mixing and labelling, with random moves in the policy's place.
                PolicyKind::NoisyExpert => Box::new(DaggerDriver::new(
                    RandomDriver::moves_only(task.seed, max_chunk),
                    teacher(&world, &self.dataset, episode, max_chunk, None)?,
                    task.expert_mix,
                    task.seed,
                )),
                kind @ (PolicyKind::LearnerSnapshot | PolicyKind::Dagger) => {
                    let vocab = split.dataset.instruction_vocab.len();
                    let (v, policy) = self.policy_at_least(ep, task.policy_version, vocab)?;
                    acting_version = v;
                    let instruction = episode.instruction.unpadded_tokens();
                    // An evaluated episode runs to STOP or its step limit: its context slides
                    // rather than filling up. A training rollout is scored by the learner as
                    // one sequence, so its context ends it when full.
                    let decoder = if task.flags & TaskAssignment::FLAG_EVAL != 0 {
                        policy.start_evaluation(&instruction)
                    } else {
                        policy.start_episode(&instruction)
                    }
                    .map_err(|e| e.to_string())?;
                    let sampling = if task.flags & TaskAssignment::FLAG_GREEDY != 0 {
                        policy::Sampling::Greedy
                    } else {
                        policy::Sampling::Temperature(task.temperature)
                    };
                    let own = PolicyDriver::new(decoder, sampling, task.seed);
                    if kind == PolicyKind::Dagger {
                        let stop_radius = self.cfg.dagger.as_ref().and_then(|d| d.stop_radius);
                        let teacher =
                            teacher(&world, &self.dataset, episode, max_chunk, stop_radius)?;
                        Box::new(DaggerDriver::new(own, teacher, task.expert_mix, task.seed))
                    } else {
                        Box::new(own)
                    }
                }
            };
        end.policy_version = acting_version;
        let cam = self.cfg.actor.camera.clone();
        let delay = self.cfg.actor.turn_delay_ms;
        let mut send_error = None;
        let mut turn_steps = Vec::new();
        let run = run_episode(
            &world,
            episode,
            gt,
            driver.as_mut(),
            &EpisodeRules {
                budget: task.step_budget,
                camera: &cam,
                motion: &self.dataset.motion,
                metrics: MetricsConfig::default(),
            },
            |turn| {
                turn_steps.push(turn.steps_before);
                let mut h = TurnRecordHeader {
                    task_id: task.task_id,
                    policy_version: acting_version,
                    turn_index: turn.index,
                    actor_id: self.id,
                    steps_before: turn.steps_before,
                    pose: WirePose {
                        x: turn.pose.position.x,
                        y: turn.pose.position.y,
                        z: turn.pose.position.z,
                        yaw: turn.pose.yaw,
                    },
                    frame_width: turn.frame.width,
                    frame_height: turn.frame.height,
                    frame_channels: if cam.depth { 4 } else { 3 },
                    ..Default::default()
                };
                h.set_tokens(TurnTokens {
                    tokens: &turn.decision.tokens,
                    logprobs: &turn.decision.log_probs,
                    forced: &turn.decision.forced,
                });
                if let Some(label) = &turn.decision.label {
                    h.set_label(label);
                }
                if turn.decision.disagreed {
                    h.flags |= TurnRecordHeader::FLAG_DISAGREED;
                }
                h.set_distance_to_goal(turn.distance_to_goal);
                if let Err(e) = ep.send_turn(&h, turn.observation) {
                    send_error.get_or_insert(e.to_string());
                }
                if delay > 0 {
                    std::thread::sleep(Duration::from_millis(delay));
                }
            },
        )?;
        if let Some(e) = send_error {
            return Err(format!("streaming turns failed: {e}"));
        }
        if task.flags & TaskAssignment::FLAG_EVAL != 0 {
            let line = serde_json::json!({
                "task_id": task.task_id,
                "episode_id": episode.episode_id,
                "steps": run.steps,
            });
            // A remote actor hands the line to the learner; a local one writes it.
            let sent = ep
                .send_trajectory(&line.to_string())
                .map_err(|e| format!("sending the trajectory: {e}"))?;
            if !sent {
                self.trajectories.append(&line)?;
            }
        }
        let m = &run.metrics;
        end.status = match run.end {
            EndReason::EarlyStopped | EndReason::ContextFull => EpisodeStatus::EarlyStopped,
            EndReason::Stopped if m.success > 0.5 => EpisodeStatus::Success,
            EndReason::Stopped => EpisodeStatus::Failed,
        } as u32;
        end.early_stopped = (run.end != EndReason::Stopped) as u32;
        if run.end == EndReason::ContextFull {
            end.reason = Reason::truncated(CONTEXT_FULL_REASON);
        }
        // Where an evaluation's context first slid is where a full context would have ended it.
        if let Some((turn, slides)) = driver.context_slides() {
            let step = turn_steps
                .get(turn as usize)
                .copied()
                .unwrap_or(run.primitive_steps);
            end.reason = Reason::truncated(&format!(
                "{CONTEXT_SLID_REASON} at step {step} (turn {turn}; {slides} slides)"
            ));
        }
        end.n_turns = run.turns;
        end.collisions = run.collisions;
        end.metrics = EpisodeMetrics {
            distance_to_goal: m.distance_to_goal as f32,
            path_length: m.path_length as f32,
            spl: m.spl as f32,
            ndtw: m.ndtw as f32,
            sdtw: m.sdtw as f32,
            steps: m.steps_taken,
            oracle_success: (m.oracle_success > 0.5) as u32,
            reserved: 0,
        };
        Ok(())
    }
}
