//! The `simcore` command line: generate scenes, render observations and top-down maps, generate
//! and inspect VLN-CE datasets, score predictions, draw episodes and benchmark the simulator.
//!
//! This file is the clap parser and the dispatch only; each subcommand lives in `cmd/`, with its
//! arguments beside the code that uses them. The simulator itself is the `simcore` library.

mod bench;
mod cmd;
mod scan_fixture;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "simcore",
    version,
    about = "The activevln-rs continuous VLN simulator",
    // run-contract's TOOL_EXIT_CODES (simcore-cli does not depend on it).
    after_help = "Exit codes:\n  0    done\n  1    failed (the error and its causes are printed, one line)\n  2    the command line is invalid"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// The variants' doc comments are the subcommands' help texts.
#[derive(Subcommand)]
enum Command {
    /// Generate procedural apartments of a split and write them as .glb files.
    GenScenes(cmd::gen_scenes::Args),
    /// Render the forward view from a pose to PNG.
    Render(cmd::render::Args),
    /// Draw a top-down map of a scene with paths.
    Topdown(cmd::topdown::Args),
    /// Generate a VLN-CE-format dataset from a config (skipped when the same config's files exist).
    GenDataset(cmd::gen_dataset::Args),
    /// Print counts and distributions of a dataset's splits.
    DatasetStats(cmd::dataset_stats::Args),
    /// Write the expert's trajectories on a split as R2R-CE predictions.
    ExpertPredictions(cmd::expert_predictions::Args),
    /// Score R2R-CE predictions against a dataset split with the VLN-CE metrics.
    EvalPredictions(cmd::eval_predictions::Args),
    /// Draw one episode: a top-down map with its reference path and the expert's trajectory,
    /// and a strip of the RGB frames the expert sees.
    EpisodeFigure(cmd::episode_figure::Args),
    /// Measure render, motion and geodesic throughput on generated apartments or mesh files.
    Bench(cmd::bench::Args),
    /// Write a deterministic scan-like mesh (tessellated apartment, vertex colours,
    /// double-sided) for benchmarking on real-size meshes.
    MakeScanFixture(cmd::make_scan_fixture::Args),
    /// Measure our geodesic distances against exact shortest paths on the same cells.
    BenchGeodesic(cmd::bench_geodesic::Args),
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        // One line naming every cause, never a backtrace: these are the user's files and flags.
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::GenScenes(args) => cmd::gen_scenes::run(args),
        Command::Render(args) => cmd::render::run(args),
        Command::Topdown(args) => cmd::topdown::run(args),
        Command::GenDataset(args) => cmd::gen_dataset::run(args),
        Command::DatasetStats(args) => cmd::dataset_stats::run(args),
        Command::ExpertPredictions(args) => cmd::expert_predictions::run(args),
        Command::EvalPredictions(args) => cmd::eval_predictions::run(args),
        Command::EpisodeFigure(args) => cmd::episode_figure::run(args),
        Command::Bench(args) => cmd::bench::run(args),
        Command::MakeScanFixture(args) => cmd::make_scan_fixture::run(args),
        Command::BenchGeodesic(args) => cmd::bench_geodesic::run(args),
    }
}
