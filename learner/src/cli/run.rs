//! `learner run`: the learner process of a run (started by `launch`). It connects the transport,
//! runs the configured stages and tells the actors to shut down.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use learner::checkpoint::Stage;
use learner::collect::{collect_tasks, run_tasks};
use learner::config::RunConfig;
use learner::process::{EXIT_BAD_SETUP, ProcessArgs};
use shm_schema::ControlCommand;
use simcore::datagen::DatasetConfig;

/// Arguments of `learner run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    process: ProcessArgs,
    /// Continue IL and RL from the run directory's newest checkpoint of each stage.
    #[arg(long)]
    resume: bool,
    /// Testing hook: exit (code 137, as if killed) right after the checkpoint of IL step N
    /// (`N` or `il:N`) or of RL iteration N (`rl:N`).
    #[arg(long, hide = true, value_parser = parse_checkpoint_hook)]
    exit_after_checkpoint: Option<(Stage, u64)>,
}

/// Parses `N`, `il:N` or `rl:N`.
fn parse_checkpoint_hook(text: &str) -> std::result::Result<(Stage, u64), String> {
    let (stage, n) = match text.split_once(':') {
        None => (Stage::Il, text),
        Some(("il", n)) => (Stage::Il, n),
        Some(("rl", n)) => (Stage::Rl, n),
        Some((other, _)) => return Err(format!("unknown stage {other:?} (il or rl)")),
    };
    let n = n.parse().map_err(|e| format!("{n:?}: {e}"))?;
    Ok((stage, n))
}

/// Runs the learner process.
pub fn run(args: RunArgs) -> Result<ExitCode> {
    // Die with the launcher rather than linger.
    let _ = nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM);
    let p = &args.process;
    let cfg = match RunConfig::load(&p.config) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(EXIT_BAD_SETUP as u8));
        }
    };
    let dataset = DatasetConfig::load(&cfg.dataset.config)
        .with_context(|| format!("loading {}", cfg.dataset.config.display()))?;
    let interrupted = Arc::new(AtomicBool::new(false));
    {
        let flag = interrupted.clone();
        ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
            .context("installing the Ctrl-C handler")?;
    }
    let tcfg = p.transport(&cfg);
    let mut endpoint =
        transport::connect_learner(&tcfg).context("opening the learner's transport endpoint")?;
    tracing::info!(run = %p.run_id, transport = ?tcfg.kind, "learner up");
    let stop = || interrupted.load(Ordering::SeqCst);
    let mut sched = learner::collect::run_scheduler(&cfg, &dataset);
    let opts = learner::il::StageOptions {
        resume: args.resume,
        exit_after_checkpoint: args.exit_after_checkpoint,
    };
    let result = run_stages(
        endpoint.as_mut(),
        &mut sched,
        &cfg,
        &dataset,
        p,
        &opts,
        &stop,
    );
    // Tell the actors to stop and give the message a moment to reach them.
    endpoint
        .publish_control(ControlCommand::Shutdown)
        .context("publishing shutdown")?;
    let until = Instant::now() + Duration::from_millis(500);
    while Instant::now() < until {
        endpoint.poll_timeout(Duration::from_millis(50), &mut |_| {})?;
    }
    result?;
    Ok(if stop() {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    })
}

/// The configured stages in order: collect, IL, RL (from the IL policy or a checkpoint).
fn run_stages(
    endpoint: &mut dyn transport::LearnerEndpoint,
    sched: &mut learner::scheduler::Scheduler,
    cfg: &RunConfig,
    dataset: &DatasetConfig,
    p: &ProcessArgs,
    opts: &learner::il::StageOptions,
    stop: &dyn Fn() -> bool,
) -> Result<()> {
    if let Some(c) = &cfg.collect {
        let (tasks, ids) = collect_tasks(cfg, dataset, c)?;
        tracing::info!(episodes = tasks.len(), split = %c.split, policy = ?c.policy, "collecting");
        let (_, summary) = run_tasks(
            endpoint,
            sched,
            cfg,
            tasks,
            &ids,
            &p.run_dir,
            "episodes.jsonl",
            &mut |_, _| {},
            stop,
        )?;
        println!(
            "collect ({:?} on {}): {} episodes in {:.1} s, SR {:.3} OSR {:.3} SPL {:.3} nDTW {:.3} NE {:.2}, errors {}, restarts {}, re-issued {}, {:.0} env steps/s",
            c.policy,
            c.split,
            summary.episodes,
            summary.seconds,
            summary.sr,
            summary.osr,
            summary.spl,
            summary.ndtw,
            summary.ne,
            summary.errors,
            summary.restarts,
            summary.reissued,
            summary.env_steps_per_s
        );
        write_json(&p.run_dir, "collect_summary.json", &summary)?;
    }
    // Where RL starts: this run's IL policy, or a checkpoint (then the table says "start").
    let mut random = None;
    // What a final [eval] scores (label, checkpoint directory) and the last policy version.
    let mut results: Vec<(String, PathBuf)> = Vec::new();
    let mut last_version = 0;
    let mut final_metrics = None;
    let rl_start = if let Some(il) = &cfg.il {
        let out = learner::il::run_il(endpoint, sched, cfg, il, dataset, &p.run_dir, opts, stop)?;
        let v = &out.last_val;
        let rnd = out.random.as_ref().map(|r| ("random", r));
        print_table(
            &format!("{} after IL ({} episodes)", il.val_split, v.episodes),
            rnd.into_iter().chain([("IL", v)]),
        );
        let summary =
            serde_json::json!({ "il": v, "random": out.random, "policy_version": out.version });
        write_json(&p.run_dir, "il_summary.json", &summary)?;
        random = out.random;
        last_version = out.version;
        let ckpt = learner::Checkpoint::latest_of_stage(&p.run_dir, Stage::Il)?
            .context("IL finished without a checkpoint")?;
        results.push(("IL".into(), ckpt));
        Some((out.policy, out.version, ["IL", "IL+RL"]))
    } else if let Some(ckpt) = cfg.rl.as_ref().and_then(|rl| rl.init_checkpoint.as_ref()) {
        let device = cfg.run.device.device().autodiff();
        let (policy, _, meta) =
            learner::Checkpoint::load_with_config(ckpt, &run_policy(cfg, dataset)?, &device)
                .with_context(|| format!("loading rl.init_checkpoint {}", ckpt.display()))?;
        println!(
            "RL from {} (step {}, stage {:?})",
            ckpt.display(),
            meta.run.step,
            meta.run.stage
        );
        results.push(("start".into(), ckpt.clone()));
        Some((policy, 0, ["start", "+RL"]))
    } else {
        None
    };
    if let (Some(rl), Some((policy, version, [from, to]))) = (&cfg.rl, rl_start) {
        let t0 = Instant::now();
        let r = learner::rl::run_rl(
            endpoint, sched, cfg, rl, dataset, policy, version, &p.run_dir, opts, stop,
        )?;
        let (a, b) = (&r.first_val, &r.last_val);
        let title = format!(
            "{} {from} -> {to} ({} episodes, RL {:.0} s)",
            rl.val_split,
            b.episodes,
            t0.elapsed().as_secs_f64()
        );
        let rnd = random.as_ref().map(|r| ("random", r));
        let chosen = format!("{to}*");
        let sel = r.selected.as_ref().map(|s| (chosen.as_str(), &s.val));
        let averaged = format!("{to}-EMA");
        let ema = r.last_ema.as_ref().map(|s| (averaged.as_str(), s));
        print_table(
            &title,
            rnd.into_iter()
                .chain([(from, a), (to, b)])
                .chain(ema)
                .chain(sel),
        );
        if r.last_ema.is_some() {
            println!(
                "  {averaged}: the exponential moving average of the weights (rl.ema_decay {}) at the last iteration",
                rl.ema_decay
            );
        }
        if let Some(s) = &r.selected {
            println!(
                "  {chosen}: the policy of RL iteration {} ({}), chosen by greedy SR {:.3} on {} among the stage's validations",
                s.iteration,
                s.checkpoint.as_deref().unwrap_or("the start policy"),
                s.select.sr,
                s.select_split
            );
        }
        let mut summary = if from == "IL" {
            serde_json::json!({ "il": a, "il_rl": b, "random": random })
        } else {
            serde_json::json!({ "start": a, "rl": b })
        };
        if let Some(s) = &r.selected {
            summary["selected"] = serde_json::to_value(s)?;
        }
        if let Some(s) = &r.last_ema {
            summary["ema"] = serde_json::to_value(s)?;
        }
        last_version = r.version;
        let start = results.first().map(|(_, c)| c.clone());
        results.push((to.into(), p.run_dir.join(&r.final_checkpoint)));
        if let Some(c) = &r.final_ema_checkpoint {
            results.push((averaged, p.run_dir.join(c)));
        }
        if let Some(s) = &r.selected {
            let c = s.checkpoint.as_ref().map(|c| p.run_dir.join(c)).or(start);
            results.extend(c.map(|c| (chosen, c)));
        }
        final_metrics = Some(summary);
    }
    if let Some(e) = &cfg.eval {
        if !e.checkpoints.is_empty() {
            results = (e.checkpoints.iter().enumerate())
                .map(|(i, c)| (format!("#{}", i + 1), c.clone()))
                .collect();
        }
        let rows = run_eval(
            endpoint,
            sched,
            cfg,
            dataset,
            e,
            &results,
            last_version,
            &p.run_dir,
            stop,
        )?;
        if let Some(m) = &mut final_metrics {
            let by_label: serde_json::Map<String, serde_json::Value> = rows
                .iter()
                .map(|(label, s)| Ok((label.clone(), serde_json::to_value(s)?)))
                .collect::<Result<_>>()?;
            m["eval"] = serde_json::json!({ "split": e.split, "policies": by_label });
        }
    }
    if let Some(m) = &final_metrics {
        write_json(&p.run_dir, "final_metrics.json", m)?;
    }
    Ok(())
}

/// The run's `[policy]` with the dataset's vocabulary size: what the actors build, so a
/// checkpoint of another architecture is refused with both shapes named instead of the section
/// being ignored.
fn run_policy(cfg: &RunConfig, dataset: &DatasetConfig) -> Result<learner::PolicyConfig> {
    let (train, _) = simcore::datagen::split_files(&dataset.out_dir, "train");
    let vocab = simcore::dataset::EpisodeDataset::read(&train)
        .with_context(|| format!("reading {}", train.display()))?
        .instruction_vocab
        .len();
    Ok(cfg.policy_for_vocab(vocab))
}

/// The `[eval]` stage: each `(label, checkpoint)` greedily on the split through the actors as
/// policy versions after `version`, one table row each, and `eval_metrics.json` (label,
/// checkpoint, step, stage and metrics of each). Returns the labelled metrics.
#[allow(clippy::too_many_arguments)]
fn run_eval(
    endpoint: &mut dyn transport::LearnerEndpoint,
    sched: &mut learner::scheduler::Scheduler,
    cfg: &RunConfig,
    dataset: &DatasetConfig,
    e: &learner::config::EvalSection,
    policies: &[(String, PathBuf)],
    mut version: u64,
    run_dir: &std::path::Path,
    stop: &dyn Fn() -> bool,
) -> Result<Vec<(String, learner::collect::CollectSummary)>> {
    let device = cfg.run.device.device();
    let config = run_policy(cfg, dataset)?;
    // Task ids of their own (IL's start at 1,000,000, RL's at 10,000,000).
    let mut next_task = 100_000_000;
    let mut rows = Vec::new();
    let mut json = Vec::new();
    for (label, ckpt) in policies {
        let (policy, _, meta) = learner::Checkpoint::load_with_config(ckpt, &config, &device)
            .with_context(|| format!("loading {label} for [eval]: {}", ckpt.display()))?;
        version += 1;
        let summary = learner::il::validate(
            endpoint,
            sched,
            cfg,
            dataset,
            &e.split,
            e.episodes,
            &policy,
            version,
            &mut next_task,
            run_dir,
            stop,
        )?;
        tracing::info!(%label, checkpoint = %ckpt.display(), sr = summary.sr, "evaluated");
        json.push(serde_json::json!({
            "label": label,
            "checkpoint": ckpt,
            "step": meta.run.step,
            "iteration": meta.run.iteration,
            "stage": meta.run.stage,
            "split": e.split,
            "summary": summary,
        }));
        rows.push((label.clone(), summary));
    }
    let episodes = rows.first().map_or(0, |(_, s)| s.episodes);
    print_table(
        &format!("eval on {} ({episodes} episodes, greedy)", e.split),
        rows.iter().map(|(label, s)| (label.as_str(), s)),
    );
    for (label, ckpt) in policies {
        println!("  {label}: {}", ckpt.display());
    }
    write_json(run_dir, "eval_metrics.json", &json)?;
    Ok(rows)
}

/// Writes `value` as pretty JSON to `<dir>/<name>`.
fn write_json(dir: &std::path::Path, name: &str, value: &impl serde::Serialize) -> Result<()> {
    let path = dir.join(name);
    std::fs::write(&path, serde_json::to_string_pretty(value)?)
        .with_context(|| format!("writing {}", path.display()))
}

/// Prints a metrics table: one row per `(policy, summary)`.
fn print_table<'a>(
    title: &str,
    rows: impl IntoIterator<Item = (&'a str, &'a learner::collect::CollectSummary)>,
) {
    println!("\n{title}:");
    println!(
        "  {:<10} {:>6} {:>6} {:>6} {:>6} {:>6}",
        "policy", "NE", "OSR", "SR", "SPL", "nDTW"
    );
    for (name, s) in rows {
        println!(
            "  {name:<10} {:>6.2} {:>6.3} {:>6.3} {:>6.3} {:>6.3}",
            s.ne, s.osr, s.sr, s.spl, s.ndtw
        );
    }
}
