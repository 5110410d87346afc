//! `simcore dataset-stats`: per split, the episode, path, scene and vocabulary counts and the
//! distributions of geodesic path length, expert actions and instruction words.

use std::collections::BTreeSet;
use std::fmt::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use simcore::datagen::split_files;

use super::read_split;

/// Arguments of `simcore dataset-stats`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset directory (holding `<split>/<split>.json.gz`).
    #[arg(long)]
    dataset: PathBuf,
}

/// Prints the statistics of every split found.
pub fn run(args: Args) -> Result<()> {
    print!("{}", dataset_stats(&args.dataset)?);
    Ok(())
}

/// Counts and distributions of every split found under `dir`.
fn dataset_stats(dir: &Path) -> Result<String> {
    let mut out = String::new();
    let splits = find_splits(dir)?;
    for split in &splits {
        let (ds, gt) = read_split(dir, split)?;
        let scenes: BTreeSet<_> = ds.episodes.iter().map(|e| &e.scene_id).collect();
        let paths: BTreeSet<_> = ds.episodes.iter().map(|e| &e.trajectory_id).collect();
        writeln!(
            out,
            "{split}: {} episodes, {} paths, {} scenes, vocabulary {} words",
            ds.episodes.len(),
            paths.len(),
            scenes.len(),
            ds.instruction_vocab.len()
        )?;
        let mut geo: Vec<f64> = ds
            .episodes
            .iter()
            .map(|e| e.info.geodesic_distance)
            .collect();
        let mut steps: Vec<f64> = ds
            .episodes
            .iter()
            .filter_map(|e| gt.get(&e.episode_id))
            .map(|g| g.actions.len() as f64)
            .collect();
        let mut words: Vec<f64> = ds
            .episodes
            .iter()
            .map(|e| simcore::dataset::split_words(&e.instruction.instruction_text).len() as f64)
            .collect();
        writeln!(out, "  geodesic path length (m)  {}", stats(&mut geo))?;
        writeln!(out, "  expert actions |tau*|     {}", stats(&mut steps))?;
        writeln!(out, "  instruction words         {}", stats(&mut words))?;
    }
    Ok(out)
}

/// The split names under `dir` (subdirectories holding `<split>/<split>.json.gz`), sorted.
fn find_splits(dir: &Path) -> Result<Vec<String>> {
    let mut splits: Vec<String> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|s| split_files(dir, s).0.exists())
        .collect();
    splits.sort();
    if splits.is_empty() {
        bail!("{}: no <split>/<split>.json.gz files", dir.display());
    }
    Ok(splits)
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
