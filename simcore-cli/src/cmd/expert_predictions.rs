//! `simcore expert-predictions`: the shortest-path expert's trajectories on a split, written
//! as an R2R-CE predictions file (a reference submission for `eval-predictions`).

use std::path::PathBuf;

use anyhow::Result;

use super::{dataset_config_of, read_split};

/// Arguments of `simcore expert-predictions`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset directory.
    #[arg(long)]
    dataset: PathBuf,
    /// Split name.
    #[arg(long, default_value = "val_unseen")]
    split: String,
    /// Directory that file scene ids are relative to.
    #[arg(long)]
    scenes_dir: Option<PathBuf>,
    /// Output JSON.
    #[arg(long)]
    out: PathBuf,
}

/// Rolls the expert out on every episode of the split and writes the predictions.
pub fn run(args: Args) -> Result<()> {
    let (ds, _) = read_split(&args.dataset, &args.split)?;
    let cfg = dataset_config_of(&args.dataset)?;
    let source = cfg.scene_source(args.scenes_dir);
    let worlds = simcore::evaluate::load_worlds(&ds.episodes, &source, &cfg.navmesh)?;
    let preds = simcore::evaluate::expert_predictions(&ds, &worlds, &cfg.motion, &cfg.expert);
    simcore::dataset::write_predictions(&args.out, &preds)?;
    println!(
        "wrote the expert's predictions for {} episodes to {}",
        preds.len(),
        args.out.display()
    );
    Ok(())
}
