//! Studies: one file lists arms (each an overlay of a base run config) and seeds; `learner
//! study` runs every (arm, seed) through `launch`, skipping finished runs and resuming
//! interrupted ones, then tabulates them (`study/table.rs`) and draws them (`study/chart.rs`).
//!
//! With `shared_il`, every post-training arm of a seed starts from one IL run of that seed
//! (`<out>/il/seed_<s>`, the base config without post-training) through
//! `rl.init_checkpoint` / `dagger.init_checkpoint`: the arms then differ only by what they
//! change, and IL is trained once per seed instead of once per arm. An arm without a
//! post-training stage is that IL run itself.
//!
//! The numbers in a study's table are recomputed from each run's own episode records (the
//! `val_*.jsonl` files its summaries name), never copied from the summaries.

mod chart;
mod table;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use chart::draw;
pub use table::{
    ArmResult, Cell, PairedDiff, SplitResult, StudyResult, markdown, relative_change, tabulate,
};

use crate::error::{Error, Result};
pub use crate::overrides::{Override, remove_key};

/// A study file (TOML).
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StudyFile {
    /// Name: the default output directory is `runs/studies/<name>` ([A-Za-z0-9_-]).
    pub name: String,
    /// What the study asks, printed above its table.
    #[serde(default)]
    pub description: String,
    /// The base run config every arm overlays (relative to the working directory).
    pub base: PathBuf,
    /// Seeds (`run.seed`); every arm runs with each.
    pub seeds: Vec<u64>,
    /// The arm the others are compared with, paired episode by episode.
    pub reference: String,
    /// Post-training arms start from one IL run per seed (module docs).
    #[serde(default)]
    pub shared_il: bool,
    /// The arms, in table order.
    pub arms: Vec<Arm>,
}

/// One arm: what it changes in the base config.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Arm {
    /// Directory name and key ([A-Za-z0-9_-]; `il` is the shared IL runs' own).
    pub name: String,
    /// The table's label (default: the name).
    #[serde(default)]
    pub label: String,
    /// Merged over the base config: tables key by key, any other value replaced.
    #[serde(default)]
    pub overlay: toml::Table,
    /// Top-level sections (`rl`, `dagger`, `eval`, …) or dotted keys (`rl.grpo.kl_coef`)
    /// removed from the base before the overlay.
    #[serde(default)]
    pub remove: Vec<String>,
    /// The paper's figures for this arm (SR in %, before and after post-training), printed
    /// beside ours.
    #[serde(default)]
    pub paper: Option<PaperFigures>,
}

/// The paper's SR (%) of an arm, on R2R-CE val_unseen.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PaperFigures {
    /// Before post-training (IL), when the paper gives it.
    #[serde(default)]
    pub before: Option<f64>,
    /// After.
    pub after: f64,
}

/// Sections a shared-IL arm must leave alone: the IL run it starts from was made with the
/// base's (`[actor]` and `[run]` may change: they act on the arm's own post-training).
const IL_SECTIONS: [&str; 3] = ["dataset", "policy", "il"];

/// The directory name of the shared IL runs.
pub const SHARED_IL: &str = "il";

impl StudyFile {
    /// Reads and checks `path`; every problem is listed, naming the file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|error| Error::Io {
            path: path.to_path_buf(),
            error,
        })?;
        let bad = |what: String| Error::InvalidConfig(format!("{}: {what}", path.display()));
        let mut study: Self = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
        for arm in &mut study.arms {
            if arm.label.is_empty() {
                arm.label = arm.name.clone();
            }
        }
        let problems = study.problems();
        if !problems.is_empty() {
            return Err(bad(format!("\n  - {}", problems.join("\n  - "))));
        }
        Ok(study)
    }

    /// Every problem of the file.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        let name_ok = |n: &str| {
            !n.is_empty()
                && n.bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        };
        if !name_ok(&self.name) {
            p.push(format!(
                "name {:?} must be non-empty [A-Za-z0-9_-]",
                self.name
            ));
        }
        if self.seeds.is_empty() {
            p.push("seeds: at least one".into());
        }
        if self.seeds.iter().collect::<BTreeSet<_>>().len() != self.seeds.len() {
            p.push(format!("seeds {:?} repeat a seed", self.seeds));
        }
        if self.arms.is_empty() {
            p.push("arms: at least one".into());
        }
        let mut names = BTreeSet::new();
        for arm in &self.arms {
            if !name_ok(&arm.name) {
                p.push(format!(
                    "arm name {:?} must be non-empty [A-Za-z0-9_-]",
                    arm.name
                ));
            }
            if !names.insert(arm.name.as_str()) {
                p.push(format!("arm {:?} is listed twice", arm.name));
            }
            if self.shared_il {
                let touched: Vec<&str> = IL_SECTIONS
                    .into_iter()
                    .filter(|s| {
                        arm.overlay.contains_key(*s)
                            || arm.remove.iter().any(|r| r.split('.').next() == Some(*s))
                    })
                    .collect();
                if !touched.is_empty() {
                    p.push(format!(
                        "arm {:?} changes {touched:?}: with shared_il every arm starts from the same IL run, so it may not change what IL depends on",
                        arm.name
                    ));
                }
            }
        }
        if !names.contains(self.reference.as_str()) {
            p.push(format!("reference {:?} is not an arm", self.reference));
        }
        p
    }
}

/// Merges `overlay` into `base`: tables key by key (recursively), any other value replaced.
pub fn merge(base: &mut toml::Table, overlay: &toml::Table) {
    for (k, v) in overlay {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

/// One run of the study.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedRun {
    /// The arm (or [`SHARED_IL`]).
    pub arm: String,
    /// Its seed.
    pub seed: u64,
    /// Its run directory.
    pub dir: PathBuf,
    /// Its resolved config (TOML).
    pub config: String,
    /// The shared IL run it starts from, if any (its directory).
    pub from_il: Option<PathBuf>,
}

/// What a run directory holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunStatus {
    /// Nothing yet.
    Fresh,
    /// Started (its config is there) but not finished: `launch --resume` continues it.
    Interrupted,
    /// Finished with this config.
    Done,
}

/// The file a finished study run gets, holding the digest of the config it ran.
pub const DONE_FILE: &str = "study_run.json";

/// A finished run's marker.
#[derive(Debug, Serialize, Deserialize)]
pub struct DoneMarker {
    /// The arm.
    pub arm: String,
    /// The seed.
    pub seed: u64,
    /// SHA-256 of the resolved config it ran.
    pub config_sha256: String,
    /// Wall time of the run (the last attempt), seconds.
    pub seconds: f64,
}

/// SHA-256 (hex) of a config text.
pub fn config_digest(config: &str) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(config.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

impl PlannedRun {
    /// Where the run stands. A finished run whose config changed since is an error: its
    /// results would silently describe another setting.
    pub fn status(&self) -> Result<RunStatus> {
        let marker = self.dir.join(DONE_FILE);
        if marker.is_file() {
            let text = std::fs::read_to_string(&marker).map_err(|error| Error::Io {
                path: marker.clone(),
                error,
            })?;
            let m: DoneMarker = serde_json::from_str(&text)
                .map_err(|e| Error::InvalidConfig(format!("{}: {e}", marker.display())))?;
            if m.config_sha256 != config_digest(&self.config) {
                return Err(Error::InvalidConfig(format!(
                    "{}: this run finished with another config than the study now gives arm {:?} seed {}; remove the directory to run it again, or name the changed arm anew",
                    self.dir.display(),
                    self.arm,
                    self.seed
                )));
            }
            return Ok(RunStatus::Done);
        }
        Ok(if self.dir.join("config.toml").is_file() {
            RunStatus::Interrupted
        } else {
            RunStatus::Fresh
        })
    }
}

/// A study's runs and where each (arm, seed) result lives.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The runs in the order they must run (each seed's shared IL run before the arms that
    /// start from it).
    pub runs: Vec<PlannedRun>,
    /// The run directory of every (arm, seed); an IL-only arm of a shared-IL study is the
    /// shared IL run.
    pub dirs: std::collections::BTreeMap<(String, u64), PathBuf>,
}

/// The plan of `study` under `out`; `base` is the base config's text, `overrides` the
/// command line's `--set`s (each must apply to some run). Every resolved config is checked as a
/// run config here, before anything runs.
pub fn plan(study: &StudyFile, base: &str, out: &Path, overrides: &[Override]) -> Result<Plan> {
    let base: toml::Table = toml::from_str(base)
        .map_err(|e| Error::InvalidConfig(format!("{}: {e}", study.base.display())))?;
    let mut used = vec![false; overrides.len()];
    let mut apply = |cfg: &mut toml::Table| {
        for (o, used) in overrides.iter().zip(&mut used) {
            *used |= o.apply(cfg);
        }
    };
    let mut runs = Vec::new();
    let mut dirs = std::collections::BTreeMap::new();
    for &seed in &study.seeds {
        // The shared IL run and its last IL checkpoint (IL always checkpoints its last step).
        let mut shared = None;
        if study.shared_il {
            let mut cfg = base.clone();
            for stage in ["rl", "dagger"] {
                cfg.remove(stage);
            }
            apply(&mut cfg);
            let dir = out.join(SHARED_IL).join(format!("seed_{seed}"));
            let (run, parsed) = resolved(study, SHARED_IL, seed, cfg, dir.clone(), None)?;
            let steps = parsed.il.as_ref().map(|il| il.steps).ok_or_else(|| {
                Error::InvalidConfig(format!(
                    "{}: shared_il needs an [il] section in the base config",
                    study.base.display()
                ))
            })?;
            shared = Some((dir.clone(), crate::Checkpoint::step_dir(&dir, steps)));
            runs.push(run);
        }
        for arm in &study.arms {
            let mut cfg = base.clone();
            for key in &arm.remove {
                remove_key(&mut cfg, key);
            }
            merge(&mut cfg, &arm.overlay);
            apply(&mut cfg);
            let post = cfg.contains_key("rl") || cfg.contains_key("dagger");
            let key = (arm.name.clone(), seed);
            let start = match &shared {
                // Without post-training the arm is the shared IL run itself.
                Some((dir, _)) if !post => {
                    dirs.insert(key, dir.clone());
                    continue;
                }
                Some(s) => {
                    cfg.remove("il");
                    Some(s.clone())
                }
                None => None,
            };
            if shared.is_some() && arm.name == SHARED_IL {
                return Err(Error::InvalidConfig(format!(
                    "arm {SHARED_IL:?} post-trains, but with shared_il that name is the shared IL runs' own directory"
                )));
            }
            let dir = out.join(&arm.name).join(format!("seed_{seed}"));
            dirs.insert(key, dir.clone());
            runs.push(resolved(study, &arm.name, seed, cfg, dir, start)?.0);
        }
    }
    let unused: Vec<&str> = (overrides.iter().zip(&used))
        .filter(|(_, u)| !**u)
        .map(|(o, _)| o.key.as_str())
        .collect();
    if !unused.is_empty() {
        return Err(Error::InvalidConfig(format!(
            "--set {unused:?}: no run of the study has that key's table"
        )));
    }
    Ok(Plan { runs, dirs })
}

/// `cfg` with the seed, a run name and (for a shared-IL arm) its start checkpoint, checked as a
/// run config. `start` is the shared IL run's directory and final checkpoint.
fn resolved(
    study: &StudyFile,
    arm: &str,
    seed: u64,
    mut cfg: toml::Table,
    dir: PathBuf,
    start: Option<(PathBuf, PathBuf)>,
) -> Result<(PlannedRun, run_contract::RunConfig)> {
    let run = cfg
        .entry("run")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let toml::Value::Table(run) = run else {
        return Err(Error::InvalidConfig(format!(
            "{}: [run] is not a table",
            study.base.display()
        )));
    };
    run.insert("seed".into(), toml::Value::Integer(seed as i64));
    run.insert(
        "name".into(),
        toml::Value::String(format!("{}-{arm}-s{seed}", study.name)),
    );
    if let Some((_, ckpt)) = &start {
        for stage in ["rl", "dagger"] {
            if let Some(toml::Value::Table(t)) = cfg.get_mut(stage) {
                t.insert(
                    "init_checkpoint".into(),
                    toml::Value::String(ckpt.display().to_string()),
                );
            }
        }
    }
    let config = toml::to_string(&cfg).map_err(|e| Error::InvalidConfig(e.to_string()))?;
    let parsed =
        run_contract::RunConfig::from_toml(&config, &format!("study {} arm {arm}", study.name))
            .map_err(|e| Error::InvalidConfig(e.to_string()))?;
    let run = PlannedRun {
        arm: arm.to_string(),
        seed,
        dir,
        config,
        from_il: start.map(|(d, _)| d),
    };
    Ok((run, parsed))
}

#[cfg(test)]
mod tests;
