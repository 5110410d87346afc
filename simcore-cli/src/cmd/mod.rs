//! One module per subcommand (its clap `Args` and its `run`), and what several of them share:
//! the progress bar, loading a world from a scene id, and reading a dataset split with the
//! config it was generated with.

pub mod bench;
pub mod dataset_stats;
pub mod episode_figure;
pub mod eval_predictions;
pub mod expert_predictions;
pub mod gen_dataset;
pub mod gen_scenes;
pub mod render;
pub mod topdown;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use simcore::World;
use simcore::datagen::{DatasetConfig, split_files};
use simcore::dataset::{EpisodeDataset, GtEpisode};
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
    let scene = SceneSource::default()
        .load(spec)
        .with_context(|| format!("loading scene {spec}"))?;
    World::build(scene, &NavMeshSettings::default())
        .with_context(|| format!("building scene {spec}"))
}

/// A split's episodes and ground truth (by episode id) from a dataset directory.
/// `--dataset DIR --split NAME`, the split a command reads.
#[derive(clap::Args)]
pub struct SplitArgs {
    /// Dataset directory.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Split name.
    #[arg(long, default_value = "val_unseen")]
    pub split: String,
}

impl SplitArgs {
    /// The split's episodes, its ground truth (empty without a gt file) and the dataset's
    /// generation config.
    pub fn read(&self) -> Result<(EpisodeDataset, BTreeMap<String, GtEpisode>, DatasetConfig)> {
        let (ds, gt) = read_split(&self.dataset, &self.split)?;
        Ok((ds, gt, dataset_config_of(&self.dataset)?))
    }
}

fn read_split(dir: &Path, split: &str) -> Result<(EpisodeDataset, BTreeMap<String, GtEpisode>)> {
    let (ep, gt) = split_files(dir, split);
    let ds = EpisodeDataset::read(&ep)?;
    let gt = simcore::dataset::read_gt(&gt)?;
    Ok((ds, gt))
}

/// The generation config stored beside a dataset, or the defaults for foreign datasets.
fn dataset_config_of(dir: &Path) -> Result<DatasetConfig> {
    let stamp = dir.join("dataset_config.toml");
    if stamp.exists() {
        Ok(DatasetConfig::load(&stamp)?)
    } else {
        Ok(DatasetConfig::default())
    }
}
