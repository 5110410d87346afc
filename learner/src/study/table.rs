//! A study's results, recomputed from each run's episode records: per arm and split the mean ±
//! standard error across seeds of NE, OSR, SR, SPL and nDTW before and after post-training,
//! the SR gain, and the paired difference against the reference arm; plus the post-training
//! stage's cost (rollout and update seconds per RL iteration, early-stopped share, environment
//! steps), with the seconds also relative to the reference arm's of the same seed.
//! [`markdown`] writes it as tables.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::{Plan, StudyFile};
use crate::compare::{Episodes, compare, read_episodes};
use crate::error::{Error, Result};

/// A figure across seeds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Cell {
    /// Mean over the seeds.
    pub mean: f64,
    /// Standard error of that mean (sample standard deviation / √n; NaN for one seed).
    pub se: f64,
    /// Seeds.
    pub n: usize,
}

impl Cell {
    /// The mean and standard error of `values`.
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        let mean = values.iter().sum::<f64>() / n.max(1) as f64;
        let se = if n > 1 {
            let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
            (var / n as f64).sqrt()
        } else {
            f64::NAN
        };
        Self { mean, se, n }
    }
}

/// An arm's final policy against the reference arm's, episode by episode.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PairedDiff {
    /// SR points (arm − reference): mean over seeds ± standard error across seeds.
    pub sr: Cell,
    /// 95% paired-bootstrap interval of the SR difference over all seeds' (seed, episode)
    /// pairs (episode noise; the seed spread is the cell's standard error).
    pub ci95: (f64, f64),
}

/// One split of an arm.
#[derive(Clone, Debug, Serialize)]
pub struct SplitResult {
    /// The split.
    pub split: String,
    /// NE, OSR, SR, SPL, nDTW (in that order; rates as fractions) before post-training.
    pub before: [Cell; 5],
    /// The same after (equal to `before` for an arm without post-training).
    pub after: [Cell; 5],
    /// SR gain in points, per seed then across seeds.
    pub gain: Cell,
    /// Against the reference arm (none for the reference itself).
    pub vs_reference: Option<PairedDiff>,
    /// Episodes per evaluation.
    pub episodes: usize,
}

/// One arm.
#[derive(Clone, Debug, Serialize)]
pub struct ArmResult {
    /// Arm name.
    pub arm: String,
    /// Table label.
    pub label: String,
    /// Whether the arm post-trains (RL or DAgger).
    pub post: bool,
    /// The paper's SR (%), before and after.
    pub paper: Option<super::PaperFigures>,
    /// The validation split, then the test split when the runs evaluated one.
    pub splits: Vec<SplitResult>,
    /// Seconds of rollout per RL iteration (mean over iterations, then across seeds).
    pub rl_rollout_s: Option<Cell>,
    /// Seconds of update per RL iteration.
    pub rl_update_s: Option<Cell>,
    /// Seconds per RL iteration in all: publish, rollout (or the wait for a batch generated
    /// ahead) and update, validations aside.
    pub rl_iteration_s: Option<Cell>,
    /// Rollout seconds per iteration against the reference arm's: per seed the change in %,
    /// then mean ± standard error across seeds (none for the reference itself).
    pub rollout_vs_reference: Option<Cell>,
    /// The same for the seconds per iteration in all.
    pub iteration_vs_reference: Option<Cell>,
    /// Share of RL rollouts early-stopped.
    pub early_stopped: Option<Cell>,
    /// Environment steps of the post-training rollouts (RL batches or DAgger rounds).
    pub post_env_steps: Option<Cell>,
    /// The run directories, by seed.
    pub runs: BTreeMap<u64, PathBuf>,
}

/// A whole study.
#[derive(Clone, Debug, Serialize)]
pub struct StudyResult {
    /// Study name.
    pub name: String,
    /// What it asks.
    pub description: String,
    /// The reference arm.
    pub reference: String,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// Arms in the file's order.
    pub arms: Vec<ArmResult>,
    /// The command line's `--set`s (KEY=VALUE), applied to every run with the key's table.
    pub overrides: Vec<String>,
}

/// Metric order of the table (indices into `compare::METRICS`: SR, OSR, SPL, nDTW, NE).
const COLUMNS: [(usize, &str); 5] = [(4, "NE"), (1, "OSR"), (0, "SR"), (2, "SPL"), (3, "nDTW")];

/// One evaluation of one run: its split and episode records.
struct Evaluation {
    split: String,
    episodes: Episodes,
}

/// What one run's logs say.
struct RunRecords {
    /// (before, after) on the validation split, then on the test split if evaluated.
    evaluations: Vec<(Evaluation, Evaluation)>,
    post: bool,
    rl_rollout_s: Option<f64>,
    rl_update_s: Option<f64>,
    rl_iteration_s: Option<f64>,
    early_stopped: Option<f64>,
    post_env_steps: Option<f64>,
}

fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).map_err(|error| Error::Io {
        path: path.to_path_buf(),
        error,
    })?;
    serde_json::from_str(&text)
        .map_err(|e| Error::InvalidConfig(format!("{}: {e}", path.display())))
}

fn jsonl(path: &Path) -> Result<Vec<serde_json::Value>> {
    let text = std::fs::read_to_string(path).map_err(|error| Error::Io {
        path: path.to_path_buf(),
        error,
    })?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            serde_json::from_str(l)
                .map_err(|e| Error::InvalidConfig(format!("{}: {e}", path.display())))
        })
        .collect()
}

/// The episode records a summary names (its `log`).
fn records_of(dir: &Path, summary: &serde_json::Value, what: &str) -> Result<Episodes> {
    let log = summary["log"]
        .as_str()
        .filter(|l| !l.is_empty())
        .ok_or_else(|| {
            Error::InvalidConfig(format!(
                "{}: the summary of {what} names no episode log",
                dir.display()
            ))
        })?;
    read_episodes(&dir.join(log))
}

const BEFORE_KEYS: [&str; 2] = ["il", "start"];
const AFTER_KEYS: [&str; 4] = ["il_rl", "rl", "il_dagger", "dagger"];
const AFTER_LABELS: [&str; 4] = ["IL+RL", "+RL", "IL+DAgger", "+DAgger"];

fn first_key<'a>(v: &'a serde_json::Value, keys: &[&str]) -> Option<&'a serde_json::Value> {
    keys.iter().map(|k| &v[*k]).find(|x| x.is_object())
}

/// Reads one finished run.
fn read_run(dir: &Path) -> Result<RunRecords> {
    let cfg = run_contract::RunConfig::load(&dir.join("config.toml"))
        .map_err(|e| Error::InvalidConfig(e.to_string()))?;
    let final_metrics = dir.join("final_metrics.json");
    let (val_split, before, after, post) = if final_metrics.is_file() {
        let m = read_json(&final_metrics)?;
        let missing = |what: &str| {
            Error::InvalidConfig(format!("{}: no {what} summary", final_metrics.display()))
        };
        let before = first_key(&m, &BEFORE_KEYS).ok_or_else(|| missing("start"))?;
        let after = first_key(&m, &AFTER_KEYS).ok_or_else(|| missing("post-training"))?;
        let split = (cfg.rl.as_ref().map(|r| r.val_split.clone()))
            .or(cfg.dagger.as_ref().map(|d| d.val_split.clone()))
            .unwrap_or_default();
        let b = records_of(dir, before, "the start")?;
        let a = records_of(dir, after, "post-training")?;
        (split, b, a, true)
    } else {
        let il = read_json(&dir.join("il_summary.json"))?;
        let split = cfg
            .il
            .as_ref()
            .map(|i| i.val_split.clone())
            .unwrap_or_default();
        let b = records_of(dir, &il["il"], "IL")?;
        (split, b.clone(), b, false)
    };
    let mut evaluations = vec![(
        Evaluation {
            split: val_split.clone(),
            episodes: before,
        },
        Evaluation {
            split: val_split,
            episodes: after,
        },
    )];
    let eval_file = dir.join("eval_metrics.json");
    if eval_file.is_file() {
        let rows = read_json(&eval_file)?;
        let rows = rows.as_array().cloned().unwrap_or_default();
        let row = |labels: &[&str]| {
            rows.iter()
                .find(|r| labels.contains(&r["label"].as_str().unwrap_or("")))
        };
        let b = row(&["IL", "start"]).ok_or_else(|| {
            Error::InvalidConfig(format!("{}: no IL or start row", eval_file.display()))
        })?;
        let a = if post {
            row(&AFTER_LABELS).ok_or_else(|| {
                Error::InvalidConfig(format!("{}: no post-training row", eval_file.display()))
            })?
        } else {
            b
        };
        let split = b["split"].as_str().unwrap_or("").to_string();
        evaluations.push((
            Evaluation {
                split: split.clone(),
                episodes: records_of(dir, &b["summary"], "the start's evaluation")?,
            },
            Evaluation {
                split,
                episodes: records_of(dir, &a["summary"], "the final evaluation")?,
            },
        ));
    }
    let mut rec = RunRecords {
        evaluations,
        post,
        rl_rollout_s: None,
        rl_update_s: None,
        rl_iteration_s: None,
        early_stopped: None,
        post_env_steps: None,
    };
    let rl_log = dir.join("rl_log.jsonl");
    if post && rl_log.is_file() {
        let lines = jsonl(&rl_log)?;
        let its: Vec<_> = lines
            .iter()
            .filter(|l| l.get("seconds_rollout").is_some())
            .collect();
        let mean = |f: &str| {
            (!its.is_empty())
                .then(|| its.iter().filter_map(|l| l[f].as_f64()).sum::<f64>() / its.len() as f64)
        };
        rec.rl_rollout_s = mean("seconds_rollout");
        rec.rl_update_s = mean("seconds_update");
        rec.rl_iteration_s = match (rec.rl_rollout_s, rec.rl_update_s, mean("seconds_publish")) {
            (Some(r), Some(u), p) => Some(r + u + p.unwrap_or(0.0)),
            _ => None,
        };
        let episodes = jsonl(&dir.join("rl_episodes.jsonl"))?;
        let early = episodes
            .iter()
            .filter(|e| e["status"] == "early_stopped")
            .count();
        rec.early_stopped = Some(early as f64 / episodes.len().max(1) as f64);
        rec.post_env_steps = Some(steps_of(&episodes));
    } else if post {
        let mut steps = 0.0;
        for entry in std::fs::read_dir(dir).map_err(|error| Error::Io {
            path: dir.to_path_buf(),
            error,
        })? {
            let path = entry
                .map_err(|error| Error::Io {
                    path: dir.to_path_buf(),
                    error,
                })?
                .path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if name.starts_with("dagger_round_") && name.ends_with(".jsonl") {
                steps += steps_of(&jsonl(&path)?);
            }
        }
        rec.post_env_steps = Some(steps);
    }
    Ok(rec)
}

fn steps_of(episodes: &[serde_json::Value]) -> f64 {
    episodes.iter().filter_map(|e| e["steps"].as_f64()).sum()
}

/// Per-metric means of one evaluation, in `COLUMNS` order.
fn means(e: &Episodes) -> [f64; 5] {
    let n = e.len().max(1) as f64;
    COLUMNS.map(|(m, _)| e.values().map(|v| v[m]).sum::<f64>() / n)
}

/// Reads every run of `plan` (all must have finished) and tabulates the study.
pub fn tabulate(study: &StudyFile, plan: &Plan) -> Result<StudyResult> {
    let mut runs: BTreeMap<(String, u64), RunRecords> = BTreeMap::new();
    for arm in &study.arms {
        for &seed in &study.seeds {
            let dir = &plan.dirs[&(arm.name.clone(), seed)];
            let rec = read_run(dir).map_err(|e| {
                Error::InvalidConfig(format!(
                    "arm {} seed {seed} ({}): {e}",
                    arm.name,
                    dir.display()
                ))
            })?;
            runs.insert((arm.name.clone(), seed), rec);
        }
    }
    let reference: Vec<&RunRecords> = study
        .seeds
        .iter()
        .map(|&s| &runs[&(study.reference.clone(), s)])
        .collect();
    let mut arms = Vec::new();
    for arm in &study.arms {
        let recs: Vec<&RunRecords> = study
            .seeds
            .iter()
            .map(|&s| &runs[&(arm.name.clone(), s)])
            .collect();
        let n_splits = recs.iter().map(|r| r.evaluations.len()).min().unwrap_or(0);
        let mut splits = Vec::new();
        for k in 0..n_splits {
            let before: Vec<[f64; 5]> = recs
                .iter()
                .map(|r| means(&r.evaluations[k].0.episodes))
                .collect();
            let after: Vec<[f64; 5]> = recs
                .iter()
                .map(|r| means(&r.evaluations[k].1.episodes))
                .collect();
            let col = |rows: &[[f64; 5]], c: usize| {
                Cell::of(&rows.iter().map(|r| r[c]).collect::<Vec<_>>())
            };
            let gain: Vec<f64> = before
                .iter()
                .zip(&after)
                .map(|(b, a)| 100.0 * (a[2] - b[2]))
                .collect();
            let vs_reference = if arm.name == study.reference {
                None
            } else {
                Some(paired(study, &recs, &reference, k)?)
            };
            splits.push(SplitResult {
                split: recs[0].evaluations[k].0.split.clone(),
                before: std::array::from_fn(|c| col(&before, c)),
                after: std::array::from_fn(|c| col(&after, c)),
                gain: Cell::of(&gain),
                vs_reference,
                episodes: recs[0].evaluations[k].1.episodes.len(),
            });
        }
        let opt = |f: fn(&RunRecords) -> Option<f64>| {
            let v: Vec<f64> = recs.iter().filter_map(|r| f(r)).collect();
            (v.len() == recs.len() && !v.is_empty()).then(|| Cell::of(&v))
        };
        let vs_reference = |f: fn(&RunRecords) -> Option<f64>| {
            let of = |rs: &[&RunRecords]| rs.iter().map(|r| f(r)).collect::<Vec<_>>();
            (arm.name != study.reference)
                .then(|| relative_change(&of(&recs), &of(&reference)))
                .flatten()
        };
        arms.push(ArmResult {
            arm: arm.name.clone(),
            label: arm.label.clone(),
            post: recs.iter().all(|r| r.post),
            paper: arm.paper,
            splits,
            rl_rollout_s: opt(|r| r.rl_rollout_s),
            rl_update_s: opt(|r| r.rl_update_s),
            rl_iteration_s: opt(|r| r.rl_iteration_s),
            rollout_vs_reference: vs_reference(|r| r.rl_rollout_s),
            iteration_vs_reference: vs_reference(|r| r.rl_iteration_s),
            early_stopped: opt(|r| r.early_stopped),
            post_env_steps: opt(|r| r.post_env_steps),
            runs: study
                .seeds
                .iter()
                .map(|&s| (s, plan.dirs[&(arm.name.clone(), s)].clone()))
                .collect(),
        });
    }
    Ok(StudyResult {
        name: study.name.clone(),
        description: study.description.clone(),
        reference: study.reference.clone(),
        seeds: study.seeds.clone(),
        arms,
        overrides: Vec::new(),
    })
}

/// Per seed, how far `arm`'s figure lies above the reference arm's of the same seed (%), then
/// the mean ± standard error across seeds; none unless every seed has both (and a positive
/// reference). Paired because a seed's arms run one after another: a machine whose speed
/// drifts between seeds (virtual machines do, by a quarter) moves both figures alike.
pub fn relative_change(arm: &[Option<f64>], reference: &[Option<f64>]) -> Option<Cell> {
    if arm.is_empty() || arm.len() != reference.len() {
        return None;
    }
    let per_seed: Option<Vec<f64>> = arm
        .iter()
        .zip(reference)
        .map(|(a, r)| match (*a, *r) {
            (Some(a), Some(r)) if r > 0.0 => Some(100.0 * (a / r - 1.0)),
            _ => None,
        })
        .collect();
    per_seed.map(|v| Cell::of(&v))
}

/// The arm's final policies against the reference's on evaluation `k`, seed by seed.
fn paired(
    study: &StudyFile,
    arm: &[&RunRecords],
    reference: &[&RunRecords],
    k: usize,
) -> Result<PairedDiff> {
    let (mut per_seed, mut all_a, mut all_b) = (Vec::new(), Episodes::new(), Episodes::new());
    for ((seed, a), r) in study.seeds.iter().zip(arm).zip(reference) {
        let (ea, er) = (&a.evaluations[k].1.episodes, &r.evaluations[k].1.episodes);
        // SR is column 2 of `means`; the episode sets are checked equal by `compare` below.
        per_seed.push(100.0 * (means(ea)[2] - means(er)[2]));
        all_a.extend(ea.iter().map(|(id, v)| (format!("{seed}/{id}"), *v)));
        all_b.extend(er.iter().map(|(id, v)| (format!("{seed}/{id}"), *v)));
    }
    let d = compare(&all_b, &all_a, ("reference", "arm"), 10_000, 0)?;
    Ok(PairedDiff {
        sr: Cell::of(&per_seed),
        ci95: (100.0 * d[0].ci95.0, 100.0 * d[0].ci95.1),
    })
}

fn pm(c: &Cell, scale: f64, digits: usize) -> String {
    if c.se.is_nan() {
        format!("{:.*}", digits, c.mean * scale)
    } else {
        format!(
            "{:.*} ± {:.*}",
            digits,
            c.mean * scale,
            digits,
            c.se * scale
        )
    }
}

fn signed(c: &Cell) -> String {
    if c.se.is_nan() {
        format!("{:+.1}", c.mean)
    } else {
        format!("{:+.1} ± {:.1}", c.mean, c.se)
    }
}

/// The study as Markdown: one table per split, then the post-training cost.
pub fn markdown(r: &StudyResult) -> String {
    let mut s = String::new();
    let seeds: Vec<String> = r.seeds.iter().map(u64::to_string).collect();
    let _ = writeln!(s, "## Study `{}`\n", r.name);
    if !r.description.is_empty() {
        let _ = writeln!(s, "{}\n", r.description.trim());
    }
    let reference = r
        .arms
        .iter()
        .find(|a| a.arm == r.reference)
        .map_or(r.reference.as_str(), |a| a.label.as_str());
    let _ = writeln!(
        s,
        "Seeds {}; each figure is the mean ± standard error across seeds; NE in metres, the rest in %. \
         \"before\" is the post-training start (IL), \"after\" the final policy. Gain: SR points after − before. \
         vs {reference}: the final policy's SR minus {reference}'s on the same episodes, mean ± SE across seeds, \
         and the 95% paired-bootstrap interval over all seeds' episodes.\n",
        seeds.join(", ")
    );
    if !r.overrides.is_empty() {
        let _ = writeln!(s, "Run with `--set {}`.\n", r.overrides.join(" --set "));
    }
    let n_splits = r.arms.iter().map(|a| a.splits.len()).min().unwrap_or(0);
    for k in 0..n_splits {
        let split = &r.arms[0].splits[k];
        let paper = k == 0 && r.arms.iter().any(|a| a.paper.is_some());
        let _ = writeln!(s, "### {} ({} episodes)\n", split.split, split.episodes);
        let _ = write!(
            s,
            "| arm | policy | NE | OSR | SR | SPL | nDTW | SR gain | SR vs {reference} |"
        );
        if paper {
            let _ = write!(s, " paper SR (R2R-CE val_unseen) |");
        }
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "|---|---|---|---|---|---|---|---|---|{}",
            if paper { "---|" } else { "" }
        );
        for a in &r.arms {
            let sp = &a.splits[k];
            let rows: Vec<(&str, &[Cell; 5])> = if a.post {
                vec![("before", &sp.before), ("after", &sp.after)]
            } else {
                vec![("IL", &sp.after)]
            };
            for (i, (which, cells)) in rows.iter().enumerate() {
                let last = i + 1 == rows.len();
                let label = if i == 0 { a.label.as_str() } else { "" };
                let metrics: Vec<String> = cells
                    .iter()
                    .enumerate()
                    .map(|(c, cell)| {
                        if c == 0 {
                            pm(cell, 1.0, 2)
                        } else {
                            pm(cell, 100.0, 1)
                        }
                    })
                    .collect();
                let gain = if last && a.post {
                    signed(&sp.gain)
                } else {
                    String::new()
                };
                let vs = match (&sp.vs_reference, last) {
                    (Some(d), true) => {
                        format!("{} [{:+.1}, {:+.1}]", signed(&d.sr), d.ci95.0, d.ci95.1)
                    }
                    (None, true) => "(reference)".into(),
                    _ => String::new(),
                };
                let _ = write!(
                    s,
                    "| {label} | {which} | {} | {gain} | {vs} |",
                    metrics.join(" | ")
                );
                if paper {
                    let fig = a
                        .paper
                        .and_then(|p| if last { Some(p.after) } else { p.before });
                    let _ = write!(s, " {} |", fig.map_or(String::new(), |f| format!("{f:.1}")));
                }
                let _ = writeln!(s);
            }
        }
        let _ = writeln!(s);
    }
    if r.arms.iter().any(|a| a.post_env_steps.is_some()) {
        let _ = writeln!(s, "### Post-training cost\n");
        let _ = writeln!(
            s,
            "| arm | env steps of rollouts | rollout s / RL iteration | rollout vs {reference} | update s / RL iteration | s / RL iteration in all | in all vs {reference} | early-stopped rollouts |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
        let f = |c: &Option<Cell>, scale: f64, d: usize| {
            c.as_ref().map_or("—".into(), |c| pm(c, scale, d))
        };
        let vs = |a: &ArmResult, c: &Option<Cell>| match c {
            Some(c) => format!("{} %", signed(c)),
            None if a.arm == r.reference && a.rl_rollout_s.is_some() => "(reference)".into(),
            None => "—".into(),
        };
        for a in r.arms.iter().filter(|a| a.post) {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} |",
                a.label,
                f(&a.post_env_steps, 1.0, 0),
                f(&a.rl_rollout_s, 1.0, 2),
                vs(a, &a.rollout_vs_reference),
                f(&a.rl_update_s, 1.0, 2),
                f(&a.rl_iteration_s, 1.0, 2),
                vs(a, &a.iteration_vs_reference),
                a.early_stopped
                    .as_ref()
                    .map_or("—".into(), |c| format!("{} %", pm(c, 100.0, 1))),
            );
        }
        let _ = writeln!(s);
    }
    s
}
