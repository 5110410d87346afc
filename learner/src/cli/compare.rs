//! `learner compare A.jsonl B.jsonl`: two evaluations of the same episodes (IL against IL+RL,
//! say) side by side, each metric's difference with its paired bootstrap standard error and 95%
//! interval.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use learner::compare::{compare, read_episodes};

/// `learner compare` arguments.
#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Episode records of the first evaluation (a run's `val_*.jsonl`)
    a: PathBuf,
    /// Episode records of the second evaluation, over the same episodes
    b: PathBuf,
    /// Bootstrap resamples of the episodes
    #[arg(long, default_value_t = 10_000)]
    resamples: usize,
    /// Seed of the resampling
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Prints the comparison table.
pub fn run(args: CompareArgs, out: &mut impl Write) -> Result<ExitCode> {
    let a = read_episodes(&args.a)?;
    let b = read_episodes(&args.b)?;
    let (na, nb) = (args.a.display().to_string(), args.b.display().to_string());
    let rows = compare(&a, &b, (&na, &nb), args.resamples, args.seed)?;
    writeln!(out, "A: {na}\nB: {nb}")?;
    writeln!(
        out,
        "{} paired episodes, {} bootstrap resamples (seed {})",
        a.len(),
        args.resamples,
        args.seed
    )?;
    writeln!(
        out,
        "  metric       A        B    B - A       SE   95% interval"
    )?;
    for r in rows {
        writeln!(
            out,
            "  {:<6} {:>7.3}  {:>7.3}  {:>+7.3}  {:>7.3}   [{:+.3}, {:+.3}]",
            r.name, r.a, r.b, r.diff, r.se, r.ci95.0, r.ci95.1
        )?;
    }
    Ok(ExitCode::SUCCESS)
}
