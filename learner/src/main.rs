//! The `learner` binary: training-side tools. Each area is one subcommand with its own
//! sub-enum in [`cli`]; add `train`, `eval`, … as further [`Command`] variants.
//!
//! ```text
//! learner checkpoint list <run-dir>
//! learner checkpoint inspect <ckpt-dir>
//! learner checkpoint verify <ckpt-dir>
//! learner checkpoint export <ckpt-dir> --out model.safetensors
//! learner checkpoint diff <ckpt-a> <ckpt-b>
//! learner compare <run>/val_0005.jsonl <run>/val_0116.jsonl   # paired bootstrap of metrics
//! learner study studies/post_training.toml   # arms × seeds, then the table and chart
//! learner serve runs/<run>   # its latest checkpoint over HTTP on 127.0.0.1:8100
//! learner run --config <run>/config.toml --run-dir <run> --run-id <id>   # started by launch
//! ```

// burn allocates per tensor op; mimalloc keeps freed buffers instead of unmapping them.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::process::ExitCode;

use std::io::Write;

use clap::{Parser, Subcommand};

mod cli {
    //! Subcommand implementations of the `learner` binary.
    pub mod checkpoint;
    pub mod compare;
    pub mod run;
    pub mod serve;
    pub mod study;
}

/// Training-side tools for activevln-rs
#[derive(Debug, Parser)]
#[command(
    name = "learner",
    version,
    after_help = run_contract::process::TOOL_EXIT_CODES
)]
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
    /// Compare two evaluations of the same episodes: each metric's difference with its paired
    /// bootstrap standard error and 95% interval
    Compare(cli::compare::CompareArgs),
    /// Run the learner process of a run (started by `launch`)
    Run(cli::run::RunArgs),
    /// Serve a checkpoint's policy over HTTP: open an episode with an instruction, send a
    /// frame per turn, get the action chunk
    Serve(cli::serve::ServeArgs),
    /// Run a study (arms × seeds of run configs), skipping finished runs and resuming
    /// interrupted ones, and write its table and chart
    Study(cli::study::StudyArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let result = match cli.command {
        Command::Checkpoint(cmd) => cli::checkpoint::run(cmd, &mut out),
        Command::Compare(args) => cli::compare::run(args, &mut out),
        Command::Study(args) => cli::study::run(args, &mut out),
        Command::Serve(args) => {
            run_contract::process::init_tracing();
            cli::serve::run(args, &mut out)
        }
        Command::Run(args) => {
            run_contract::process::init_tracing();
            cli::run::run(args)
        }
    }
    .and_then(|code| {
        out.flush()?;
        Ok(code)
    });
    match result {
        Ok(code) => code,
        // A closed pipe (`learner … | head`) is not an error.
        Err(e) if is_broken_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            drop(out);
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}
