//! `learner study <file>`: runs every (arm, seed) of a study through `launch` — finished runs
//! skipped, interrupted ones resumed — then writes the table (`study.md`, `study.json`) and the
//! bar chart (`study.png`) into the study's directory.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use learner::study::{self, DONE_FILE, DoneMarker, PlannedRun, RunStatus, StudyFile};

/// `learner study` arguments.
#[derive(Debug, Args)]
pub struct StudyArgs {
    /// The study file (TOML; `studies/*.toml`)
    file: PathBuf,
    /// The study's directory (default `runs/studies/<name>`)
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the plan with each run's status and run nothing
    #[arg(long)]
    dry_run: bool,
    /// Run nothing; tabulate the seeds whose runs have all finished (the others are named)
    #[arg(long, conflicts_with = "dry_run")]
    table_only: bool,
    /// Set a config key in every run whose config has its table, e.g. `--set rl.iterations=30`
    /// (repeatable; recorded in the table)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<learner::study::Override>,
    /// Passed to every `launch` (`--actors N`)
    #[arg(long)]
    actors: Option<u32>,
    /// Passed to every `launch` (`--iox-root DIR`)
    #[arg(long)]
    iox_root: Option<PathBuf>,
}

/// Runs the study and prints its table.
pub fn run(args: StudyArgs, out: &mut impl std::io::Write) -> Result<ExitCode> {
    let study = StudyFile::load(&args.file)?;
    let base = std::fs::read_to_string(&study.base)
        .with_context(|| format!("reading the base config {}", study.base.display()))?;
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("runs/studies").join(&study.name));
    std::fs::create_dir_all(dir.join("configs"))
        .with_context(|| format!("creating {}", dir.display()))?;
    let dir = std::fs::canonicalize(&dir)?;
    let plan = study::plan(&study, &base, &dir, &args.set)
        .with_context(|| format!("planning {}", args.file.display()))?;
    let statuses: Vec<RunStatus> = plan
        .runs
        .iter()
        .map(PlannedRun::status)
        .collect::<learner::Result<_>>()?;
    // Every fresh run's planned config is written now, beside the runs (`configs/`): a run
    // resumed later must still be the one the study describes.
    for (run, status) in plan.runs.iter().zip(&statuses) {
        if *status == RunStatus::Fresh {
            write(&config_path(&dir, run), run.config.as_bytes())?;
        }
    }
    let todo = statuses.iter().filter(|s| **s != RunStatus::Done).count();
    writeln!(
        out,
        "study {}: {} runs ({} arms × {} seeds{}), {todo} to run, in {}",
        study.name,
        plan.runs.len(),
        study.arms.len(),
        study.seeds.len(),
        if study.shared_il {
            ", IL shared per seed"
        } else {
            ""
        },
        dir.display()
    )?;
    out.flush()?;
    for (k, (run, status)) in plan.runs.iter().zip(&statuses).enumerate() {
        let what = match status {
            RunStatus::Done => "finished, skipped",
            RunStatus::Interrupted => "interrupted, resuming",
            RunStatus::Fresh => "starting",
        };
        writeln!(
            out,
            "[{}/{}] {} seed {}: {what} ({})",
            k + 1,
            plan.runs.len(),
            run.arm,
            run.seed,
            run.dir.display()
        )?;
        out.flush()?;
        if args.dry_run || args.table_only || *status == RunStatus::Done {
            continue;
        }
        launch_run(&args, &dir, run, *status)?;
    }
    if args.dry_run {
        return Ok(ExitCode::SUCCESS);
    }
    let study = if args.table_only {
        finished_seeds(study, &plan, &statuses, out)?
    } else {
        study
    };
    let mut result = study::tabulate(&study, &plan)?;
    result.overrides = args
        .set
        .iter()
        .map(|o| format!("{}={}", o.key, o.value))
        .collect();
    let md = study::markdown(&result);
    write(&dir.join("study.md"), md.as_bytes())?;
    write(
        &dir.join("study.json"),
        serde_json::to_string_pretty(&result)?.as_bytes(),
    )?;
    let png = dir.join("study.png");
    let drew = study::draw(&result, &png)?;
    writeln!(out, "\n{md}")?;
    writeln!(
        out,
        "table: {}{}",
        dir.join("study.md").display(),
        if drew {
            format!(", chart: {}", png.display())
        } else {
            String::new()
        }
    )?;
    Ok(ExitCode::SUCCESS)
}

/// `study` restricted to the seeds whose every run has finished; the others are named.
fn finished_seeds(
    mut study: StudyFile,
    plan: &study::Plan,
    statuses: &[RunStatus],
    out: &mut impl std::io::Write,
) -> Result<StudyFile> {
    let done = |seed: u64| {
        (plan.runs.iter().zip(statuses))
            .filter(|(r, _)| r.seed == seed)
            .all(|(_, s)| *s == RunStatus::Done)
    };
    let (mut keep, mut left) = (Vec::new(), Vec::new());
    for &seed in &study.seeds {
        if done(seed) {
            keep.push(seed);
        } else {
            left.push(seed);
        }
    }
    if keep.is_empty() {
        bail!("no seed of study {} has all its runs finished", study.name);
    }
    if !left.is_empty() {
        writeln!(
            out,
            "tabulating seeds {keep:?}; seeds {left:?} have unfinished runs and are left out"
        )?;
    }
    study.seeds = keep;
    Ok(study)
}

/// `<study dir>/configs/<arm>-seed_<seed>.toml`: a run's planned config.
fn config_path(dir: &Path, run: &PlannedRun) -> PathBuf {
    dir.join("configs")
        .join(format!("{}-seed_{}.toml", run.arm, run.seed))
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// Starts (or resumes) one run with `launch` and marks it finished.
fn launch_run(args: &StudyArgs, dir: &Path, run: &PlannedRun, status: RunStatus) -> Result<()> {
    let config = config_path(dir, run);
    if status == RunStatus::Interrupted {
        let before = std::fs::read_to_string(&config).unwrap_or_default();
        if before != run.config {
            bail!(
                "{}: started with another config than the study now gives arm {:?} seed {} ({}); remove the directory to run it anew",
                run.dir.display(),
                run.arm,
                run.seed,
                config.display()
            );
        }
    }
    let launch = std::env::current_exe()?
        .parent()
        .context("the learner binary's directory")?
        .join("launch");
    let mut cmd = Command::new(&launch);
    match status {
        RunStatus::Interrupted => cmd.arg("--resume").arg(&run.dir),
        _ => cmd
            .arg("--config")
            .arg(&config)
            .arg("--run-dir")
            .arg(&run.dir),
    };
    if let Some(n) = args.actors {
        cmd.arg("--actors").arg(n.to_string());
    }
    if let Some(root) = &args.iox_root {
        cmd.arg("--iox-root").arg(root);
    }
    let t0 = Instant::now();
    let code = cmd
        .status()
        .with_context(|| format!("starting {}", launch.display()))?;
    if !code.success() {
        bail!(
            "arm {:?} seed {} failed ({code}); its logs are in {}; run the study again to resume it",
            run.arm,
            run.seed,
            run.dir.join("logs").display()
        );
    }
    let marker = DoneMarker {
        arm: run.arm.clone(),
        seed: run.seed,
        config_sha256: study::config_digest(&run.config),
        seconds: t0.elapsed().as_secs_f64(),
    };
    write(
        &run.dir.join(DONE_FILE),
        serde_json::to_string_pretty(&marker)?.as_bytes(),
    )
}
