//! `simcore eval-predictions`: R2R-CE predictions scored against a dataset split with the
//! VLN-CE metrics (NE, OSR, SR, SPL, nDTW, SDTW, path length), printed and optionally written
//! per episode as JSON.

use std::path::PathBuf;

use anyhow::{Context, Result};
use simcore::evaluate::Evaluation;
use simcore::metrics::{DtwMode, MetricsConfig};

use super::SplitArgs;

/// Arguments of `simcore eval-predictions`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    split: SplitArgs,
    /// Predictions JSON (`{episode_id: [{position, heading, stop}, ...]}`).
    #[arg(long)]
    predictions: PathBuf,
    /// Directory that file scene ids are relative to.
    #[arg(long)]
    scenes_dir: Option<PathBuf>,
    /// Use VLN-CE's approximate fastdtw (radius 1) for nDTW instead of exact DTW.
    #[arg(long)]
    fastdtw: bool,
    /// Write per-episode metrics and means here as JSON.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Scores the predictions, prints the means and writes the JSON if asked.
pub fn run(args: Args) -> Result<()> {
    let (ds, gt, cfg) = args.split.read()?;
    let preds = simcore::dataset::read_predictions(&args.predictions)?;
    let source = cfg.scene_source(args.scenes_dir.clone());
    let worlds = simcore::evaluate::load_worlds(&ds.episodes, &source, &cfg.navmesh)?;
    let mcfg = MetricsConfig {
        dtw_mode: if args.fastdtw {
            DtwMode::VLNCE
        } else {
            DtwMode::Exact
        },
        ..Default::default()
    };
    let ev = simcore::evaluate::evaluate(&ds, &gt, &preds, &args.predictions, &worlds, mcfg)?;
    print_summary(&args, &ev);
    if let Some(path) = &args.out {
        let text = serde_json::to_string_pretty(&ev).context("encoding results")?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// The table of means, in the README's layout.
fn print_summary(args: &Args, ev: &Evaluation) {
    let s = &ev.summary;
    println!(
        "{}: {} episodes, nDTW by {}",
        args.split.split,
        s.episodes,
        if args.fastdtw {
            "fastdtw (radius 1)"
        } else {
            "exact DTW"
        }
    );
    println!(
        "  {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>7} {:>6}",
        "NE", "OSR", "SR", "SPL", "nDTW", "SDTW", "PL", "steps"
    );
    println!(
        "  {:>6.2} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>7.2} {:>6.1}",
        s.distance_to_goal,
        s.oracle_success,
        s.success,
        s.spl,
        s.ndtw,
        s.sdtw,
        s.path_length,
        s.steps_taken
    );
    if s.distance_to_goal_infinite > 0 {
        println!(
            "  ({} episodes ended where the goal is unreachable; NE averages the others)",
            s.distance_to_goal_infinite
        );
    }
}
