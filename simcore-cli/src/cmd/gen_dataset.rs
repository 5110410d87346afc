//! `simcore gen-dataset`: a VLN-CE-format dataset from a config, skipped when the files of the
//! same config are already there.

use std::path::PathBuf;

use anyhow::Result;
use simcore::datagen::DatasetConfig;

use super::progress_bar;

/// Arguments of `simcore gen-dataset`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset config (TOML), e.g. configs/dataset_quickstart.toml.
    #[arg(long)]
    config: PathBuf,
    /// Regenerate even when the files for this config exist.
    #[arg(long)]
    force: bool,
}

/// Generates (or finds) the dataset and prints its per-split counts.
pub fn run(args: Args) -> Result<()> {
    let cfg = DatasetConfig::load(&args.config)?;
    let total: u64 = cfg.splits.iter().map(|s| s.scenes as u64).sum();
    let pb = progress_bar(total, "scenes");
    let report = simcore::datagen::generate(&cfg, args.force, &|done, _| pb.set_position(done))?;
    pb.finish_and_clear();
    let verb = if report.cached {
        "already there (same config)"
    } else {
        "written"
    };
    println!("dataset {} {verb}: {}", cfg.name, cfg.out_dir.display());
    for (split, scenes, paths, episodes) in &report.splits {
        println!("  {split:<11} {scenes:>4} scenes {paths:>6} paths {episodes:>7} episodes");
    }
    println!("  vocabulary {} words", report.vocab_size);
    Ok(())
}
