//! The run configuration (`configs/*.toml` other than `dataset_*`): one file that `launch`, the
//! learner and every actor read, so all processes of a run agree. Loaded with every problem
//! reported at once; the resolved file is written into the run directory.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use simcore::render::CameraConfig;

pub use crate::dataset::DatasetSection;

/// Which transport carries the rollout plane.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TransportChoice {
    /// Zero-copy shared memory (the default).
    Iceoryx2,
    /// HTTP/JSON with base64 PNG frames (the paper's baseline).
    Http,
    /// Zenoh over TCP, local actors included (remote ones join through `[remote]`).
    Zenoh,
}

/// Which policy a collection stage runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CollectPolicy {
    /// The shortest-path expert.
    Expert,
    /// Uniformly random turns.
    Random,
}

/// Process topology and bookkeeping.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunSection {
    /// Run name; the run directory is `<runs_dir>/<name>-<timestamp>` (default "quickstart").
    pub name: String,
    /// Where run directories go (default "runs").
    pub runs_dir: PathBuf,
    /// Number of actor processes (default 2).
    pub actors: u32,
    /// Transport (default iceoryx2).
    pub transport: TransportChoice,
    /// Master seed (default 0).
    pub seed: u64,
    /// Restarts allowed per actor before the run fails (default 3).
    pub max_restarts: u32,
    /// An actor silent this long is declared dead and its tasks re-issued (default 20 s); it
    /// gets work again when it is heard from again. While some actor is alive but no episode
    /// finishes for six of these, the run fails.
    pub heartbeat_timeout_s: f64,
    /// With every actor silent (stalled, paused, restarting), how long the learner waits for one
    /// to come back, counted from the last finished episode, before the run fails (default
    /// 600 s).
    pub actor_wait_s: f64,
    /// Tasks queued at each actor at once, so its preloader can look ahead (default 2). RL
    /// with `staleness` > 0 needs more (e.g. 8) for actors to keep working during updates.
    pub tasks_per_actor: u32,
    /// What the learner trains on (default `flex`, burn's CPU backend; `wgpu` needs the
    /// learner built with `--features wgpu`). Actors always infer on flex.
    pub device: policy::DeviceChoice,
    /// iceoryx2: microseconds a wait polls the queues before blocking. Cuts a round trip from
    /// ~25 µs to ~3 µs, but every wait burns up to this much CPU. Default: 50 when the machine
    /// has a core for each actor and the learner, else 0, which leaves that CPU to the actors
    /// (2 actors on 2 cores: 1.27-1.32x one actor's env steps/s with 50, 1.39-1.42x with 0).
    pub spin_wait_us: Option<u64>,
    /// The learner cuts every training batch into this many shards and back-propagates them
    /// on as many threads, one autodiff graph each, summing the gradients in order (1: the
    /// whole batch on one thread). Results depend on this number (float summation order), not
    /// on the machine's cores. Default 1.
    pub grad_shards: usize,
    /// Episode videos (GIF: the agent's view beside the map with its path so far) of the
    /// first this many episodes of every evaluation, in `<run>/videos/` (default 2; 0: none).
    pub eval_videos: usize,
}

impl RunSection {
    /// The spin window the transport uses: `spin_wait_us`, or its machine-dependent default.
    pub fn spin_wait(&self) -> std::time::Duration {
        let us = self.spin_wait_us.unwrap_or_else(|| {
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            if cores > self.actors as usize { 50 } else { 0 }
        });
        std::time::Duration::from_micros(us)
    }
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            name: "quickstart".into(),
            runs_dir: PathBuf::from("runs"),
            actors: 2,
            transport: TransportChoice::Iceoryx2,
            seed: 0,
            max_restarts: 3,
            heartbeat_timeout_s: 20.0,
            actor_wait_s: 600.0,
            tasks_per_actor: 2,
            device: policy::DeviceChoice::Flex,
            spin_wait_us: None,
            grad_shards: 1,
            eval_videos: 2,
        }
    }
}

/// How actors run episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorSection {
    /// Scene cache budget per actor in MiB (default 256).
    pub scene_cache_mb: usize,
    /// Preload the scenes of queued tasks on a background thread (default true).
    pub preload: bool,
    /// Keep loaded scenes in the cache (default true); off, every episode builds its world
    /// anew (the efficiency ablation).
    pub scene_cache: bool,
    /// The agent's camera (default 64×64, HFOV 90, 1.25 m).
    pub camera: CameraConfig,
    /// Dynamic early stopping of training rollouts: budget = min(alpha · |τ*|, cap) primitive
    /// steps (default on). Never applied to an evaluated episode, which runs to STOP or
    /// `max_episode_steps` without reading the reference path.
    pub early_stop: bool,
    /// α of the budget (default 2).
    pub early_stop_alpha: f32,
    /// Cap of the budget (default 120 primitive steps).
    pub early_stop_cap: u32,
    /// Step limit of every evaluated episode (default 500, VLN-CE's), and of training rollouts
    /// when `early_stop` is off.
    pub max_episode_steps: u32,
    /// Merged actions per turn (default 3).
    pub max_chunk: usize,
    /// Sleep this long after each turn (default 0). For demos and for tests that must catch a
    /// run in the middle (the crash test); never set in training configs.
    pub turn_delay_ms: u64,
}

impl Default for ActorSection {
    fn default() -> Self {
        Self {
            scene_cache_mb: 256,
            preload: true,
            scene_cache: true,
            camera: CameraConfig::default(),
            early_stop: true,
            early_stop_alpha: 2.0,
            early_stop_cap: 120,
            max_episode_steps: 500,
            max_chunk: 3,
            turn_delay_ms: 0,
        }
    }
}

impl ActorSection {
    /// The step budget of an evaluated episode: the step limit, whatever the episode (VLN-CE's
    /// protocol: nothing from the reference path reaches an evaluated episode).
    pub fn eval_budget(&self) -> u32 {
        self.max_episode_steps
    }

    /// The step budget of a training rollout whose expert takes `expert_len` primitive actions.
    pub fn training_budget(&self, expert_len: usize) -> u32 {
        if self.early_stop {
            ((self.early_stop_alpha * expert_len as f32).ceil() as u32)
                .clamp(1, self.early_stop_cap)
        } else {
            self.max_episode_steps
        }
    }
}

/// A stage that runs a fixed policy on episodes and records their ends (the rollout plane's
/// own end-to-end check, and baselines).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CollectSection {
    /// Policy (default expert).
    pub policy: CollectPolicy,
    /// Dataset split (default "train").
    pub split: String,
    /// How many episodes, from the start of the split (default 50).
    pub episodes: usize,
}

impl Default for CollectSection {
    fn default() -> Self {
        Self {
            policy: CollectPolicy::Expert,
            split: "train".into(),
            episodes: 50,
        }
    }
}

/// Imitation learning from the expert's turns, streamed by the actors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IlSection {
    /// Optimiser steps (default 2000).
    pub steps: u64,
    /// Episodes per batch (default 8).
    pub batch_episodes: usize,
    /// Peak learning rate (default 5e-4; the policy is small and trained from scratch).
    pub lr: f64,
    /// Linear warm-up steps before the cosine decay (default 100).
    pub warmup_steps: u64,
    /// The cosine decays to this fraction of the peak (default 0.1).
    pub min_lr_ratio: f64,
    /// AdamW weight decay (default 0.01).
    pub weight_decay: f32,
    /// Global gradient-norm clip (default 1.0).
    pub max_grad_norm: f32,
    /// Training episodes to imitate, from the start of the train split (default 0: all).
    pub train_episodes: usize,
    /// Validate every this many steps (default 500; the last step always validates).
    pub val_every: u64,
    /// Validation split (default val_unseen).
    pub val_split: String,
    /// Validation episodes, from the start of the split (default 100).
    pub val_episodes: usize,
    /// Also run the uniform-random policy on the validation episodes first (default true).
    pub random_baseline: bool,
    /// Recovery demonstrations (DART, Laskey et al. 2017): after the expert's own pass, this
    /// many more passes over the same training episodes in which each turn is, with probability
    /// `recovery_noise`, a random chunk of moves (never STOP) instead of the expert's, and
    /// every turn is labelled with the expert's chunk from where the agent then stands. The
    /// expert's clean demonstrations show no way back from a wall or a wrong turn; these do.
    /// Default 0: none.
    pub recovery_passes: u32,
    /// The probability that a recovery pass's turn is random (default 0.3).
    pub recovery_noise: f32,
}

impl Default for IlSection {
    fn default() -> Self {
        Self {
            steps: 2000,
            batch_episodes: 8,
            lr: 5e-4,
            warmup_steps: 100,
            min_lr_ratio: 0.1,
            weight_decay: 0.01,
            max_grad_norm: 1.0,
            train_episodes: 0,
            val_every: 500,
            val_split: "val_unseen".into(),
            val_episodes: 100,
            random_baseline: true,
            recovery_passes: 0,
            recovery_noise: 0.3,
        }
    }
}

impl IlSection {
    /// Learning rate at `step`: linear warm-up, then cosine to `min_lr_ratio · lr`.
    pub fn lr_at(&self, step: u64) -> f64 {
        warmup_cosine(
            self.lr,
            self.warmup_steps,
            self.min_lr_ratio,
            self.steps,
            step,
        )
    }
}

/// `lr` at `step` of `total`: a linear warm-up over `warmup` steps, then a cosine to
/// `min_ratio · lr` at the last step.
pub fn warmup_cosine(lr: f64, warmup: u64, min_ratio: f64, total: u64, step: u64) -> f64 {
    if step < warmup {
        return lr * (step + 1) as f64 / warmup as f64;
    }
    let span = (total.saturating_sub(warmup)).max(1) as f64;
    let t = ((step - warmup) as f64 / span).min(1.0);
    let min = lr * min_ratio;
    min + (lr - min) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
}

/// Greedy evaluation through the actors, with the VLN-CE metrics, on a split of its own. In a
/// run that trains, it scores the run's results after the last stage (the IL policy or RL's
/// start, the final RL policy, its weight EMA and the selected one); alone, it scores saved
/// checkpoints (e.g. one made by `learner checkpoint average`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalSection {
    /// Checkpoint directories, evaluated in this order (relative to the working directory, like
    /// `rl.init_checkpoint`): required in a run without `[il]` / `[rl]`, empty in one with.
    pub checkpoints: Vec<PathBuf>,
    /// Split (default val_unseen).
    pub split: String,
    /// Episodes from the start of the split (default 0: all of them).
    pub episodes: usize,
}

impl Default for EvalSection {
    fn default() -> Self {
        Self {
            checkpoints: Vec::new(),
            split: "val_unseen".into(),
            episodes: 0,
        }
    }
}

/// The whole run configuration.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Topology.
    pub run: RunSection,
    /// Dataset.
    pub dataset: DatasetSection,
    /// Actors.
    pub actor: ActorSection,
    /// A fixed-policy collection stage, if any.
    pub collect: Option<CollectSection>,
    /// The policy (its `vocab_size` is replaced by the dataset's vocabulary size).
    pub policy: policy::PolicyConfig,
    /// Imitation learning, if any.
    pub il: Option<IlSection>,
    /// GRPO post-training from the IL policy, if any (needs `[il]`).
    pub rl: Option<crate::rl::RlSection>,
    /// DAgger post-training from the IL policy instead of RL, if any.
    pub dagger: Option<crate::dagger::DaggerSection>,
    /// Greedy evaluation of saved checkpoints, if any (a run of its own: no other stage).
    pub eval: Option<EvalSection>,
    /// Actors on other machines joining over Zenoh, if any.
    pub remote: Option<crate::remote::RemoteSection>,
}

/// Most optimiser steps of a stage (IL, DAgger's rounds together), so that every schedule
/// position is exact in `f64`.
pub(crate) const MAX_STEPS: u64 = 100_000_000;
/// Most episodes in one imitation batch: their frames and activations are held at once.
const MAX_BATCH_EPISODES: usize = 1024;
/// Most gradient shards (threads) a learner step may use.
const MAX_GRAD_SHARDS: usize = 64;
/// Longest heartbeat timeout (a day): longer ones are not a liveness check.
const MAX_TIMEOUT_S: f64 = 86_400.0;
/// Largest scene cache (1 TiB), so its byte budget cannot overflow.
const MAX_SCENE_CACHE_MB: usize = 1 << 20;

impl RunConfig {
    /// Reads, parses and validates `path`; the error lists every problem and names the file.
    pub fn load(path: &Path) -> crate::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| crate::Error::InvalidConfig(format!("{}: {e}", path.display())))?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// A digest of what an actor must share with the learner to run its tasks alike: the
    /// `[actor]` and `[policy]` sections and the seed. A remote actor started with another
    /// config is refused when it joins.
    pub fn actor_digest(&self) -> u64 {
        #[derive(Serialize)]
        struct Shared<'a> {
            seed: u64,
            actor: &'a ActorSection,
            policy: &'a policy::PolicyConfig,
        }
        let shared = Shared {
            seed: self.run.seed,
            actor: &self.actor,
            policy: &self.policy,
        };
        let text = toml::to_string(&shared).expect("run configs serialise");
        xxhash_rust::xxh3::xxh3_64(text.as_bytes())
    }

    /// Parses and validates TOML text from `origin`.
    pub fn from_toml(text: &str, origin: &str) -> crate::Result<Self> {
        let mut cfg: Self = toml::from_str(text)
            .map_err(|e| crate::Error::InvalidConfig(format!("{origin}: {e}")))?;
        // The camera renders what the policy observes.
        cfg.actor.camera.depth |= cfg.policy.depth;
        cfg.validate().map_err(|p| {
            crate::Error::InvalidConfig(format!("{origin}:\n  - {}", p.join("\n  - ")))
        })?;
        Ok(cfg)
    }

    /// Lists every problem, each naming its field.
    pub fn validate(&self) -> Result<(), Vec<String>> {
        let mut p = Vec::new();
        self.run_problems(&mut p);
        self.dataset.problems(&mut p);
        self.actor_problems(&mut p);
        self.stage_problems(&mut p);
        self.policy_problems(&mut p);
        if let Some(r) = &self.remote {
            r.problems(&mut p);
        }
        if p.is_empty() { Ok(()) } else { Err(p) }
    }

    /// `[run]`: name, topology, device, timing.
    fn run_problems(&self, p: &mut Vec<String>) {
        let r = &self.run;
        if r.name.is_empty()
            || !r
                .name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        {
            p.push(format!(
                "run.name {:?} must be non-empty [A-Za-z0-9_-]",
                r.name
            ));
        }
        if !(1..=64).contains(&r.actors) {
            p.push(format!("run.actors {} is outside 1..=64", r.actors));
        }
        // A duration the scheduler can hold: positive, finite and at most a day.
        for (key, v) in [
            ("heartbeat_timeout_s", r.heartbeat_timeout_s),
            ("actor_wait_s", r.actor_wait_s),
        ] {
            if !(v > 0.0 && v <= MAX_TIMEOUT_S) {
                p.push(format!(
                    "run.{key} {v} must be in (0, {MAX_TIMEOUT_S}] seconds"
                ));
            }
        }
        if !r.device.available() {
            p.push(format!(
                "run.device {:?}: this build has no such backend (build the learner with --features wgpu)",
                r.device
            ));
        }
        if let Some(us) = r.spin_wait_us.filter(|&us| us > 10_000) {
            p.push(format!(
                "run.spin_wait_us {us} is over 10000 (10 ms of busy polling per wait)"
            ));
        }
        if r.grad_shards == 0 || r.grad_shards > MAX_GRAD_SHARDS {
            p.push(format!(
                "run.grad_shards {} must be between 1 and {MAX_GRAD_SHARDS}",
                r.grad_shards
            ));
        }
        if r.tasks_per_actor == 0 {
            p.push("run.tasks_per_actor must be at least 1".into());
        }
    }

    /// `[actor]`: camera, budgets, chunking, cache.
    fn actor_problems(&self, p: &mut Vec<String>) {
        let a = &self.actor;
        if let Err(e) = a.camera.validate() {
            p.extend(e.into_iter().map(|m| format!("actor.camera.{m}")));
        }
        if !(a.early_stop_alpha > 0.0 && a.early_stop_alpha.is_finite()) {
            p.push(format!(
                "actor.early_stop_alpha {} must be positive and finite",
                a.early_stop_alpha
            ));
        }
        if a.early_stop_cap == 0 || a.max_episode_steps == 0 {
            p.push("actor.early_stop_cap and actor.max_episode_steps must be at least 1".into());
        }
        if !(1..=learner_max_chunk()).contains(&a.max_chunk) {
            p.push(format!(
                "actor.max_chunk {} is outside 1..={}",
                a.max_chunk,
                learner_max_chunk()
            ));
        }
        if a.scene_cache_mb == 0 || a.scene_cache_mb > MAX_SCENE_CACHE_MB {
            p.push(format!(
                "actor.scene_cache_mb {} must be between 1 and {MAX_SCENE_CACHE_MB} (1 TiB)",
                a.scene_cache_mb
            ));
        }
    }

    /// The stages: `[collect]`, `[il]`, `[rl]`, `[eval]` and how they combine.
    fn stage_problems(&self, p: &mut Vec<String>) {
        let splits = crate::splits::split_names();
        if let Some(c) = &self.collect {
            if !splits.contains(&c.split.as_str()) {
                p.push(format!(
                    "collect.split {:?} is not one of {splits:?}",
                    c.split
                ));
            }
            if c.episodes == 0 {
                p.push("collect.episodes must be at least 1".into());
            }
        }
        if let Some(il) = &self.il {
            if il.steps == 0 || il.batch_episodes == 0 || il.val_every == 0 || il.val_episodes == 0
            {
                p.push("il.steps, il.batch_episodes, il.val_every and il.val_episodes must be at least 1".into());
            }
            if il.steps > MAX_STEPS {
                p.push(format!("il.steps {} is more than {MAX_STEPS}", il.steps));
            }
            if il.warmup_steps > MAX_STEPS {
                p.push(format!(
                    "il.warmup_steps {} is more than {MAX_STEPS}",
                    il.warmup_steps
                ));
            }
            if il.batch_episodes > MAX_BATCH_EPISODES {
                p.push(format!(
                    "il.batch_episodes {} is more than {MAX_BATCH_EPISODES}",
                    il.batch_episodes
                ));
            }
            if !(il.lr > 0.0 && il.lr < 1.0) {
                p.push(format!("il.lr {} is outside (0, 1)", il.lr));
            }
            if !(0.0..=1.0).contains(&il.min_lr_ratio) {
                p.push(format!(
                    "il.min_lr_ratio {} is outside [0, 1]",
                    il.min_lr_ratio
                ));
            }
            if !(il.max_grad_norm > 0.0 && il.max_grad_norm.is_finite()) {
                p.push(format!(
                    "il.max_grad_norm {} must be positive and finite",
                    il.max_grad_norm
                ));
            }
            if !(il.recovery_noise > 0.0 && il.recovery_noise <= 1.0) {
                p.push(format!(
                    "il.recovery_noise {} is outside (0, 1]",
                    il.recovery_noise
                ));
            }
            if il.recovery_passes > 16 {
                p.push(format!(
                    "il.recovery_passes {} is more than 16 passes over the training episodes",
                    il.recovery_passes
                ));
            }
            if !(il.weight_decay >= 0.0 && il.weight_decay.is_finite()) {
                p.push(format!(
                    "il.weight_decay {} must be non-negative and finite",
                    il.weight_decay
                ));
            }
            if !splits.contains(&il.val_split.as_str()) {
                p.push(format!(
                    "il.val_split {:?} is not one of {splits:?}",
                    il.val_split
                ));
            }
        }
        if let Some(rl) = &self.rl {
            p.extend(rl.problems());
            if self.il.is_none() && rl.init_checkpoint.is_none() {
                p.push(
                    "rl needs an [il] section or rl.init_checkpoint: RL starts from an imitation-learned policy"
                        .into(),
                );
            }
            if !splits.contains(&rl.val_split.as_str()) {
                p.push(format!(
                    "rl.val_split {:?} is not one of {splits:?}",
                    rl.val_split
                ));
            }
        }
        if let Some(d) = &self.dagger {
            p.extend(d.problems());
            if self.rl.is_some() {
                p.push(
                    "[dagger] and [rl] are alternative post-training stages: a run has one of them"
                        .into(),
                );
            }
            if self.il.is_none() && d.init_checkpoint.is_none() {
                p.push(
                    "dagger needs an [il] section or dagger.init_checkpoint: DAgger starts from an imitation-learned policy"
                        .into(),
                );
            }
            if !splits.contains(&d.val_split.as_str()) {
                p.push(format!(
                    "dagger.val_split {:?} is not one of {splits:?}",
                    d.val_split
                ));
            }
        }
        if let Some(e) = &self.eval {
            let trains = self.il.is_some() || self.rl.is_some() || self.dagger.is_some();
            if !splits.contains(&e.split.as_str()) {
                p.push(format!("eval.split {:?} is not one of {splits:?}", e.split));
            }
            if trains && !e.checkpoints.is_empty() {
                p.push(
                    "eval.checkpoints must be empty in a run with [il] or [rl]: [eval] then scores the run's own policies"
                        .into(),
                );
            }
            if !trains && e.checkpoints.is_empty() {
                p.push(
                    "eval.checkpoints must name at least one checkpoint directory (a run without [il] or [rl] has nothing else to score)"
                        .into(),
                );
            }
            if !trains && self.collect.is_some() {
                p.push("an [eval] of checkpoints runs alone: no [collect] section".into());
            }
        }
    }

    /// `[policy]` and its agreement with `[actor]`.
    fn policy_problems(&self, p: &mut Vec<String>) {
        if let Err(e) = self.policy.validate() {
            p.push(format!("policy: {e}"));
        }
        if self.actor.camera.depth != self.policy.depth {
            p.push(format!(
                "actor.camera.depth {} differs from policy.depth {}: the policy observes what the camera renders (set policy.depth)",
                self.actor.camera.depth, self.policy.depth
            ));
        }
        if self.policy.max_chunk != self.actor.max_chunk {
            p.push(format!(
                "policy.max_chunk {} differs from actor.max_chunk {}",
                self.policy.max_chunk, self.actor.max_chunk
            ));
        }
        if self.policy.image_size as u32 != self.actor.camera.width
            || self.actor.camera.width != self.actor.camera.height
        {
            p.push(format!(
                "policy.image_size {} must equal the square camera's width and height ({}x{})",
                self.policy.image_size, self.actor.camera.width, self.actor.camera.height
            ));
        }
    }

    /// The policy configuration for a dataset whose vocabulary has `vocab_len` words (the
    /// learner and every actor derive it the same way).
    pub fn policy_for_vocab(&self, vocab_len: usize) -> policy::PolicyConfig {
        policy::PolicyConfig {
            vocab_size: vocab_len.max(2),
            ..self.policy.clone()
        }
    }

    /// The resolved config as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("run configs serialise")
    }
}

/// Most merged actions a turn may hold (the action-token budget of a turn record).
fn learner_max_chunk() -> usize {
    shm_schema::MAX_TURN_TOKENS - 1
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn every_problem_is_listed_with_its_field() {
        let text = "[run]\nactors = 0\nname = \"bad name\"\ngrad_shards = 0\n[actor]\nmax_chunk = 9\n[actor.camera]\nwidth = 0\n[collect]\nsplit = \"nope\"\nepisodes = 0\n";
        let e = RunConfig::from_toml(text, "x.toml")
            .unwrap_err()
            .to_string();
        for needle in [
            "x.toml",
            "run.actors",
            "run.name",
            "run.grad_shards 0 must be between 1 and 64",
            "actor.max_chunk",
            "actor.camera.width",
            "collect.split",
            "collect.episodes",
        ] {
            assert!(e.contains(needle), "{needle} missing in {e}");
        }
        let e = RunConfig::from_toml("[run]\nactorz = 2\n", "y.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("actorz") && e.contains("y.toml"), "{e}");
    }

    #[test]
    fn non_finite_and_unrepresentable_numbers_are_refused() {
        // TOML spells them `nan` and `inf`; each would run silently wrong or panic later.
        let text = "[run]\nheartbeat_timeout_s = inf\nactor_wait_s = nan\n[actor]\nearly_stop_alpha = inf\nscene_cache_mb = 17592186044416\n[il]\nweight_decay = nan\nmax_grad_norm = inf\n[rl]\ntemperature = inf\n[dagger]\nlr = nan\n";
        let e = RunConfig::from_toml(text, "n.toml")
            .unwrap_err()
            .to_string();
        for needle in [
            "run.heartbeat_timeout_s inf",
            "run.actor_wait_s NaN",
            "actor.early_stop_alpha inf",
            "actor.scene_cache_mb 17592186044416",
            "il.weight_decay NaN",
            "il.max_grad_norm inf",
            "rl.temperature inf",
            "dagger.lr NaN",
            "[dagger] and [rl]",
        ] {
            assert!(e.contains(needle), "{needle} missing in {e}");
        }
        let e = RunConfig::from_toml("[run]\nheartbeat_timeout_s = 1e19\n", "h.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("must be in (0, 86400]"), "{e}");
        // Counts and sizes have an upper bound: a careless setting is refused at load, before
        // the learner grows to the machine's memory.
        let e = RunConfig::from_toml(
            "[il]\nwarmup_steps = 99999999999\n[rl]\n[rl.grpo]\nprompts_per_iteration = 100000000\nclip_high = 1e30\n",
            "big.toml",
        )
        .unwrap_err()
        .to_string();
        for needle in [
            "il.warmup_steps 99999999999 is more than 100000000",
            "trajectories per batch: at most 4096",
            "clip_high must be in (0, 10]",
        ] {
            assert!(e.contains(needle), "{needle} missing in {e}");
        }
    }

    #[test]
    fn training_budgets_follow_alpha_and_cap_and_evaluation_has_the_step_limit() {
        let a = ActorSection::default();
        assert_eq!(a.training_budget(45), 90);
        assert_eq!(a.training_budget(70), 120);
        assert_eq!(a.eval_budget(), 500);
        let off = ActorSection {
            early_stop: false,
            max_episode_steps: 400,
            ..ActorSection::default()
        };
        assert_eq!(off.training_budget(45), 400);
        assert_eq!(off.eval_budget(), 400);
    }

    #[test]
    fn the_spin_window_is_given_or_fits_the_cores() {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let mut r = RunSection {
            actors: cores as u32,
            ..RunSection::default()
        };
        assert_eq!(
            r.spin_wait(),
            Duration::ZERO,
            "no core left for the learner"
        );
        r.actors = cores as u32 - 1;
        assert_eq!(r.spin_wait(), Duration::from_micros(50));
        r.spin_wait_us = Some(7);
        assert_eq!(r.spin_wait(), Duration::from_micros(7));
        let e = RunConfig::from_toml("[run]\nspin_wait_us = 20000\n", "s.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("run.spin_wait_us 20000"), "{e}");
    }

    #[test]
    fn an_eval_run_names_its_checkpoints_and_runs_alone() {
        let text = "[eval]\nsplit = \"nope\"\ncheckpoints = [\"a\"]\n[il]\n[rl]\nema_decay = 1.0\n";
        let e = RunConfig::from_toml(text, "e.toml")
            .unwrap_err()
            .to_string();
        for needle in [
            "eval.checkpoints must be empty",
            "eval.split \"nope\"",
            "rl.ema_decay 1",
        ] {
            assert!(e.contains(needle), "{needle} missing in {e}");
        }
        let e = RunConfig::from_toml("[eval]\n[collect]\n", "c.toml")
            .unwrap_err()
            .to_string();
        for needle in ["eval.checkpoints must name", "runs alone"] {
            assert!(e.contains(needle), "{needle} missing in {e}");
        }
        RunConfig::from_toml("[eval]\nsplit = \"test\"\n[il]\n", "t.toml").unwrap();
        let ok = RunConfig::from_toml("[eval]\ncheckpoints = [\"a/b\"]\n", "ok.toml").unwrap();
        let eval = ok.eval.unwrap();
        assert_eq!((eval.split.as_str(), eval.episodes), ("val_unseen", 0));
    }

    #[test]
    fn resolved_config_round_trips() {
        let cfg = RunConfig {
            collect: Some(CollectSection::default()),
            ..Default::default()
        };
        assert_eq!(
            RunConfig::from_toml(&cfg.to_toml(), "resolved").unwrap(),
            cfg
        );
    }
}
