//! `bench`: the rollout plane's throughput benchmarks as one command. `bench rollout` runs
//! the uniform-random policy through `launch` with 1 and 2 actors and prints env steps/s and
//! the scaling; `bench rollout --ablate` is the paper's efficiency table (mean rollout seconds
//! per GRPO iteration for the full system and with dynamic early stopping, scene preloading
//! and scene caching each turned off); `bench transport` runs the transport benchmark binary.
//! Every figure it prints is measured in that run.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "bench", version, about = "activevln-rs throughput benchmarks")]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// End-to-end env steps/s with 1 and 2 actors, or the RL efficiency ablation.
    Rollout {
        /// Base config of the throughput run (a `[collect]` stage).
        #[arg(long, default_value = "configs/bench_rollout.toml")]
        config: PathBuf,
        /// Actor counts to compare.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        actors: Vec<u32>,
        /// Run the efficiency ablation instead (needs --init-checkpoint).
        #[arg(long)]
        ablate: bool,
        /// IL checkpoint the ablation's GRPO starts from.
        #[arg(long)]
        init_checkpoint: Option<PathBuf>,
        /// GRPO iterations per ablation variant.
        #[arg(long, default_value_t = 25)]
        iterations: u64,
        /// Where the runs go.
        #[arg(long, default_value = "runs/bench")]
        out: PathBuf,
    },
    /// iceoryx2 vs HTTP turn-record throughput, round trip and snapshot publish
    /// (arguments go to `bench_transport`).
    Transport {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
}

fn main() -> Result<()> {
    match Args::parse().cmd {
        Cmd::Rollout {
            config,
            actors,
            ablate: false,
            out,
            ..
        } => throughput(&config, &actors, &out),
        Cmd::Rollout {
            ablate: true,
            init_checkpoint,
            iterations,
            out,
            ..
        } => {
            let ckpt =
                init_checkpoint.context("--ablate needs --init-checkpoint <IL checkpoint dir>")?;
            ablate(&ckpt, iterations, &out)
        }
        Cmd::Transport { args } => {
            let status = Command::new(sibling("bench_transport")?)
                .args(&args)
                .status()
                .context("starting bench_transport")?;
            if !status.success() {
                bail!("bench_transport failed: {status}");
            }
            Ok(())
        }
    }
}

/// A binary next to this one (cargo puts the workspace's binaries in one directory).
fn sibling(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the bench binary")?;
    let path = exe.with_file_name(name);
    if !path.exists() {
        bail!(
            "{} not found; build the workspace first (cargo build --release --workspace)",
            path.display()
        );
    }
    Ok(path)
}

/// Runs `launch` on `config` in `run_dir` (replaced), failing with its output's tail.
fn launch(config: &Path, run_dir: &Path, extra: &[&str]) -> Result<()> {
    if run_dir.exists() {
        std::fs::remove_dir_all(run_dir)
            .with_context(|| format!("clearing {}", run_dir.display()))?;
    }
    let out = Command::new(sibling("launch")?)
        .arg("--config")
        .arg(config)
        .arg("--run-dir")
        .arg(run_dir)
        .args(extra)
        .output()
        .context("starting launch")?;
    let log = run_dir.with_extension("out");
    std::fs::write(
        &log,
        [out.stdout.as_slice(), out.stderr.as_slice()].concat(),
    )
    .with_context(|| format!("writing {}", log.display()))?;
    if !out.status.success() {
        let text = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = text.lines().rev().take(15).collect();
        bail!(
            "launch {} failed ({}):\n{}",
            config.display(),
            out.status,
            tail.into_iter().rev().collect::<Vec<_>>().join("\n")
        );
    }
    Ok(())
}

fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

fn throughput(config: &Path, actors: &[u32], out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut rates = Vec::new();
    for &n in actors {
        let dir = out.join(format!("rollout-{n}-actors"));
        launch(config, &dir, &["--actors", &n.to_string()])?;
        let s = read_json(&dir.join("collect_summary.json"))?;
        let rate = s["env_steps_per_s"]
            .as_f64()
            .context("collect_summary.json has no env_steps_per_s")?;
        println!(
            "{n} actor(s): {rate:>9.0} env steps/s ({} episodes, {} steps, {:.2} s)",
            s["episodes"],
            s["env_steps"],
            s["seconds"].as_f64().unwrap_or(0.0)
        );
        rates.push((n, rate));
    }
    if let (Some(first), Some(last)) = (rates.first(), rates.last())
        && rates.len() > 1
    {
        println!(
            "scaling {} -> {} actors: {:.2}x",
            first.0,
            last.0,
            last.1 / first.1
        );
    }
    Ok(())
}

/// The ablation's variants: name and `[actor]` settings.
const VARIANTS: [(&str, bool, bool, bool); 4] = [
    ("full", true, true, true),
    ("no_early_stop", false, true, true),
    ("no_preload", true, false, true),
    ("no_cache", true, false, false),
];

fn ablate(ckpt: &Path, iterations: u64, out: &Path) -> Result<()> {
    if !ckpt.join("meta.json").exists() {
        bail!(
            "{} is not a checkpoint directory (no meta.json)",
            ckpt.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut means = Vec::new();
    for (name, early_stop, preload, scene_cache) in VARIANTS {
        let cfg = format!(
            "[run]\nname = \"ablate-{name}\"\nactors = 2\n\n[dataset]\nconfig = \"configs/dataset_quickstart.toml\"\n\n\
             [policy]\nmax_instruction_len = 96\n\n\
             [actor]\nearly_stop = {early_stop}\npreload = {preload}\nscene_cache = {scene_cache}\n\n\
             [rl]\niterations = {iterations}\nval_every = {iterations}\nval_episodes = 10\ninit_checkpoint = {ckpt:?}\n\n\
             [rl.grpo]\nlr = 3e-4\n",
            ckpt = ckpt.display().to_string()
        );
        let path = out.join(format!("ablate-{name}.toml"));
        std::fs::write(&path, cfg).with_context(|| format!("writing {}", path.display()))?;
        let dir = out.join(format!("ablate-{name}"));
        launch(&path, &dir, &[])?;
        let log = dir.join("rl_log.jsonl");
        let text =
            std::fs::read_to_string(&log).with_context(|| format!("reading {}", log.display()))?;
        let secs: Vec<f64> = text
            .lines()
            .map(|l| {
                serde_json::from_str::<serde_json::Value>(l)
                    .ok()
                    .and_then(|v| v["seconds_rollout"].as_f64())
                    .with_context(|| format!("{}: a line without seconds_rollout", log.display()))
            })
            .collect::<Result<_>>()?;
        let mean = secs.iter().sum::<f64>() / secs.len().max(1) as f64;
        println!(
            "{name:<14} {mean:7.3} s / iteration ({} iterations)",
            secs.len()
        );
        means.push((name, mean));
    }
    let full = means[0].1;
    println!("mean rollout seconds per RL iteration (2 actors, 8 prompts x 4 rollouts):");
    for (name, mean) in &means {
        println!(
            "  {name:<14} {mean:7.3} s  ({:+.1}% vs full)",
            (mean / full - 1.0) * 100.0
        );
    }
    Ok(())
}
