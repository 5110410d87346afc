//! One module per subcommand (its clap `Args` and its `run`), and what several of them share:
//! the progress bar, loading a world from a scene id, and reading a dataset split with the
//! config it was generated with.

pub mod bench;
pub mod bench_geodesic;
pub mod dataset_stats;
pub mod episode_figure;
pub mod eval_predictions;
pub mod expert_predictions;
pub mod gen_dataset;
pub mod gen_scenes;
pub mod make_scan_fixture;
pub mod render;
pub mod topdown;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use simcore::World;
use simcore::benchmark::{Benchmark, GtSource, SplitData};
use simcore::frame::UpAxisChoice;
use simcore::navmesh::NavMeshSettings;
use simcore::source::SceneSource;

/// A progress bar on stderr, `what [=====>    ] pos/len (eta)`.
fn progress_bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} ({eta})")
            .expect("static template")
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

/// The world of a scene id or mesh file given on the command line, with default settings.
///
/// Not [`SceneSource::world`]: the two steps get their own context, so an error says whether
/// the file could not be read or the scene has no usable navmesh.
fn load_world(spec: &str) -> Result<World> {
    load_world_in(spec, UpAxisChoice::Auto)
}

/// [`load_world`] with the up axis of a mesh file chosen by `up_axis`.
fn load_world_in(spec: &str, up_axis: UpAxisChoice) -> Result<World> {
    let source = SceneSource {
        up_axis,
        ..Default::default()
    };
    let scene = source
        .load(spec)
        .with_context(|| format!("loading scene {spec}"))?;
    World::build(scene, &NavMeshSettings::default())
        .with_context(|| format!("building scene {spec}"))
}

/// `--dataset DIR --split NAME [--scenes-dir DIR] [--up-axis auto|y|z] [--role R]`: the split a
/// command reads, from a dataset simcore generated or a released one (R2R-CE / RxR-CE).
#[derive(clap::Args)]
pub struct SplitArgs {
    /// Dataset directory (simcore's, R2R_VLNCE_v1-3[_preprocessed] or RxR_VLNCE_v0).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Split name.
    #[arg(long, default_value = "val_unseen")]
    pub split: String,
    /// Directory file scene ids are relative to (habitat's SCENES_DIR; default: the working
    /// directory for simcore's datasets, `data/scene_datasets` for released ones).
    #[arg(long)]
    pub scenes_dir: Option<PathBuf>,
    /// Up axis of the scene files: auto (habitat's rule for mp3d/hm3d/gibson .glb, else
    /// glTF's Y-up), y or z.
    #[arg(long, default_value_t = UpAxisChoice::Auto)]
    pub up_axis: UpAxisChoice,
    /// RxR role file to read (guide or follower).
    #[arg(long)]
    pub role: Option<String>,
}

impl SplitArgs {
    /// The dataset the arguments name.
    pub fn benchmark(&self) -> Result<Benchmark> {
        // A role names an RxR role file: the dataset is a released one.
        let Some(role) = &self.role else {
            return Ok(Benchmark::open(
                &self.dataset,
                self.scenes_dir.clone(),
                self.up_axis,
            )?);
        };
        let d = simcore::benchmark::ReleasedDataset::default();
        Ok(Benchmark::released(&simcore::benchmark::ReleasedDataset {
            path: self.dataset.clone(),
            scenes_dir: self.scenes_dir.clone().unwrap_or(d.scenes_dir.clone()),
            role: role.clone(),
            up_axis: self.up_axis,
            ..d
        })?)
    }

    /// The dataset and the split, read (gt where the dataset has it).
    pub fn read(&self) -> Result<(Benchmark, Arc<SplitData>)> {
        let b = self.benchmark()?;
        let split = b.split(&self.split)?;
        if split.gt_source == GtSource::Expert {
            eprintln!(
                "note: {} has no ground-truth file for {}; simcore's expert stands in where \
                 ground truth is needed (nDTW's reference, expert statistics)",
                b.dir.display(),
                self.split
            );
        }
        Ok((b, split))
    }
}

/// The worlds of a split's scenes by id, and the episodes off the navmesh or unreachable.
type CheckedWorlds = (
    BTreeMap<String, Arc<World>>,
    Vec<simcore::evaluate::Reachability>,
);

/// Builds the worlds of `episodes` and names every episode whose start or goal is off the
/// navmesh or unreachable on stderr (ids and distances), so no metric over such an episode
/// passes unremarked. Returns the worlds and those episodes.
fn worlds_checked(b: &Benchmark, episodes: &[simcore::dataset::Episode]) -> Result<CheckedWorlds> {
    let worlds = simcore::evaluate::load_worlds(episodes, &b.scenes, &b.navmesh)?;
    let bad = simcore::evaluate::unreachable_episodes(episodes, &worlds);
    if !bad.is_empty() {
        eprintln!(
            "warning: {} of {} episodes are off simcore's navmesh or unreachable:",
            bad.len(),
            episodes.len()
        );
        for r in bad.iter().take(20) {
            eprintln!("  {}", r.problem().unwrap_or_default());
        }
        if bad.len() > 20 {
            eprintln!("  ... and {} more", bad.len() - 20);
        }
    }
    Ok((worlds, bad))
}
