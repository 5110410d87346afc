//! The `[dataset]` section: which episodes a run trains and evaluates on. Either the built-in
//! generator (`config = "configs/dataset_*.toml"`, the default) or an existing VLN-CE dataset
//! (`path` + `scenes_dir`: R2R_VLNCE_v1-3, its `_preprocessed` variant, RxR_VLNCE_v0), opened
//! as a [`Benchmark`] by every process alike.
//!
//! ```toml
//! [dataset]
//! path = "data/datasets/R2R_VLNCE_v1-3_preprocessed"
//! scenes_dir = "data/scene_datasets"     # holds mp3d/<scan>/<scan>.glb
//! # format = "rxr", role = "guide", languages = ["en-US", "en-IN"] for RxR-CE
//! # up_axis = "auto" | "y" | "z"          (simcore's frame.rs gives the auto rule)
//! ```

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use simcore::benchmark::{Benchmark, DatasetFormat, ReleasedDataset};
use simcore::datagen::DatasetConfig;
use simcore::expert::ExpertConfig;
use simcore::frame::UpAxisChoice;
use simcore::motion::MotionConfig;
use simcore::navmesh::NavMeshSettings;

/// The generator config used when `[dataset]` names neither `config` nor `path`.
pub const DEFAULT_DATASET_CONFIG: &str = "configs/dataset_quickstart.toml";

/// The dataset a run uses (see the module docs).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DatasetSection {
    /// A dataset generation config, relative to the working directory (default
    /// `configs/dataset_quickstart.toml` when `path` is not set); `launch` generates the
    /// dataset when its files are missing.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub config: Option<PathBuf>,
    /// An existing VLN-CE dataset directory instead of the generator.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub path: Option<PathBuf>,
    /// Directory scene ids resolve against (default `data/scene_datasets` for `path`, the
    /// working directory for generated datasets).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenes_dir: Option<PathBuf>,
    /// `auto` (default), `r2r` or `rxr` (with `path`).
    pub format: DatasetFormat,
    /// RxR role file: `guide` (default) or `follower` (with `path`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub role: Option<String>,
    /// RxR languages to keep (default all; with `path`).
    pub languages: Vec<String>,
    /// Up axis of scene files: `auto` (default), `y` or `z`.
    pub up_axis: UpAxisChoice,
    /// Navmesh settings for `path` datasets (default habitat's; generated datasets carry their
    /// own).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub navmesh: Option<NavMeshSettings>,
    /// Agent motion for `path` datasets (default R2R-CE's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub motion: Option<MotionConfig>,
    /// The expert for `path` datasets where ground truth is missing.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expert: Option<ExpertConfig>,
}

/// Where a run's episodes come from, resolved from [`DatasetSection`].
#[derive(Clone, Debug, PartialEq)]
pub enum DatasetSource {
    /// The generator with this config file.
    Generated(PathBuf),
    /// An existing dataset.
    Released(ReleasedDataset),
}

impl DatasetSection {
    /// Lists every problem, each naming its key.
    pub fn problems(&self, p: &mut Vec<String>) {
        if self.config.is_some() && self.path.is_some() {
            p.push(
                "dataset: set either `config` (the generator) or `path` (a dataset), not both"
                    .into(),
            );
        }
        if self.path.is_none() {
            let released_only = [
                ("format", self.format != DatasetFormat::Auto),
                ("role", self.role.is_some()),
                ("languages", !self.languages.is_empty()),
                ("navmesh", self.navmesh.is_some()),
                ("motion", self.motion.is_some()),
                ("expert", self.expert.is_some()),
            ];
            for (key, set) in released_only {
                if set {
                    p.push(format!(
                        "dataset.{key} applies to `path` datasets (a generated dataset takes it \
                         from its generator config)"
                    ));
                }
            }
        }
        if let DatasetSource::Released(r) = self.source()
            && let Err(e) = r.validate()
        {
            p.extend(e.into_iter().map(|m| format!("dataset.{m}")));
        }
    }

    /// The generator config or the released dataset this section names.
    pub fn source(&self) -> DatasetSource {
        match &self.path {
            None => DatasetSource::Generated(
                self.config
                    .clone()
                    .unwrap_or_else(|| PathBuf::from(DEFAULT_DATASET_CONFIG)),
            ),
            Some(path) => {
                let d = ReleasedDataset::default();
                DatasetSource::Released(ReleasedDataset {
                    path: path.clone(),
                    scenes_dir: self.scenes_dir.clone().unwrap_or(d.scenes_dir),
                    format: self.format,
                    role: self.role.clone().unwrap_or(d.role),
                    languages: self.languages.clone(),
                    up_axis: self.up_axis,
                    pad_len: d.pad_len,
                    navmesh: self.navmesh.clone().unwrap_or(d.navmesh),
                    motion: self.motion.clone().unwrap_or(d.motion),
                    expert: self.expert.clone().unwrap_or(d.expert),
                })
            }
        }
    }

    /// The generator config, for a generated dataset (read from its file).
    pub fn generator(&self) -> simcore::Result<Option<DatasetConfig>> {
        match self.source() {
            DatasetSource::Generated(file) => DatasetConfig::load(&file).map(Some),
            DatasetSource::Released(_) => Ok(None),
        }
    }

    /// Opens the dataset as every process of the run sees it.
    pub fn open(&self) -> simcore::Result<Benchmark> {
        match self.source() {
            DatasetSource::Generated(file) => {
                let cfg = DatasetConfig::load(&file)?;
                let mut b = Benchmark::generated(&cfg, self.scenes_dir.clone());
                b.scenes.up_axis = self.up_axis;
                Ok(b)
            }
            DatasetSource::Released(r) => Benchmark::released(&r),
        }
    }

    /// Makes every path absolute (the run directory's copy of the config is read by processes
    /// that may start elsewhere); a path that does not exist is an error naming it.
    pub fn canonicalize(&mut self) -> std::io::Result<()> {
        let abs = |p: &mut Option<PathBuf>, key: &str| -> std::io::Result<()> {
            if let Some(q) = p {
                *q = std::fs::canonicalize(&*q).map_err(|e| {
                    std::io::Error::new(e.kind(), format!("dataset.{key} {}: {e}", q.display()))
                })?;
            }
            Ok(())
        };
        if self.path.is_none() && self.config.is_none() {
            self.config = Some(PathBuf::from(DEFAULT_DATASET_CONFIG));
        }
        abs(&mut self.config, "config")?;
        abs(&mut self.path, "path")?;
        if self.path.is_some() && self.scenes_dir.is_none() {
            self.scenes_dir = Some(ReleasedDataset::default().scenes_dir);
        }
        abs(&mut self.scenes_dir, "scenes_dir")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_the_quickstart_generator_and_path_selects_a_dataset() {
        let d = DatasetSection::default();
        assert_eq!(
            d.source(),
            DatasetSource::Generated(PathBuf::from(DEFAULT_DATASET_CONFIG))
        );
        let r: DatasetSection = toml::from_str(
            "path = \"data/datasets/RxR_VLNCE_v0\"\nformat = \"rxr\"\nlanguages = [\"en-US\"]\nup_axis = \"z\"\n",
        )
        .unwrap();
        let DatasetSource::Released(spec) = r.source() else {
            panic!("a path dataset");
        };
        assert_eq!(spec.format, DatasetFormat::Rxr);
        assert_eq!(spec.role, "guide");
        assert_eq!(spec.scenes_dir, PathBuf::from("data/scene_datasets"));
        assert_eq!(spec.up_axis, UpAxisChoice::Z);
        let mut p = Vec::new();
        r.problems(&mut p);
        assert!(p.is_empty(), "{p:?}");
    }

    #[test]
    fn conflicting_and_misplaced_keys_are_all_listed() {
        let d: DatasetSection =
            toml::from_str("config = \"a.toml\"\npath = \"b\"\nrole = \"leader\"\n").unwrap();
        let mut p = Vec::new();
        d.problems(&mut p);
        assert!(p.iter().any(|m| m.contains("not both")), "{p:?}");
        assert!(p.iter().any(|m| m.contains("leader")), "{p:?}");
        let g: DatasetSection = toml::from_str("format = \"rxr\"\n").unwrap();
        let mut p = Vec::new();
        g.problems(&mut p);
        assert!(p.iter().any(|m| m.contains("dataset.format")), "{p:?}");
        assert!(toml::from_str::<DatasetSection>("bogus = 1\n").is_err());
    }
}
