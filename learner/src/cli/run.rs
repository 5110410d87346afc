//! `learner run`: the learner process of a run (started by `launch`). It connects the transport,
//! runs the configured stages and tells the actors to shut down.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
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
    let mut sched = learner::collect::run_scheduler(&cfg);
    let mut result = Ok(());
    if let Some(c) = &cfg.collect {
        result = (|| -> Result<()> {
            let (tasks, ids) = collect_tasks(&cfg, &dataset, c)?;
            tracing::info!(episodes = tasks.len(), split = %c.split, policy = ?c.policy, "collecting");
            let (_, summary) = run_tasks(
                endpoint.as_mut(),
                &mut sched,
                &cfg,
                tasks,
                &ids,
                &p.run_dir,
                "episodes.jsonl",
                &mut |_, _| {},
                &stop,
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
            let path = p.run_dir.join("collect_summary.json");
            std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
                .with_context(|| format!("writing {}", path.display()))?;
            Ok(())
        })();
    }
    if result.is_ok()
        && let Some(il) = &cfg.il
    {
        result = (|| -> Result<()> {
            let out = learner::il::run_il(
                endpoint.as_mut(),
                &mut sched,
                &cfg,
                il,
                &dataset,
                &p.run_dir,
                &stop,
            )?;
            let v = &out.last_val;
            let random = out.random.as_ref().map(|r| ("random", r));
            print_table(
                &format!("{} after IL ({} episodes)", il.val_split, v.episodes),
                random.into_iter().chain([("IL", v)]),
            );
            let summary =
                serde_json::json!({ "il": v, "random": out.random, "policy_version": out.version });
            let path = p.run_dir.join("il_summary.json");
            std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
                .with_context(|| format!("writing {}", path.display()))?;
            if let Some(rl) = &cfg.rl {
                let t0 = std::time::Instant::now();
                let r = learner::rl::run_rl(
                    endpoint.as_mut(),
                    &mut sched,
                    &cfg,
                    rl,
                    &dataset,
                    out.policy,
                    out.version,
                    &p.run_dir,
                    &stop,
                )?;
                let (a, b) = (&r.first_val, &r.last_val);
                let title = format!(
                    "{} IL -> IL+RL ({} episodes, RL {:.0} s)",
                    rl.val_split,
                    b.episodes,
                    t0.elapsed().as_secs_f64()
                );
                print_table(&title, random.into_iter().chain([("IL", a), ("IL+RL", b)]));
                let summary = serde_json::json!({ "il": a, "il_rl": b, "random": out.random });
                let path = p.run_dir.join("final_metrics.json");
                std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            Ok(())
        })();
    }
    if result.is_ok()
        && cfg.il.is_none()
        && let Some(rl) = &cfg.rl
        && let Some(ckpt) = &rl.init_checkpoint
    {
        result = (|| -> Result<()> {
            let device = burn::prelude::Device::flex().autodiff();
            let (policy, _, meta) = learner::Checkpoint::load(ckpt, &device)
                .with_context(|| format!("loading rl.init_checkpoint {}", ckpt.display()))?;
            println!(
                "RL from {} (step {}, stage {:?})",
                ckpt.display(),
                meta.run.step,
                meta.run.stage
            );
            let t0 = std::time::Instant::now();
            let r = learner::rl::run_rl(
                endpoint.as_mut(),
                &mut sched,
                &cfg,
                rl,
                &dataset,
                policy,
                0,
                &p.run_dir,
                &stop,
            )?;
            let (a, b) = (&r.first_val, &r.last_val);
            let title = format!(
                "{} start -> RL ({} episodes, RL {:.0} s)",
                rl.val_split,
                b.episodes,
                t0.elapsed().as_secs_f64()
            );
            print_table(&title, [("start", a), ("+RL", b)]);
            let summary = serde_json::json!({ "start": a, "rl": b });
            let path = p.run_dir.join("final_metrics.json");
            std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
                .with_context(|| format!("writing {}", path.display()))?;
            Ok(())
        })();
    }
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

/// Prints a metrics table: one row per `(policy, summary)`.
fn print_table<'a>(
    title: &str,
    rows: impl IntoIterator<Item = (&'a str, &'a learner::collect::CollectSummary)>,
) {
    println!("\n{title}:");
    println!(
        "  {:<8} {:>6} {:>6} {:>6} {:>6} {:>6}",
        "policy", "NE", "OSR", "SR", "SPL", "nDTW"
    );
    for (name, s) in rows {
        println!(
            "  {name:<8} {:>6.2} {:>6.3} {:>6.3} {:>6.3} {:>6.3}",
            s.ne, s.osr, s.sr, s.spl, s.ndtw
        );
    }
}
