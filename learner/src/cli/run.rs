//! `learner run`: the learner process of a run (started by `launch`). It connects the transport,
//! runs the configured stages and tells the actors to shut down.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use learner::checkpoint::Stage;
use learner::collect::{CollectSummary, TaskSpec};
use learner::stage::{StageCtx, StageOptions};
use policy::{Policy, PolicyConfig};
use run_contract::RunConfig;
use run_contract::config::{CollectPolicy, CollectSection, EvalSection, IlSection};
use run_contract::dagger::DaggerSection;
use run_contract::process::{EXIT_BAD_SETUP, ProcessArgs};
use run_contract::rl::RlSection;
use run_contract::tasks::TaskRange;
use shm_schema::{ControlCommand, PolicyKind};
use simcore::benchmark::Benchmark;

/// Arguments of `learner run`.
#[derive(Debug, clap::Args)]
#[command(after_help = run_contract::process::RUN_EXIT_CODES)]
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

/// A resumed run starts with an empty `<run>/trajectories/`: the interrupted run's lines
/// served submission files already written, or an evaluation the resume runs again (the
/// same task ids: kept, they would be recorded twice). Actors open their files on their first
/// evaluation episode, after this.
fn clear_trajectories(run_dir: &std::path::Path) -> Result<()> {
    let dir = run_dir.join(run_contract::process::TRAJECTORIES_DIR);
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(());
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let path = e.path();
        if path.extension().is_some_and(|x| x == "jsonl") {
            std::fs::remove_file(&path).with_context(|| format!("removing {}", path.display()))?;
            removed += 1;
        }
    }
    if removed > 0 {
        tracing::info!(
            files = removed,
            "resume: cleared the interrupted run's trajectory files"
        );
    }
    Ok(())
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
    let dataset = cfg.dataset.open().context("opening the dataset")?;
    // The vocabulary the policy's token ids index, beside the checkpoints (for a dataset
    // without one, such as RxR-CE, it was built from the train split).
    write_json(
        &p.run_dir,
        "vocab.json",
        dataset.vocab().context("the dataset's vocabulary")?,
    )?;
    let interrupted = Arc::new(AtomicBool::new(false));
    {
        let flag = interrupted.clone();
        ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
            .context("installing the Ctrl-C handler")?;
    }
    if args.resume {
        clear_trajectories(&p.run_dir)?;
    }
    let tcfg = p.transport(&cfg);
    let mut endpoint = run_contract::process::learner_endpoint(&cfg, &tcfg)
        .context("opening the learner's transport endpoint")?;
    tracing::info!(run = %p.run_id, transport = ?tcfg.kind, "learner up");
    if cfg.remote.is_some() || tcfg.kind == transport::TransportKind::Zenoh {
        // On the terminal (launch passes the learner's output through) and in the log.
        let join = format!(
            "actors on other machines may join: actor --connect {} --run-id {} --config <this run's config> --secret-file <a copy of {}> --run-dir <a local directory>",
            tcfg.zenoh_listen,
            p.run_id,
            p.run_dir.join(run_contract::process::SECRET_FILE).display()
        );
        println!("{join}");
        tracing::info!(endpoint = %tcfg.zenoh_listen, "{join}");
    }
    let stop = || interrupted.load(Ordering::SeqCst);
    let mut sched = learner::collect::run_scheduler(&cfg, &dataset);
    let opts = StageOptions {
        resume: args.resume,
        exit_after_checkpoint: args.exit_after_checkpoint,
    };
    let mut ctx = StageCtx {
        endpoint: endpoint.as_mut(),
        sched: &mut sched,
        cfg: &cfg,
        dataset: &dataset,
        run_dir: &p.run_dir,
        stop: &stop,
        opts: &opts,
        version: 0,
        next_task: 0,
        trajectories: Default::default(),
    };
    let result = run_stages(&mut ctx);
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

/// What the run has produced so far: the policies a final `[eval]` scores (label, checkpoint
/// directory), the random baseline and the metrics `final_metrics.json` gets.
#[derive(Default)]
struct Results {
    policies: Vec<(String, PathBuf)>,
    random: Option<CollectSummary>,
    final_metrics: Option<serde_json::Value>,
}

/// The configured stages in order: collect, IL, RL (from the IL policy or a checkpoint), eval.
fn run_stages(ctx: &mut StageCtx) -> Result<()> {
    let cfg = ctx.cfg;
    if let Some(c) = &cfg.collect {
        collect_stage(ctx, c)?;
    }
    let mut results = Results::default();
    let mut demos = None;
    // Where post-training starts: this run's IL policy, or a checkpoint (then the table says
    // "start").
    let init_checkpoint = (cfg.rl.as_ref().and_then(|rl| rl.init_checkpoint.as_ref()))
        .or(cfg.dagger.as_ref().and_then(|d| d.init_checkpoint.as_ref()));
    let start = if let Some(il) = &cfg.il {
        let (policy, il_demos) = il_stage(ctx, il, &mut results)?;
        demos = cfg.dagger.is_some().then_some(il_demos);
        Some((policy, true))
    } else if let Some(ckpt) = init_checkpoint {
        let device = cfg.run.device.device().autodiff();
        let (policy, _, meta) =
            learner::Checkpoint::load_with_config(ckpt, &run_policy(cfg, ctx.dataset)?, &device)
                .with_context(|| format!("loading the init_checkpoint {}", ckpt.display()))?;
        println!(
            "{} from {} (step {}, stage {:?})",
            if cfg.rl.is_some() { "RL" } else { "DAgger" },
            ckpt.display(),
            meta.run.step,
            meta.run.stage
        );
        results.policies.push(("start".into(), ckpt.to_path_buf()));
        Some((policy, false))
    } else {
        None
    };
    match (start, &cfg.rl, &cfg.dagger) {
        (Some((policy, from_il)), Some(rl), _) => {
            let labels = if from_il {
                ["IL", "IL+RL"]
            } else {
                ["start", "+RL"]
            };
            rl_stage(ctx, rl, policy, labels, &mut results)?;
        }
        (Some((policy, from_il)), None, Some(d)) => {
            let labels = if from_il {
                ["IL", "IL+DAgger"]
            } else {
                ["start", "+DAgger"]
            };
            dagger_stage(ctx, d, policy, demos, labels, &mut results)?;
        }
        _ => {}
    }
    if let Some(e) = &cfg.eval {
        if !e.checkpoints.is_empty() {
            results.policies = (e.checkpoints.iter().enumerate())
                .map(|(i, c)| (format!("#{}", i + 1), c.clone()))
                .collect();
        }
        let rows = run_eval(ctx, e, &results.policies)?;
        if let Some(m) = &mut results.final_metrics {
            let by_label: serde_json::Map<String, serde_json::Value> = rows
                .iter()
                .map(|(label, s)| Ok((label.clone(), serde_json::to_value(s)?)))
                .collect::<Result<_>>()?;
            m["eval"] = serde_json::json!({ "split": e.split, "policies": by_label });
        }
    }
    if let Some(m) = &results.final_metrics {
        write_json(ctx.run_dir, "final_metrics.json", m)?;
    }
    Ok(())
}

/// `[collect]`: a fixed policy on the first episodes of a split, `collect_summary.json`.
fn collect_stage(ctx: &mut StageCtx, c: &CollectSection) -> Result<()> {
    ctx.enter(TaskRange::Collect);
    let kind = match c.policy {
        CollectPolicy::Expert => PolicyKind::Expert,
        CollectPolicy::Random => PolicyKind::Random,
    };
    let (tasks, ids) = ctx.episode_tasks(TaskSpec {
        split: &c.split,
        episodes: c.episodes,
        kind,
        policy_version: 0,
        flags: 0,
    })?;
    tracing::info!(episodes = tasks.len(), split = %c.split, policy = ?c.policy, "collecting");
    let (records, summary) = ctx.run_tasks(tasks, &ids, "episodes.jsonl", &mut |_, _| {})?;
    let actors = learner::actor_stats::per_actor(&records, summary.seconds, &*ctx.endpoint);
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
    println!("actors: {}", learner::actor_stats::summary(&actors));
    let mut json = serde_json::to_value(&summary)?;
    json["actors"] = serde_json::to_value(&actors)?;
    write_json(ctx.run_dir, "collect_summary.json", &json)
}

/// `[il]`: trains, prints the table, writes `il_summary.json`; returns the IL policy and its
/// demonstrations.
fn il_stage(
    ctx: &mut StageCtx,
    il: &IlSection,
    results: &mut Results,
) -> Result<(Policy, Vec<learner::il::Demo>)> {
    let out = learner::il::run_il(ctx, il)?;
    let v = &out.last_val;
    let rnd = out.random.as_ref().map(|r| ("random", r));
    print_table(
        &format!("{} after IL ({} episodes)", il.val_split, v.episodes),
        rnd.into_iter().chain([("IL", v)]),
    );
    let summary =
        serde_json::json!({ "il": v, "random": out.random, "policy_version": out.version });
    write_json(ctx.run_dir, "il_summary.json", &summary)?;
    results.random = out.random;
    let ckpt = learner::Checkpoint::latest_of_stage(ctx.run_dir, Stage::Il)?
        .context("IL finished without a checkpoint")?;
    results.policies.push(("IL".into(), ckpt));
    Ok((out.policy, out.demos))
}

/// `[dagger]` from `policy`: trains, prints the table (start, end), records the final policy for
/// `[eval]` and the metrics for `final_metrics.json` (keys as RL's, `il` / `il_dagger` or
/// `start` / `dagger`, plus the rollouts' environment steps).
fn dagger_stage(
    ctx: &mut StageCtx,
    d: &DaggerSection,
    policy: Policy,
    demos: Option<Vec<learner::il::Demo>>,
    [from, to]: [&str; 2],
    results: &mut Results,
) -> Result<()> {
    let t0 = Instant::now();
    let r = learner::dagger::run_dagger(ctx, d, policy, demos)?;
    let (a, b) = (&r.first_val, &r.last_val);
    let title = format!(
        "{} {from} -> {to} ({} episodes, DAgger {:.0} s, {} env steps of rollouts)",
        d.val_split,
        b.episodes,
        t0.elapsed().as_secs_f64(),
        r.env_steps
    );
    let rnd = results.random.as_ref().map(|r| ("random", r));
    print_table(&title, rnd.into_iter().chain([(from, a), (to, b)]));
    let mut summary = if from == "IL" {
        serde_json::json!({ "il": a, "il_dagger": b, "random": results.random })
    } else {
        serde_json::json!({ "start": a, "dagger": b })
    };
    summary["dagger_env_steps"] = r.env_steps.into();
    results
        .policies
        .push((to.into(), ctx.run_dir.join(&r.final_checkpoint)));
    results.final_metrics = Some(summary);
    Ok(())
}

/// `[rl]` from `policy`: trains, prints the table (start, end, EMA, selected), records the
/// policies for `[eval]` and the metrics for `final_metrics.json`.
fn rl_stage(
    ctx: &mut StageCtx,
    rl: &RlSection,
    policy: Policy,
    [from, to]: [&str; 2],
    results: &mut Results,
) -> Result<()> {
    let t0 = Instant::now();
    let r = learner::rl::run_rl(ctx, rl, policy)?;
    let (a, b) = (&r.first_val, &r.last_val);
    let title = format!(
        "{} {from} -> {to} ({} episodes, RL {:.0} s)",
        rl.val_split,
        b.episodes,
        t0.elapsed().as_secs_f64()
    );
    let random = &results.random;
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
    let run_dir = ctx.run_dir;
    let start = results.policies.first().map(|(_, c)| c.clone());
    results
        .policies
        .push((to.into(), run_dir.join(&r.final_checkpoint)));
    if let Some(c) = &r.final_ema_checkpoint {
        results.policies.push((averaged, run_dir.join(c)));
    }
    if let Some(s) = &r.selected {
        let c = s.checkpoint.as_ref().map(|c| run_dir.join(c)).or(start);
        results.policies.extend(c.map(|c| (chosen, c)));
    }
    results.final_metrics = Some(summary);
    Ok(())
}

/// The run's `[policy]` with the dataset's vocabulary size: what the actors build, so a
/// checkpoint of another architecture is refused with both shapes named instead of the section
/// being ignored.
fn run_policy(cfg: &RunConfig, dataset: &Benchmark) -> Result<PolicyConfig> {
    let vocab = dataset.vocab().context("the dataset's vocabulary")?.len();
    Ok(cfg.policy_for_vocab(vocab))
}

/// The `[eval]` stage: each `(label, checkpoint)` greedily on the split through the actors as
/// the next policy versions, one table row each, and `eval_metrics.json` (label, checkpoint,
/// step, stage and metrics of each). Returns the labelled metrics.
fn run_eval(
    ctx: &mut StageCtx,
    e: &EvalSection,
    policies: &[(String, PathBuf)],
) -> Result<Vec<(String, CollectSummary)>> {
    ctx.enter(TaskRange::Eval);
    let device = ctx.cfg.run.device.device();
    let config = run_policy(ctx.cfg, ctx.dataset)?;
    let mut rows: Vec<(String, CollectSummary)> = Vec::new();
    let mut json: Vec<serde_json::Value> = Vec::new();
    for (i, (label, ckpt)) in policies.iter().enumerate() {
        // Greedy evaluation of one checkpoint is deterministic: a checkpoint listed twice
        // (IL+RL* is often the last iteration's) is loaded and scored once, its row repeated.
        let (summary, mut entry) = match policies[..i].iter().position(|(_, c)| c == ckpt) {
            Some(j) => (rows[j].1.clone(), json[j].clone()),
            None => {
                let (policy, _, meta) = learner::Checkpoint::load_with_config(
                    ckpt, &config, &device,
                )
                .with_context(|| format!("loading {label} for [eval]: {}", ckpt.display()))?;
                let summary = ctx.validate(&policy, &e.split, e.episodes)?;
                let entry = serde_json::json!({
                    "label": label,
                    "checkpoint": ckpt,
                    "step": meta.run.step,
                    "iteration": meta.run.iteration,
                    "stage": meta.run.stage,
                    "split": e.split,
                    "summary": summary,
                });
                (summary, entry)
            }
        };
        tracing::info!(%label, checkpoint = %ckpt.display(), sr = summary.sr, "evaluated");
        entry["label"] = label.as_str().into();
        json.push(entry);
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
    write_json(ctx.run_dir, "eval_metrics.json", &json)?;
    Ok(rows)
}

/// Writes `value` as pretty JSON to `<dir>/<name>`.
fn write_json(dir: &std::path::Path, name: &str, value: &impl serde::Serialize) -> Result<()> {
    let path = dir.join(name);
    std::fs::write(&path, serde_json::to_string_pretty(value)?)
        .with_context(|| format!("writing {}", path.display()))
}

/// Prints a metrics table: one row per `(policy, summary)`.
fn print_table<'a>(title: &str, rows: impl IntoIterator<Item = (&'a str, &'a CollectSummary)>) {
    println!("\n{title}:");
    println!(
        "  {:<10} {:>6} {:>6} {:>6} {:>6} {:>6}",
        "policy", "NE", "OSR", "SR", "SPL", "nDTW"
    );
    let mut notes = Vec::new();
    for (name, s) in rows {
        println!(
            "  {name:<10} {:>6.2} {:>6.3} {:>6.3} {:>6.3} {:>6.3}",
            s.ne, s.osr, s.sr, s.spl, s.ndtw
        );
        let note = learner::collect::episode_notes(s);
        if !note.is_empty() {
            notes.push(format!("{name}{note}"));
        }
    }
    for n in notes {
        println!("  ({n})");
    }
}
