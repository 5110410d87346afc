//! `simcore expert-predictions`: the shortest-path expert's trajectories on a split, written
//! as an R2R-CE predictions file, or as RxR-CE's leaderboard JSON lines when the output ends in
//! `.jsonl` (a reference submission for `eval-predictions`).

use std::path::PathBuf;

use anyhow::{Context, Result};

use super::SplitArgs;

/// Arguments of `simcore expert-predictions`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    split: SplitArgs,
    /// Output: R2R-CE JSON, or RxR-CE JSON lines (`{instruction_id, path}`) for `.jsonl`.
    #[arg(long)]
    out: PathBuf,
}

/// Rolls the expert out on every episode of the split and writes the predictions.
pub fn run(args: Args) -> Result<()> {
    let (b, split) = args.split.read()?;
    let (worlds, _) = super::worlds_checked(&b, &split.dataset.episodes)?;
    let preds =
        simcore::evaluate::expert_predictions(&split.dataset, &worlds, &b.motion, &b.expert);
    if args.out.extension().is_some_and(|e| e == "jsonl") {
        let mut rxr = std::collections::BTreeMap::new();
        for e in &split.dataset.episodes {
            let id = e.instruction.instruction_id.clone().with_context(|| {
                format!(
                    "episode {:?} has no instruction_id: RxR's JSON lines need RxR episodes",
                    e.episode_id
                )
            })?;
            let path: Vec<_> = preds[&e.episode_id].iter().map(|s| s.position).collect();
            rxr.insert(id, path);
        }
        simcore::dataset::write_rxr_predictions(&args.out, &rxr)?;
    } else {
        simcore::dataset::write_predictions(&args.out, &preds)?;
    }
    println!(
        "wrote the expert's predictions for {} episodes to {}",
        preds.len(),
        args.out.display()
    );
    Ok(())
}
