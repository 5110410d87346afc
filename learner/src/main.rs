//! The `learner` binary: training-side tools. Each area is one subcommand with its own
//! sub-enum in [`cli`]; add `train`, `eval`, … as further [`Command`] variants.
//!
//! ```text
//! learner checkpoint list <run-dir>
//! learner checkpoint inspect <ckpt-dir>
//! learner checkpoint verify <ckpt-dir>
//! learner checkpoint export <ckpt-dir> --out model.safetensors
//! learner checkpoint diff <ckpt-a> <ckpt-b>
//! ```

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cli {
    //! Subcommand implementations of the `learner` binary.
    pub mod checkpoint;
}

/// Training-side tools for activevln-rs
#[derive(Debug, Parser)]
#[command(name = "learner", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Top-level subcommands; one variant per area.
#[derive(Debug, Subcommand)]
enum Command {
    /// List, inspect, verify, export and compare checkpoints
    #[command(subcommand)]
    Checkpoint(cli::checkpoint::CheckpointCommand),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Checkpoint(cmd) => cli::checkpoint::run(cmd),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
