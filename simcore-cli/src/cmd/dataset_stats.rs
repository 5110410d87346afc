//! `simcore dataset-stats`: per split, the episode, path, scene and vocabulary counts and the
//! distributions of geodesic path length, expert actions and instruction words.

use std::collections::BTreeSet;
use std::fmt::Write;
use std::path::PathBuf;

use anyhow::{Result, bail};
use simcore::benchmark::{Benchmark, GtSource};
use simcore::frame::UpAxisChoice;

/// Arguments of `simcore dataset-stats`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset directory: simcore's, R2R_VLNCE_v1-3[_preprocessed] or RxR_VLNCE_v0.
    #[arg(long)]
    dataset: PathBuf,
    /// Directory file scene ids are relative to (habitat's SCENES_DIR).
    #[arg(long)]
    scenes_dir: Option<PathBuf>,
    /// Up axis of the scene files: auto, y or z.
    #[arg(long, default_value_t = UpAxisChoice::Auto)]
    up_axis: UpAxisChoice,
    /// Skip loading the scenes (no navmesh check of starts and goals).
    #[arg(long)]
    no_scenes: bool,
}

/// Prints the statistics of every split found.
pub fn run(args: Args) -> Result<()> {
    let b = Benchmark::open(&args.dataset, args.scenes_dir.clone(), args.up_axis)?;
    print!("{}", dataset_stats(&b, !args.no_scenes)?);
    Ok(())
}

/// Counts and distributions of every split of `b`; with `check_scenes`, every episode whose
/// start or goal is off the navmesh or unreachable is named.
fn dataset_stats(b: &Benchmark, check_scenes: bool) -> Result<String> {
    let mut out = String::new();
    let splits = b.present_splits();
    if splits.is_empty() {
        bail!("{}: no split files", b.dir.display());
    }
    writeln!(out, "{}: layout {:?}", b.dir.display(), b.layout)?;
    for split in splits {
        let data = b.split(split)?;
        let ds = &data.dataset;
        let scenes: BTreeSet<_> = ds.episodes.iter().map(|e| &e.scene_id).collect();
        let paths: BTreeSet<_> = ds.episodes.iter().map(|e| &e.trajectory_id).collect();
        writeln!(
            out,
            "{split}: {} episodes, {} paths, {} scenes, vocabulary {} words, ground truth: {}",
            ds.episodes.len(),
            paths.len(),
            scenes.len(),
            ds.instruction_vocab.len(),
            match data.gt_source {
                GtSource::Dataset => "dataset file",
                GtSource::Expert => "none (simcore's expert stands in)",
            }
        )?;
        let mut geo: Vec<f64> = ds
            .episodes
            .iter()
            .map(|e| e.info.geodesic_distance)
            .collect();
        let mut steps: Vec<f64> = ds
            .episodes
            .iter()
            .filter_map(|e| data.gt.get(&e.episode_id))
            .map(|g| g.actions.len() as f64)
            .collect();
        let mut words: Vec<f64> = ds
            .episodes
            .iter()
            .map(|e| simcore::dataset::split_words(&e.instruction.instruction_text).len() as f64)
            .collect();
        writeln!(out, "  geodesic path length (m)  {}", stats(&mut geo))?;
        if steps.is_empty() {
            writeln!(
                out,
                "  expert actions |tau*|     n/a (no ground-truth file)"
            )?;
        } else {
            writeln!(out, "  expert actions |tau*|     {}", stats(&mut steps))?;
        }
        writeln!(out, "  instruction words         {}", stats(&mut words))?;
        let plain = ds
            .episodes
            .iter()
            .filter(|e| !simcore::instruction::names_landmark(&e.instruction.instruction_text))
            .count();
        writeln!(
            out,
            "  instructions naming no landmark (directions and distances only): {plain} of {}",
            ds.episodes.len()
        )?;
        if check_scenes {
            write_reachability(&mut out, b, ds)?;
        }
    }
    Ok(out)
}

/// The navmesh check of one split: how many episodes are fine, and each one that is not.
fn write_reachability(
    out: &mut String,
    b: &Benchmark,
    ds: &simcore::dataset::EpisodeDataset,
) -> Result<()> {
    let worlds = simcore::evaluate::load_worlds(&ds.episodes, &b.scenes, &b.navmesh)?;
    // Every scene was loaded, so there is one entry per episode, in order.
    let all = simcore::evaluate::reachability(&ds.episodes, &worlds);
    let bad: Vec<String> = all.iter().filter_map(|r| r.problem()).collect();
    writeln!(
        out,
        "  on the navmesh and reachable: {} of {}",
        ds.episodes.len() - bad.len(),
        ds.episodes.len()
    )?;
    for problem in &bad {
        writeln!(out, "    {problem}")?;
    }
    // The dataset's own `info.geodesic_distance` (habitat's navmesh, for released files) against
    // simcore's geodesic on the same start and goal.
    let rel: Vec<f64> = ds
        .episodes
        .iter()
        .zip(&all)
        .filter(|(e, r)| e.info.geodesic_distance > 0.5 && r.geodesic.is_finite())
        .map(|(e, r)| (r.geodesic as f64 / e.info.geodesic_distance - 1.0) * 100.0)
        .collect();
    if !rel.is_empty() {
        let mut abs: Vec<f64> = rel.iter().map(|r| r.abs()).collect();
        writeln!(
            out,
            "  simcore's geodesic vs info.geodesic_distance (%): |diff| {}; most under {:.2}",
            stats(&mut abs),
            rel.iter().copied().fold(f64::INFINITY, f64::min)
        )?;
    }
    Ok(())
}

/// Mean, min, quartiles and max of `v` (sorted in place) on one line.
fn stats(v: &mut [f64]) -> String {
    v.sort_by(f64::total_cmp);
    let n = v.len().max(1);
    let mean = v.iter().sum::<f64>() / n as f64;
    let q = |f: f64| {
        v.get(((v.len() as f64 - 1.0) * f).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    format!(
        "mean {mean:6.2}  min {:6.2}  p25 {:6.2}  median {:6.2}  p75 {:6.2}  max {:6.2}",
        q(0.0),
        q(0.25),
        q(0.5),
        q(0.75),
        q(1.0)
    )
}
