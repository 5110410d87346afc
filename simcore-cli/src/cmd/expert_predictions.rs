//! `simcore expert-predictions`: the shortest-path expert's trajectories on a split, written
//! as an R2R-CE predictions file (a reference submission for `eval-predictions`).

use std::path::PathBuf;

use anyhow::Result;

use super::SplitArgs;

/// Arguments of `simcore expert-predictions`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    split: SplitArgs,
    /// Directory that file scene ids are relative to.
    #[arg(long)]
    scenes_dir: Option<PathBuf>,
    /// Output JSON.
    #[arg(long)]
    out: PathBuf,
}

/// Rolls the expert out on every episode of the split and writes the predictions.
pub fn run(args: Args) -> Result<()> {
    let (ds, _, cfg) = args.split.read()?;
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
