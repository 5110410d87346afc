//! `simcore eval-predictions`: R2R-CE predictions (`{episode_id: [{position, heading, stop}]}`)
//! or RxR-CE leaderboard predictions (JSON lines `{instruction_id, path}`, told by the `.jsonl`
//! extension) scored against a dataset split with the VLN-CE metrics (NE, OSR, SR, SPL, nDTW,
//! SDTW, path length), printed and optionally written per episode as JSON. Every entry of every
//! trajectory is checked (one action's motion from the last, on the navmesh) and the first
//! violation refused by episode and step. Episodes off the navmesh or unreachable are named;
//! splits without ground truth score nDTW against simcore's expert and say so.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result};
use simcore::dataset::PredictionStep;
use simcore::evaluate::{Evaluation, Scoring};
use simcore::metrics::{DtwMode, MetricsConfig};

use super::SplitArgs;

/// Arguments of `simcore eval-predictions`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    split: SplitArgs,
    /// Predictions: R2R-CE JSON (`{episode_id: [{position, heading, stop}, ...]}`) or RxR-CE
    /// JSON lines (`.jsonl`: `{"instruction_id", "path"}`).
    #[arg(long)]
    predictions: PathBuf,
    /// Use VLN-CE's approximate fastdtw (radius 1) for nDTW instead of exact DTW.
    #[arg(long)]
    fastdtw: bool,
    /// Write per-episode metrics and means here as JSON.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Scores the predictions, prints the means and writes the JSON if asked.
pub fn run(args: Args) -> Result<()> {
    let (b, split) = args.split.read()?;
    let ds = &split.dataset;
    let preds = read_any_predictions(&args.predictions, ds)?;
    let (worlds, unreachable) = super::worlds_checked(&b, &ds.episodes)?;
    let mcfg = MetricsConfig {
        dtw_mode: if args.fastdtw {
            DtwMode::VLNCE
        } else {
            DtwMode::Exact
        },
        ..Default::default()
    };
    let scoring = Scoring {
        worlds: &worlds,
        metrics: mcfg,
        motion: &b.motion,
        fallback: Some(&b.expert),
    };
    let ev = simcore::evaluate::evaluate(ds, &split.gt, &preds, &args.predictions, &scoring)?;
    if !unreachable.is_empty() {
        println!(
            "  {} episodes start or end off the navmesh or cannot reach the goal (named above)",
            unreachable.len()
        );
    }
    print_summary(&args, &ev);
    if let Some(path) = &args.out {
        let text = serde_json::to_string_pretty(&ev).context("encoding results")?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// R2R-CE predictions, or RxR-CE JSON lines mapped from instruction ids to episode ids.
fn read_any_predictions(
    path: &std::path::Path,
    ds: &simcore::dataset::EpisodeDataset,
) -> Result<BTreeMap<String, Vec<PredictionStep>>> {
    if path.extension().is_none_or(|e| e != "jsonl") {
        return Ok(simcore::dataset::read_predictions(path)?);
    }
    let by_instruction: BTreeMap<&str, &str> = ds
        .episodes
        .iter()
        .filter_map(|e| {
            Some((
                e.instruction.instruction_id.as_deref()?,
                e.episode_id.as_str(),
            ))
        })
        .collect();
    let mut out = BTreeMap::new();
    for (iid, positions) in simcore::dataset::read_rxr_predictions(path)? {
        let eid = by_instruction.get(iid.as_str()).with_context(|| {
            format!(
                "{}: instruction_id {iid:?} is not in the split",
                path.display()
            )
        })?;
        out.insert(
            eid.to_string(),
            simcore::dataset::steps_of_rxr_path(&positions),
        );
    }
    Ok(out)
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
    // NE over no finite distance is not 0: print it as unreachable.
    let ne = if s.episodes > 0 && s.distance_to_goal_infinite == s.episodes {
        "inf".to_string()
    } else {
        format!("{:.2}", s.distance_to_goal)
    };
    println!(
        "  {:>6} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>7.2} {:>6.1}",
        ne, s.oracle_success, s.success, s.spl, s.ndtw, s.sdtw, s.path_length, s.steps_taken
    );
    if s.distance_to_goal_infinite > 0 {
        println!(
            "  ({} episodes ended where the goal is unreachable; NE averages the others)",
            s.distance_to_goal_infinite
        );
    }
}
