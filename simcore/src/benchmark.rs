//! A VLN-CE dataset directory and everything needed to run episodes from it: where each split's
//! files are (R2R-CE or RxR-CE layout), whether ground truth is there, the instruction
//! vocabulary, where scenes come from and the agent settings (navmesh, motion, expert).
//!
//! Two kinds of directory are handled alike:
//! * one simcore generated ([`crate::datagen`]; its `dataset_config.toml` gives the settings),
//! * a released one: `R2R_VLNCE_v1-3` (`{split}/{split}.json.gz`, no gt files),
//!   `R2R_VLNCE_v1-3_preprocessed` (the same plus `{split}_gt.json.gz`, except `test/`), or
//!   `RxR_VLNCE_v0` (`{split}/{split}_{role}.json.gz` and `{split}_{role}_gt.json.gz`, no
//!   `instruction_tokens`, no vocabulary; RxR's test split is `test_challenge/`).
//!
//! Ground truth is optional: what needs it (nDTW, the dataset's own expert actions) falls back
//! to simcore's expert on simcore's navmesh and says so ([`SplitData::gt_source`]). Episodes
//! without tokens are tokenised with the vocabulary of the train split's file, or, where the
//! dataset has none (RxR), one built from the train split's instructions
//! ([`Vocab::from_corpus`]), which a run saves beside its checkpoints.
//!
//! Nothing writes into a dataset directory simcore did not create: [`check_writable`] refuses
//! any directory without simcore's marker file ([`MARKER_FILE`]).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use serde::{Deserialize, Serialize};

use crate::datagen::DatasetConfig;
use crate::dataset::{EpisodeDataset, GtEpisode, VLNCE_PAD_LEN, Vocab, pad_tokens, read_gt};
use crate::error::{Error, Result};
use crate::expert::ExpertConfig;
use crate::frame::UpAxisChoice;
use crate::motion::MotionConfig;
use crate::navmesh::NavMeshSettings;
use crate::procgen::ProcgenConfig;
use crate::source::SceneSource;

/// The file that marks a directory simcore created (and may therefore write into).
pub const MARKER_FILE: &str = ".simcore-dataset";

/// The split names a dataset may have, in the order reports list them.
pub const SPLITS: [&str; 4] = ["train", "val_seen", "val_unseen", "test"];

/// How a dataset directory lays out its files.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Layout {
    /// `{split}/{split}.json.gz` (+ optional `{split}_gt.json.gz`): R2R-CE, and simcore's own.
    R2r,
    /// `{split}/{split}_{role}.json.gz` (+ optional `{split}_{role}_gt.json.gz`): RxR-CE.
    Rxr {
        /// `guide` or `follower`.
        role: String,
    },
}

/// The format a released dataset is declared as (config `format`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetFormat {
    /// Told from the files present (the default).
    #[default]
    Auto,
    /// R2R-CE layout.
    R2r,
    /// RxR-CE layout.
    Rxr,
}

/// An existing VLN-CE dataset as a run or the CLI names it (the `[dataset]` keys besides
/// `config`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReleasedDataset {
    /// The dataset directory (e.g. `data/datasets/R2R_VLNCE_v1-3_preprocessed`).
    pub path: PathBuf,
    /// Directory scene ids are resolved against (habitat's `SCENES_DIR`, default
    /// `data/scene_datasets`).
    pub scenes_dir: PathBuf,
    /// `auto` (default), `r2r` or `rxr`.
    pub format: DatasetFormat,
    /// RxR role file to read: `guide` (default) or `follower`.
    pub role: String,
    /// RxR languages to keep (default: all), e.g. `["en-US", "en-IN"]`.
    pub languages: Vec<String>,
    /// Up axis of the scene files: `auto` (default; `frame.rs`), `y` or `z`.
    pub up_axis: UpAxisChoice,
    /// Length tokens are padded to when simcore tokenises (default 200, VLN-CE's).
    pub pad_len: usize,
    /// Navmesh settings (default habitat's: agent 1.5 m × 0.1 m).
    pub navmesh: NavMeshSettings,
    /// Agent motion (default R2R-CE's: 0.25 m, 15°, sliding).
    pub motion: MotionConfig,
    /// The expert used where the dataset has no ground truth.
    pub expert: ExpertConfig,
}

impl Default for ReleasedDataset {
    fn default() -> Self {
        Self {
            path: PathBuf::new(),
            scenes_dir: PathBuf::from("data/scene_datasets"),
            format: DatasetFormat::Auto,
            role: "guide".into(),
            languages: Vec::new(),
            up_axis: UpAxisChoice::Auto,
            pad_len: VLNCE_PAD_LEN,
            navmesh: NavMeshSettings::default(),
            motion: MotionConfig::default(),
            expert: ExpertConfig::default(),
        }
    }
}

impl ReleasedDataset {
    /// Lists every problem, each naming its field.
    pub fn validate(&self) -> std::result::Result<(), Vec<String>> {
        let mut p = Vec::new();
        if self.path.as_os_str().is_empty() {
            p.push("path: the dataset directory is required".into());
        }
        if !matches!(self.role.as_str(), "guide" | "follower") {
            p.push(format!("role {:?} is not guide or follower", self.role));
        }
        if self.pad_len == 0 {
            p.push("pad_len must be at least 1".into());
        }
        let mut nested = |name: &str, r: std::result::Result<(), Vec<String>>| {
            if let Err(e) = r {
                p.extend(e.into_iter().map(|m| format!("{name}.{m}")));
            }
        };
        nested("navmesh", self.navmesh.validate());
        nested("motion", self.motion.validate());
        if p.is_empty() { Ok(()) } else { Err(p) }
    }
}

/// Where one split's files are.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SplitFiles {
    /// The episode file.
    pub episodes: PathBuf,
    /// The ground-truth file (it may not exist).
    pub gt: PathBuf,
}

/// Where a split's ground truth came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GtSource {
    /// The dataset's `_gt` file.
    Dataset,
    /// The dataset has none: simcore's expert on simcore's navmesh stands in where needed.
    Expert,
}

/// One split, read and tokenised.
#[derive(Debug)]
pub struct SplitData {
    /// The split name.
    pub split: String,
    /// Episodes, with tokens (the dataset's, or simcore's for files without them).
    pub dataset: EpisodeDataset,
    /// Ground truth by episode id (empty when the dataset has none).
    pub gt: BTreeMap<String, GtEpisode>,
    /// Where [`gt`](Self::gt) came from.
    pub gt_source: GtSource,
    /// Index of each episode id in `dataset.episodes`.
    pub by_id: HashMap<String, usize>,
}

/// A dataset directory and how to run its episodes (see the module docs).
#[derive(Debug)]
pub struct Benchmark {
    /// The directory.
    pub dir: PathBuf,
    /// Its layout.
    pub layout: Layout,
    /// RxR languages kept (empty: all).
    pub languages: Vec<String>,
    /// Where its scenes come from.
    pub scenes: SceneSource,
    /// Navmesh settings.
    pub navmesh: NavMeshSettings,
    /// Agent motion.
    pub motion: MotionConfig,
    /// The expert.
    pub expert: ExpertConfig,
    /// Token padding length for texts simcore tokenises.
    pub pad_len: usize,
    /// The generator config, for a dataset simcore generated.
    pub generated: Option<DatasetConfig>,
    vocab: OnceLock<Vocab>,
    splits: Mutex<HashMap<String, Arc<SplitData>>>,
}

impl Benchmark {
    /// The dataset `cfg` generates (under `cfg.out_dir`), with its settings; file scene ids
    /// resolve against `scenes_dir` (`None`: the working directory).
    pub fn generated(cfg: &DatasetConfig, scenes_dir: Option<PathBuf>) -> Self {
        Self::new(
            cfg.out_dir.clone(),
            Layout::R2r,
            cfg.scene_source(scenes_dir),
            (cfg.navmesh.clone(), cfg.motion.clone(), cfg.expert.clone()),
            cfg.pad_len,
            Some(cfg.clone()),
        )
    }

    /// An existing dataset directory; the layout is checked (or told, for `format = auto`)
    /// from the files present, and an unrecognisable directory is an error listing what was
    /// looked for.
    pub fn released(spec: &ReleasedDataset) -> Result<Self> {
        spec.validate().map_err(|problems| Error::BadConfig {
            origin: "[dataset]".into(),
            problems,
        })?;
        let layout = detect_layout(&spec.path, spec.format, &spec.role)?;
        let scenes = SceneSource {
            scenes_dir: Some(spec.scenes_dir.clone()),
            procgen: ProcgenConfig::default(),
            up_axis: spec.up_axis,
        };
        let mut b = Self::new(
            spec.path.clone(),
            layout,
            scenes,
            (
                spec.navmesh.clone(),
                spec.motion.clone(),
                spec.expert.clone(),
            ),
            spec.pad_len,
            None,
        );
        b.languages = spec.languages.clone();
        Ok(b)
    }

    /// The dataset in directory `dir`, as the CLI opens one: simcore's own (its
    /// `dataset_config.toml` gives the settings) or a released one with default settings and
    /// `scenes_dir`.
    pub fn open(dir: &Path, scenes_dir: Option<PathBuf>, up_axis: UpAxisChoice) -> Result<Self> {
        let stamp = dir.join(DatasetConfig::STAMP_FILE);
        if stamp.exists() {
            let mut cfg = DatasetConfig::load(&stamp)?;
            cfg.out_dir = dir.to_path_buf();
            let mut b = Self::generated(&cfg, scenes_dir);
            b.scenes.up_axis = up_axis;
            return Ok(b);
        }
        Self::released(&ReleasedDataset {
            path: dir.to_path_buf(),
            scenes_dir: scenes_dir.unwrap_or_else(|| ReleasedDataset::default().scenes_dir),
            up_axis,
            ..Default::default()
        })
    }

    fn new(
        dir: PathBuf,
        layout: Layout,
        scenes: SceneSource,
        (navmesh, motion, expert): (NavMeshSettings, MotionConfig, ExpertConfig),
        pad_len: usize,
        generated: Option<DatasetConfig>,
    ) -> Self {
        Self {
            dir,
            layout,
            languages: Vec::new(),
            scenes,
            navmesh,
            motion,
            expert,
            pad_len,
            generated,
            vocab: OnceLock::new(),
            splits: Mutex::new(HashMap::new()),
        }
    }

    /// Where `split`'s files are (they may not exist).
    pub fn split_files(&self, split: &str) -> SplitFiles {
        split_files_in(&self.dir, &self.layout, split)
    }

    /// The splits whose episode file exists, in [`SPLITS`] order.
    pub fn present_splits(&self) -> Vec<&'static str> {
        SPLITS
            .into_iter()
            .filter(|s| self.split_files(s).episodes.is_file())
            .collect()
    }

    /// The file name a submission of `stem` takes in this benchmark's format:
    /// `<stem>_predictions.json` (R2R-CE) or `<stem>_predictions.jsonl` (RxR-CE).
    pub fn submission_name(&self, stem: &str) -> String {
        match self.layout {
            Layout::R2r => format!("{stem}_predictions.json"),
            Layout::Rxr { .. } => format!("{stem}_predictions.jsonl"),
        }
    }

    /// Writes `trajectories` (episode id → steps) of `split` to `path` in this benchmark's
    /// submission format: R2R-CE's JSON (episode id → `[{position, heading, stop}, …]`) or
    /// RxR-CE's JSON lines (`{instruction_id, path}`, keyed by the episode's instruction id).
    pub fn write_submission(
        &self,
        split: &str,
        path: &Path,
        trajectories: &BTreeMap<String, Vec<crate::dataset::PredictionStep>>,
    ) -> Result<()> {
        match self.layout {
            Layout::R2r => crate::dataset::write_predictions(path, trajectories),
            Layout::Rxr { .. } => {
                let data = self.split(split)?;
                let mut paths = BTreeMap::new();
                for (id, steps) in trajectories {
                    let key = data
                        .by_id
                        .get(id)
                        .and_then(|&i| data.dataset.episodes[i].instruction.instruction_id.clone())
                        .unwrap_or_else(|| id.clone());
                    paths.insert(key, steps.iter().map(|s| s.position).collect());
                }
                crate::dataset::write_rxr_predictions(path, &paths)
            }
        }
    }

    /// Reads `split` once (later calls share the result): episodes (filtered by language for
    /// RxR, tokenised where the file has no tokens) and the ground truth when its file exists.
    pub fn split(&self, split: &str) -> Result<Arc<SplitData>> {
        if let Some(s) = self.lock_splits().get(split) {
            return Ok(s.clone());
        }
        let data = Arc::new(self.read_split(split)?);
        self.lock_splits().insert(split.to_string(), data.clone());
        Ok(data)
    }

    fn lock_splits(&self) -> std::sync::MutexGuard<'_, HashMap<String, Arc<SplitData>>> {
        // A panic while holding the lock leaves a consistent map (inserts are single calls).
        self.splits.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn read_split(&self, split: &str) -> Result<SplitData> {
        let files = self.split_files(split);
        let mut dataset = self.read_episodes(&files.episodes)?;
        // The train file is the vocabulary's source: take it from this read, not another.
        if split == "train" {
            self.vocab.get_or_init(|| vocab_of_train(&dataset));
        }
        let vocab = self.vocab()?;
        let needs_tokens = dataset
            .episodes
            .iter()
            .any(|e| e.instruction.instruction_tokens.is_empty());
        if needs_tokens {
            for e in &mut dataset.episodes {
                let tokens = vocab.tokenize(&e.instruction.instruction_text);
                e.instruction.instruction_tokens = pad_tokens(tokens, self.pad_len);
            }
            dataset.instruction_vocab = vocab.clone();
        }
        let (gt, gt_source) = if files.gt.is_file() {
            (read_gt(&files.gt)?, GtSource::Dataset)
        } else {
            (BTreeMap::new(), GtSource::Expert)
        };
        let mut by_id = HashMap::new();
        for (i, e) in dataset.episodes.iter().enumerate() {
            if by_id.insert(e.episode_id.clone(), i).is_some() {
                return Err(Error::BadDataset {
                    path: files.episodes.clone(),
                    problem: format!("episode id {:?} appears twice", e.episode_id),
                });
            }
        }
        Ok(SplitData {
            split: split.to_string(),
            dataset,
            gt,
            gt_source,
            by_id,
        })
    }

    fn read_episodes(&self, path: &Path) -> Result<EpisodeDataset> {
        if !path.is_file() {
            return Err(Error::BadDataset {
                path: path.to_path_buf(),
                problem: format!(
                    "no such split file (the dataset {} has: {})",
                    self.dir.display(),
                    self.present_splits().join(", ")
                ),
            });
        }
        let mut ds = match self.layout {
            Layout::R2r => EpisodeDataset::read(path)?,
            Layout::Rxr { .. } => EpisodeDataset::read_rxr(path)?,
        };
        if !self.languages.is_empty() {
            ds.episodes.retain(|e| {
                e.instruction
                    .language
                    .as_ref()
                    .is_some_and(|l| self.languages.contains(l))
            });
        }
        Ok(ds)
    }

    /// The instruction vocabulary: the train split file's `instruction_vocab` when it has a
    /// non-trivial one, else one built from the train split's instructions (every split's, when
    /// there is no train split).
    pub fn vocab(&self) -> Result<&Vocab> {
        if let Some(v) = self.vocab.get() {
            return Ok(v);
        }
        let present = self.present_splits();
        if present.contains(&"train") {
            // Reading the train split sets the vocabulary (`read_split`).
            self.split("train")?;
            if let Some(v) = self.vocab.get() {
                return Ok(v);
            }
        }
        let mut texts = Vec::new();
        for split in present {
            let ds = self.read_episodes(&self.split_files(split).episodes)?;
            texts.extend(
                ds.episodes
                    .into_iter()
                    .map(|e| e.instruction.instruction_text),
            );
        }
        Ok(self.vocab.get_or_init(|| Vocab::from_corpus(texts, 1)))
    }

    /// Whether simcore may write into this dataset's directory (it created it).
    pub fn check_writable(&self) -> Result<()> {
        check_writable(&self.dir)
    }
}

/// The vocabulary a train file gives: its own `instruction_vocab` when it has a non-trivial one,
/// else one built from its instructions.
fn vocab_of_train(train: &EpisodeDataset) -> Vocab {
    if train.instruction_vocab.len() > 1 {
        return train.instruction_vocab.clone();
    }
    let texts = train
        .episodes
        .iter()
        .map(|e| &e.instruction.instruction_text);
    Vocab::from_corpus(texts, 1)
}

/// Where `split`'s files are in a directory of `layout`.
pub fn split_files_in(dir: &Path, layout: &Layout, split: &str) -> SplitFiles {
    match layout {
        Layout::R2r => {
            let d = dir.join(split);
            SplitFiles {
                episodes: d.join(format!("{split}.json.gz")),
                gt: d.join(format!("{split}_gt.json.gz")),
            }
        }
        Layout::Rxr { role } => {
            // RxR's test split is the leaderboard's `test_challenge`.
            let name = if split == "test" && !dir.join("test").is_dir() {
                "test_challenge"
            } else {
                split
            };
            let d = dir.join(name);
            SplitFiles {
                episodes: d.join(format!("{name}_{role}.json.gz")),
                gt: d.join(format!("{name}_{role}_gt.json.gz")),
            }
        }
    }
}

fn detect_layout(dir: &Path, format: DatasetFormat, role: &str) -> Result<Layout> {
    if !dir.is_dir() {
        return Err(Error::BadDataset {
            path: dir.to_path_buf(),
            problem: "no such dataset directory".into(),
        });
    }
    let rxr = Layout::Rxr { role: role.into() };
    let has = |layout: &Layout| {
        SPLITS
            .iter()
            .any(|s| split_files_in(dir, layout, s).episodes.is_file())
    };
    let found = match format {
        DatasetFormat::R2r => has(&Layout::R2r).then_some(Layout::R2r),
        DatasetFormat::Rxr => has(&rxr).then_some(rxr.clone()),
        DatasetFormat::Auto => [Layout::R2r, rxr.clone()].into_iter().find(|l| has(l)),
    };
    found.ok_or_else(|| Error::BadDataset {
        path: dir.to_path_buf(),
        problem: format!(
            "not a VLN-CE dataset directory: found none of {{split}}/{{split}}.json.gz (R2R-CE) \
             or {{split}}/{{split}}_{role}.json.gz (RxR-CE, role {role}) for the splits {}",
            SPLITS.join(", ")
        ),
    })
}

/// Refuses to write into `dir` unless it is missing, empty, or carries simcore's marker (or
/// the `dataset_config.toml` stamp of datasets generated before the marker existed).
pub fn check_writable(dir: &Path) -> Result<()> {
    let Ok(mut entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    if entries.next().is_none()
        || dir.join(MARKER_FILE).exists()
        || dir.join(DatasetConfig::STAMP_FILE).exists()
    {
        return Ok(());
    }
    Err(Error::BadDataset {
        path: dir.to_path_buf(),
        problem: format!(
            "refusing to write into a directory simcore did not create (no {MARKER_FILE}); \
             choose another output directory"
        ),
    })
}

/// Marks `dir` as created by simcore (see [`check_writable`]).
pub fn mark_created(dir: &Path) -> Result<()> {
    let marker = dir.join(MARKER_FILE);
    std::fs::write(
        &marker,
        "This directory was written by simcore; it may overwrite files here.\n",
    )
    .map_err(|e| Error::io(&marker, e))
}

#[cfg(test)]
mod tests;
