//! `drive`: a robot for a policy server. It runs a dataset split's episodes in simcore by the
//! actors' rules (the run config's camera, motion, step budgets and metrics), asks a policy
//! server (`learner serve`) for every turn's actions, and writes the trajectories as the
//! dataset's submission file (R2R-CE JSON or RxR-CE JSON lines) with the metrics beside them. Against a greedy server it reproduces the
//! run's in-process evaluation of the same checkpoint, trajectory for trajectory.
//!
//! With `--env-server ADDR` it serves the simulator instead and an outside client relays each
//! frame to its policy and the policy's tokens back (`actor::env_server`;
//! `examples/policy_client.py --env` does it with `learner serve`); the episodes, their rules
//! and the files written are the same.
//!
//! ```text
//! learner serve runs/<run> &
//! drive --server http://127.0.0.1:8100 --config runs/<run>/config.toml --split val_unseen \
//!       --episodes 100 --out preds.json
//! simcore eval-predictions --dataset <dir> --split val_unseen --predictions preds.json
//! drive --env-server 127.0.0.1:8200 --config runs/<run>/config.toml --out preds.json &
//! python3 examples/policy_client.py --server http://127.0.0.1:8100 --env http://127.0.0.1:8200
//! ```

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;

use actor::env_server::{EnvInfo, EnvServer, Served};
use actor::remote::RemoteDriver;
use actor::runner::{EpisodeRules, run_episode};
use anyhow::{Context, Result, anyhow};
use clap::Parser;
use run_contract::RunConfig;
use simcore::benchmark::GtSource;
use simcore::metrics::{MetricsConfig, MetricsSummary};
use simcore::world::World;

/// Runs a split's episodes with the actions of a policy server, or serves them to a client
/// that relays a policy's actions (`--env-server`).
#[derive(Parser)]
#[command(
    name = "drive",
    version,
    after_help = run_contract::process::TOOL_EXIT_CODES
)]
struct Args {
    /// The policy server (`learner serve`)
    #[arg(long, default_value = "http://127.0.0.1:8100")]
    server: String,
    /// Serve the simulator on this address (port 0: any free one) to a client that answers
    /// each frame with a policy's tokens, instead of calling `--server`
    #[arg(long, value_name = "ADDR")]
    env_server: Option<String>,
    /// A run config (the dataset, camera, motion and step budgets)
    #[arg(long)]
    config: PathBuf,
    /// The split
    #[arg(long, default_value = "val_unseen")]
    split: String,
    /// The first this many episodes of the split (0: all)
    #[arg(long, default_value_t = 0)]
    episodes: usize,
    /// The predictions file to write, in the dataset's submission format (R2R-CE JSON, or
    /// RxR-CE JSON lines keyed by instruction id); metrics go beside it as `.metrics.json`
    #[arg(long)]
    out: PathBuf,
}

fn main() -> std::process::ExitCode {
    match run(Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> Result<()> {
    let cfg = RunConfig::load(&args.config).map_err(|e| anyhow!("{e}"))?;
    let dataset = cfg.dataset.open().context("opening the dataset")?;
    let split = dataset.split(&args.split)?;
    let loader = dataset.scenes.clone().loader(dataset.navmesh.clone());
    let agent = ureq::AgentBuilder::new().build();
    let base = args.server.trim_end_matches('/');
    let n = match args.episodes {
        0 => split.dataset.episodes.len(),
        n => n.min(split.dataset.episodes.len()),
    };
    let mut env = match &args.env_server {
        None => None,
        Some(addr) => {
            let info = EnvInfo {
                split: args.split.clone(),
                episodes: n,
                width: cfg.actor.camera.width,
                height: cfg.actor.camera.height,
            };
            let server = EnvServer::bind(addr, info).map_err(|e| anyhow!(e))?;
            // The first line says where (tests and scripts read it).
            println!(
                "serving the simulator for {} ({n} episodes) on http://{} (GET /v1/env)",
                args.split,
                server.addr()
            );
            std::io::stdout().flush()?;
            Some(server)
        }
    };
    let mut world: Option<(String, Arc<World>)> = None;
    let (mut predictions, mut metrics, mut latencies) = (BTreeMap::new(), Vec::new(), Vec::new());
    let t0 = std::time::Instant::now();
    for (index, episode) in split.dataset.episodes[..n].iter().enumerate() {
        if world.as_ref().is_none_or(|(id, _)| *id != episode.scene_id) {
            let w =
                loader(&episode.scene_id).with_context(|| format!("scene {}", episode.scene_id))?;
            world = Some((episode.scene_id.clone(), Arc::new(w)));
        }
        let w = &world.as_ref().expect("loaded above").1;
        let expert_gt;
        let gt = match split.gt.get(&episode.episode_id) {
            Some(g) => g,
            None if split.gt_source == GtSource::Dataset => {
                anyhow::bail!("episode {} has no ground truth", episode.episode_id)
            }
            None => {
                expert_gt =
                    simcore::evaluate::expert_gt(w, episode, &dataset.motion, &dataset.expert)?;
                &expert_gt
            }
        };
        let rules = EpisodeRules {
            // The budget the learner gives an evaluation task: the step limit, never the
            // reference path's length.
            budget: cfg.actor.eval_budget(),
            camera: &cfg.actor.camera,
            motion: &dataset.motion,
            metrics: MetricsConfig::default(),
        };
        let run = match env.as_mut() {
            Some(server) => server.serve(Served {
                index,
                episode,
                gt,
                world: w,
                rules,
            }),
            None => {
                let instruction = episode.instruction.unpadded_tokens();
                let mut driver =
                    RemoteDriver::open(&agent, base, &instruction).map_err(|e| anyhow!(e))?;
                let run = run_episode(w, episode, gt, &mut driver, &rules, |_| {});
                latencies.extend_from_slice(&driver.latencies);
                driver.close();
                run
            }
        }
        .map_err(|e| anyhow!("episode {}: {e}", episode.episode_id))?;
        predictions.insert(episode.episode_id.clone(), run.steps);
        metrics.push(run.metrics);
    }
    let wall = t0.elapsed().as_secs_f64();
    dataset.write_submission(&args.split, &args.out, &predictions)?;
    latencies.sort_by(f64::total_cmp);
    let pct = |q: f64| {
        let i = ((latencies.len() as f64 - 1.0) * q).round() as usize;
        latencies.get(i).map_or(0.0, |s| s * 1e3)
    };
    // A closed pipe (`drive … | head`) is not an error: output errors are ignored.
    let mut out = std::io::stdout().lock();
    if env.is_none() {
        let _ = writeln!(
            out,
            "{} turns in {wall:.1} s ({:.1} turns/s, simulation included); per turn p50 {:.2} ms, p99 {:.2} ms",
            latencies.len(),
            latencies.len() as f64 / wall.max(1e-9),
            pct(0.5),
            pct(0.99)
        );
    }
    let summary = MetricsSummary::mean(&metrics);
    let metrics_path = args.out.with_extension("metrics.json");
    std::fs::write(&metrics_path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("writing {}", metrics_path.display()))?;
    let _ = writeln!(
        out,
        "{} episodes of {}: SR {:.3} OSR {:.3} SPL {:.3} nDTW {:.3} NE {:.2}; {} and {}",
        summary.episodes,
        args.split,
        summary.success,
        summary.oracle_success,
        summary.spl,
        summary.ndtw,
        summary.distance_to_goal,
        args.out.display(),
        metrics_path.display()
    );
    Ok(())
}
