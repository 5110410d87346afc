//! Dataset generation: turns procedural scenes, or a directory of the user's own meshes
//! (`[meshes]`: `.glb`, `.gltf`, `.obj`), into a VLN-CE-format benchmark
//! (`{out}/{split}/{split}.json.gz` and `{split}_gt.json.gz`), from a TOML config, with
//! R2R's shape: one sampled path per trajectory, several instructions per path, one episode per
//! instruction, a word vocabulary built from the training instructions. On meshes without
//! object annotations the goals are random floor points and the instructions speak of
//! directions and distances only (`dataset-stats` counts them).
//!
//! Output is a pure function of the config: scenes and paths are seeded per split and index,
//! scenes are processed in parallel and collected in order.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::dataset::{
    Episode, EpisodeDataset, EpisodeInfo, Goal, GtEpisode, Instruction, Vocab, pad_tokens,
};
use crate::episode::{SamplerConfig, sample_path};
use crate::error::{Error, Result};
use crate::expert::ExpertConfig;
use crate::instruction::{InstructionConfig, ObjectLookup, generate_instructions_with};
use crate::motion::MotionConfig;
use crate::navmesh::NavMeshSettings;
use crate::procgen::{ProcgenConfig, Split, episode_seed_base, scene_id};
use crate::source::SceneSource;

/// One split to generate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SplitSpec {
    /// `train`, `val_seen` (in train scenes), `val_unseen` or `test`.
    pub split: String,
    /// Number of scenes (indices `0..scenes` of the split's scene range).
    pub scenes: u32,
    /// Sampled paths per scene.
    pub paths_per_scene: u32,
}

/// A dataset generation config (`configs/dataset_*.toml`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DatasetConfig {
    /// Dataset name (default "quickstart").
    pub name: String,
    /// Output directory (default `data/datasets/quickstart`).
    pub out_dir: PathBuf,
    /// Instructions per path, each its own episode (default 3, like R2R).
    pub instructions_per_path: u32,
    /// Length instruction tokens are zero-padded to (default 200, VLN-CE's).
    pub pad_len: usize,
    /// Words seen fewer times than this in train instructions become `<unk>` (default 1).
    pub min_word_count: usize,
    /// The splits (default: 40 train scenes × 17 paths, 20 val_seen × 3, 30 val_unseen × 10,
    /// 30 test × 10; a split appended to the list changes none before it).
    pub splits: Vec<SplitSpec>,
    /// Path sampling.
    pub sampler: SamplerConfig,
    /// Agent motion.
    pub motion: MotionConfig,
    /// The expert that makes the ground truth.
    pub expert: ExpertConfig,
    /// Scene generation.
    pub procgen: ProcgenConfig,
    /// Navmesh settings.
    pub navmesh: NavMeshSettings,
    /// The user's meshes instead of procedural apartments (default: none).
    pub meshes: Option<MeshScenes>,
}

/// Mesh files to generate episodes on: train takes the first `scenes` files (sorted by path),
/// val_seen reuses train's, val_unseen and test take the next ones, in the order of `splits`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MeshScenes {
    /// Directory searched (recursively) for `.glb`, `.gltf` and `.obj` files; scene ids are
    /// paths relative to it, so it is the dataset's `scenes_dir`.
    pub dir: PathBuf,
    /// Only these files (relative to `dir`), in this order (default: every mesh found).
    pub files: Vec<PathBuf>,
    /// Up axis of the files: `auto` (default; simcore's `frame.rs`), `y` or `z`.
    pub up_axis: crate::frame::UpAxisChoice,
}

impl MeshScenes {
    /// The scene ids: `files`, or every mesh under `dir`, as `/`-separated relative paths.
    pub fn scene_ids(&self) -> Result<Vec<String>> {
        let mut ids = Vec::new();
        if self.files.is_empty() {
            collect_meshes(&self.dir, &self.dir, &mut ids)?;
            ids.sort();
        } else {
            for f in &self.files {
                if !self.dir.join(f).is_file() {
                    return Err(Error::io(
                        self.dir.join(f),
                        std::io::Error::new(std::io::ErrorKind::NotFound, "no such mesh file"),
                    ));
                }
                ids.push(f.to_string_lossy().replace('\\', "/"));
            }
        }
        Ok(ids)
    }
}

fn collect_meshes(root: &Path, dir: &Path, out: &mut Vec<String>) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    for entry in entries {
        let path = entry.map_err(|e| Error::io(dir, e))?.path();
        if path.is_dir() {
            collect_meshes(root, &path, out)?;
            continue;
        }
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase());
        if matches!(ext.as_deref(), Some("glb" | "gltf" | "obj"))
            && let Ok(rel) = path.strip_prefix(root)
        {
            out.push(rel.to_string_lossy().replace('\\', "/"));
        }
    }
    Ok(())
}

impl Default for DatasetConfig {
    fn default() -> Self {
        let spec = |split: &str, scenes, paths_per_scene| SplitSpec {
            split: split.into(),
            scenes,
            paths_per_scene,
        };
        Self {
            name: "quickstart".into(),
            out_dir: PathBuf::from("data/datasets/quickstart"),
            instructions_per_path: 3,
            pad_len: 200,
            min_word_count: 1,
            splits: vec![
                spec("train", 40, 17),
                spec("val_seen", 20, 3),
                spec("val_unseen", 30, 10),
                spec("test", 30, 10),
            ],
            sampler: SamplerConfig::default(),
            motion: MotionConfig::default(),
            expert: ExpertConfig::default(),
            procgen: ProcgenConfig::default(),
            navmesh: NavMeshSettings::default(),
            meshes: None,
        }
    }
}

impl DatasetConfig {
    /// The file beside a generated dataset holding the config that made it.
    pub const STAMP_FILE: &'static str = "dataset_config.toml";

    /// The default config generating only `split` (`scenes` scenes, `paths_per_scene` paths
    /// each) into `out_dir`: the small datasets tests write for themselves.
    pub fn one_split(out_dir: &Path, split: &str, scenes: u32, paths_per_scene: u32) -> Self {
        Self {
            out_dir: out_dir.to_path_buf(),
            splits: vec![SplitSpec {
                split: split.to_owned(),
                scenes,
                paths_per_scene,
            }],
            ..Default::default()
        }
    }

    /// Reads and validates a TOML config; every problem is listed, naming its field.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// Parses and validates TOML text from `origin` (a path or "built-in").
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        let cfg: Self = toml::from_str(text).map_err(|e| Error::BadConfig {
            origin: origin.into(),
            problems: vec![e.to_string()],
        })?;
        cfg.validate().map_err(|problems| Error::BadConfig {
            origin: origin.into(),
            problems,
        })?;
        Ok(cfg)
    }

    /// Lists every problem, each naming its field.
    pub fn validate(&self) -> std::result::Result<(), Vec<String>> {
        let mut p = Vec::new();
        if self.instructions_per_path == 0 {
            p.push("instructions_per_path must be at least 1".into());
        }
        if self.pad_len == 0 {
            p.push("pad_len must be at least 1".into());
        }
        if self.splits.is_empty() {
            p.push("splits: at least one split is needed".into());
        }
        let mut seen = Vec::new();
        for (i, s) in self.splits.iter().enumerate() {
            match s.split.parse::<Split>() {
                Ok(sp) if seen.contains(&sp) => {
                    p.push(format!("splits[{i}].split: {} appears twice", s.split))
                }
                Ok(sp) => seen.push(sp),
                Err(e) => p.push(format!("splits[{i}].split: {e}")),
            }
            if s.scenes == 0 || s.paths_per_scene == 0 {
                p.push(format!(
                    "splits[{i}] ({}): scenes and paths_per_scene must be at least 1",
                    s.split
                ));
            }
        }
        let mut nested = |name: &str, r: std::result::Result<(), Vec<String>>| {
            if let Err(e) = r {
                p.extend(e.into_iter().map(|m| format!("{name}.{m}")));
            }
        };
        nested("sampler", self.sampler.validate());
        nested("motion", self.motion.validate());
        nested("procgen", self.procgen.validate());
        nested("navmesh", self.navmesh.validate());
        if let Some(m) = &self.meshes
            && m.dir.as_os_str().is_empty()
        {
            p.push("meshes.dir: the directory of mesh files is required".into());
        }
        if p.is_empty() { Ok(()) } else { Err(p) }
    }

    /// The resolved config as TOML (written beside the dataset).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("dataset configs serialise")
    }

    /// Where this dataset's scenes come from: `procgen/...` ids generated with its
    /// [`procgen`](Self::procgen) settings, file ids resolved against `scenes_dir` (`None`: the
    /// working directory). Build worlds with [`SceneSource::world`] and [`Self::navmesh`].
    pub fn scene_source(&self, scenes_dir: Option<PathBuf>) -> SceneSource {
        let meshes = self.meshes.as_ref();
        SceneSource {
            scenes_dir: scenes_dir.or_else(|| meshes.map(|m| m.dir.clone())),
            procgen: self.procgen.clone(),
            up_axis: meshes.map(|m| m.up_axis).unwrap_or_default(),
        }
    }

    /// The scene ids of each split, in `splits` order: procedural apartment ids, or mesh files
    /// assigned as [`MeshScenes`] says. Too few mesh files is an error giving the counts.
    pub fn split_scene_ids(&self) -> Result<Vec<(Split, Vec<String>)>> {
        let mut out = Vec::new();
        let meshes = match &self.meshes {
            Some(m) => Some(m.scene_ids()?),
            None => None,
        };
        let mut next = 0usize;
        let mut train: Vec<String> = Vec::new();
        for spec in &self.splits {
            let split: Split = spec.split.parse().map_err(|e| Error::BadConfig {
                origin: "dataset config".into(),
                problems: vec![format!("{e}")],
            })?;
            let ids: Vec<String> = match &meshes {
                None => (0..spec.scenes).map(|i| scene_id(split, i)).collect(),
                Some(_) if split == Split::ValSeen => {
                    train.iter().take(spec.scenes as usize).cloned().collect()
                }
                Some(files) => {
                    let want = spec.scenes as usize;
                    let Some(slice) = files.get(next..next + want) else {
                        return Err(Error::BadConfig {
                            origin: "dataset config".into(),
                            problems: vec![format!(
                                "splits ({}): needs {want} mesh files after the {next} used by \
                                 earlier splits, but meshes.dir holds {}",
                                spec.split,
                                files.len()
                            )],
                        });
                    };
                    next += want;
                    slice.to_vec()
                }
            };
            if split == Split::Train {
                train = ids.clone();
            }
            out.push((split, ids));
        }
        Ok(out)
    }
}

/// Where a split's files live under a dataset directory.
pub fn split_files(dir: &Path, split: &str) -> (PathBuf, PathBuf) {
    let f = crate::benchmark::split_files_in(dir, &crate::benchmark::Layout::R2r, split);
    (f.episodes, f.gt)
}

/// One generated split, before tokenisation.
struct RawSplit {
    split: String,
    episodes: Vec<Episode>,
    gt: BTreeMap<String, GtEpisode>,
}

/// Per-split counts of a generation run.
#[derive(Clone, Debug, PartialEq)]
pub struct GenerationReport {
    /// `(split, scenes, paths, episodes)` per split.
    pub splits: Vec<(String, u32, usize, usize)>,
    /// Vocabulary size.
    pub vocab_size: usize,
    /// Whether the files were already there for this exact config (nothing generated).
    pub cached: bool,
}

/// Generates the dataset of `cfg` under `cfg.out_dir` unless the same config's files are
/// already there (`force` regenerates). `progress(done, total)` counts scenes.
pub fn generate(
    cfg: &DatasetConfig,
    force: bool,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<GenerationReport> {
    let stamp = cfg.out_dir.join(DatasetConfig::STAMP_FILE);
    let all_there = cfg.splits.iter().all(|s| {
        let (a, b) = split_files(&cfg.out_dir, &s.split);
        a.exists() && b.exists()
    });
    if !force && all_there && std::fs::read_to_string(&stamp).is_ok_and(|t| t == cfg.to_toml()) {
        let mut splits = Vec::new();
        let mut vocab_size = 0;
        for s in &cfg.splits {
            let ds = EpisodeDataset::read(split_files(&cfg.out_dir, &s.split).0)?;
            let paths = ds
                .episodes
                .iter()
                .map(|e| &e.trajectory_id)
                .collect::<std::collections::BTreeSet<_>>()
                .len();
            vocab_size = ds.instruction_vocab.len();
            splits.push((s.split.clone(), s.scenes, paths, ds.episodes.len()));
        }
        return Ok(GenerationReport {
            splits,
            vocab_size,
            cached: true,
        });
    }
    // Never into a directory simcore did not make (a copy of a released dataset, say).
    crate::benchmark::check_writable(&cfg.out_dir)?;
    let total: u64 = cfg.splits.iter().map(|s| s.scenes as u64).sum();
    let done = std::sync::atomic::AtomicU64::new(0);
    let mut raw = Vec::new();
    let mut trajectory_base = 0u64;
    for (spec, (split, ids)) in cfg.splits.iter().zip(cfg.split_scene_ids()?) {
        let per_scene: Vec<Result<Vec<(Episode, GtEpisode)>>> = (0..ids.len() as u32)
            .into_par_iter()
            .map(|index| {
                let out = scene_episodes(cfg, split, index, &ids[index as usize], trajectory_base);
                progress(
                    done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                    total,
                );
                out
            })
            .collect();
        let mut episodes = Vec::new();
        let mut gt = BTreeMap::new();
        for scene in per_scene {
            for (mut ep, g) in scene? {
                ep.episode_id = (episodes.len() + 1).to_string();
                gt.insert(ep.episode_id.clone(), g);
                episodes.push(ep);
            }
        }
        trajectory_base += spec.scenes as u64 * spec.paths_per_scene as u64;
        raw.push(RawSplit {
            split: spec.split.clone(),
            episodes,
            gt,
        });
    }
    // One vocabulary for all splits, from the training instructions (all splits if there is
    // no train split), as R2R does.
    let corpus: Vec<&str> = raw
        .iter()
        .filter(|r| r.split == "train" || !raw.iter().any(|q| q.split == "train"))
        .flat_map(|r| {
            r.episodes
                .iter()
                .map(|e| e.instruction.instruction_text.as_str())
        })
        .collect();
    let vocab = Vocab::from_corpus(corpus, cfg.min_word_count);
    std::fs::create_dir_all(&cfg.out_dir).map_err(|e| Error::io(&cfg.out_dir, e))?;
    crate::benchmark::mark_created(&cfg.out_dir)?;
    let mut splits = Vec::new();
    for (r, spec) in raw.into_iter().zip(&cfg.splits) {
        let mut episodes = r.episodes;
        for e in &mut episodes {
            e.instruction.instruction_tokens =
                pad_tokens(vocab.tokenize(&e.instruction.instruction_text), cfg.pad_len);
        }
        let paths = episodes
            .iter()
            .map(|e| &e.trajectory_id)
            .collect::<std::collections::BTreeSet<_>>()
            .len();
        splits.push((r.split.clone(), spec.scenes, paths, episodes.len()));
        let (ep_path, gt_path) = split_files(&cfg.out_dir, &r.split);
        if let Some(dir) = ep_path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        EpisodeDataset {
            episodes,
            instruction_vocab: vocab.clone(),
        }
        .write(&ep_path)?;
        crate::dataset::write_gt(&gt_path, &r.gt)?;
    }
    std::fs::write(&stamp, cfg.to_toml()).map_err(|e| Error::io(&stamp, e))?;
    Ok(GenerationReport {
        splits,
        vocab_size: vocab.len(),
        cached: false,
    })
}

/// The episodes of one scene of a split (ids assigned later, tokens empty).
fn scene_episodes(
    cfg: &DatasetConfig,
    split: Split,
    index: u32,
    id: &str,
    trajectory_base: u64,
) -> Result<Vec<(Episode, GtEpisode)>> {
    let id = id.to_string();
    let world = cfg.scene_source(None).world(&id, &cfg.navmesh)?;
    let lookup = ObjectLookup::new(&world.scene);
    let icfg = InstructionConfig::default();
    let mut out = Vec::new();
    for k in 0..cfg.paths_per_scene(split) {
        let seed = episode_seed_base(split) + index as u64 * 100_000 + k as u64;
        let Some(path) = sample_path(&world, seed, &cfg.sampler, &cfg.motion, &cfg.expert) else {
            tracing::warn!(scene = %id, path = k, "no path found within the sampling constraints");
            continue;
        };
        let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0x1a57_2000_u64);
        let texts = generate_instructions_with(
            &world,
            &lookup,
            &path.expert.poses,
            &path.expert.actions,
            &icfg,
            &mut rng,
            cfg.instructions_per_path as usize,
        );
        let trajectory_id =
            (trajectory_base + index as u64 * cfg.paths_per_scene(split) as u64 + k as u64 + 1)
                .to_string();
        let gt = GtEpisode {
            locations: path.expert.locations(),
            actions: path.expert.actions.iter().map(|a| a.id() as u32).collect(),
            forward_steps: path.expert.forward_steps() as u32,
        };
        for text in texts {
            let episode = Episode {
                episode_id: String::new(),
                trajectory_id: trajectory_id.clone(),
                scene_id: id.clone(),
                start_position: path.start.position,
                start_rotation: path.start.rotation_xyzw(),
                info: EpisodeInfo {
                    geodesic_distance: path.geodesic as f64,
                },
                goals: vec![Goal {
                    position: path.goal,
                    radius: Some(3.0),
                }],
                instruction: Instruction {
                    instruction_text: text.text,
                    instruction_tokens: Vec::new(),
                    instruction_id: None,
                    language: None,
                },
                reference_path: path.reference_path.clone(),
            };
            out.push((episode, gt.clone()));
        }
    }
    Ok(out)
}

impl DatasetConfig {
    fn paths_per_scene(&self, split: Split) -> u32 {
        self.splits
            .iter()
            .find(|s| s.split.parse::<Split>().ok() == Some(split))
            .map_or(0, |s| s.paths_per_scene)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(dir: &Path) -> DatasetConfig {
        let spec = |split: &str, scenes, paths_per_scene| SplitSpec {
            split: split.into(),
            scenes,
            paths_per_scene,
        };
        DatasetConfig {
            out_dir: dir.to_path_buf(),
            splits: vec![spec("train", 3, 2), spec("val_unseen", 2, 2)],
            ..Default::default()
        }
    }

    #[test]
    fn generate_write_read_is_identical_and_cached() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = small(dir.path());
        let rep = generate(&cfg, false, &|_, _| {}).unwrap();
        assert!(!rep.cached);
        let (ep_path, gt_path) = split_files(dir.path(), "train");
        let a = EpisodeDataset::read(&ep_path).unwrap();
        let gt = crate::dataset::read_gt(&gt_path).unwrap();
        assert_eq!(a.episodes.len(), rep.splits[0].3);
        assert!(
            a.episodes.len() >= 12,
            "3 scenes x 2 paths x 3 instructions"
        );
        for e in &a.episodes {
            assert!(gt.contains_key(&e.episode_id));
            assert_eq!(e.instruction.instruction_tokens.len(), 200);
            assert!(e.instruction.instruction_tokens[0] != 0);
        }
        // Deterministic: a forced regeneration writes the same episodes.
        let again = generate(&cfg, true, &|_, _| {}).unwrap();
        assert_eq!(again.splits, rep.splits);
        assert_eq!(EpisodeDataset::read(&ep_path).unwrap(), a);
        // Same config again: nothing regenerated.
        assert!(generate(&cfg, false, &|_, _| {}).unwrap().cached);
    }

    #[test]
    fn episodes_on_a_directory_of_the_users_meshes() {
        use crate::procgen::{ProcgenConfig, generate_split_scene};
        let dir = tempfile::tempdir().unwrap();
        let scans = dir.path().join("scans");
        for i in 0..3 {
            let scene = generate_split_scene(Split::Train, i, &ProcgenConfig::default());
            let file = scans.join(format!("mp3d/scan{i}/scan{i}.glb"));
            std::fs::create_dir_all(file.parent().unwrap()).unwrap();
            std::fs::write(&file, crate::fixtures::habitat_style_glb(&scene)).unwrap();
        }
        let spec = |split: &str, scenes, paths_per_scene| SplitSpec {
            split: split.into(),
            scenes,
            paths_per_scene,
        };
        let cfg = DatasetConfig {
            out_dir: dir.path().join("out"),
            splits: vec![spec("train", 2, 2), spec("val_unseen", 1, 2)],
            meshes: Some(MeshScenes {
                dir: scans.clone(),
                ..Default::default()
            }),
            ..Default::default()
        };
        generate(&cfg, false, &|_, _| {}).unwrap();
        let b = crate::benchmark::Benchmark::generated(&cfg, None);
        let train = b.split("train").unwrap();
        let val = b.split("val_unseen").unwrap();
        assert!(!train.dataset.episodes.is_empty() && !val.dataset.episodes.is_empty());
        for e in &train.dataset.episodes {
            assert!(e.scene_id == "mp3d/scan0/scan0.glb" || e.scene_id == "mp3d/scan1/scan1.glb");
        }
        for e in train.dataset.episodes.iter().chain(&val.dataset.episodes) {
            let world = b.scenes.world(&e.scene_id, &b.navmesh).unwrap();
            let r = crate::evaluate::Reachability::of(&world, e);
            assert_eq!(r.problem(), None, "{e:?}");
            // No annotations survive the MP3D-style export: directions and distances only.
            assert!(
                !crate::instruction::names_landmark(&e.instruction.instruction_text),
                "{}",
                e.instruction.instruction_text
            );
        }
        assert!(
            val.dataset
                .episodes
                .iter()
                .all(|e| e.scene_id == "mp3d/scan2/scan2.glb")
        );
        // More scenes asked for than there are files: the counts are named.
        let too_many = DatasetConfig {
            splits: vec![spec("train", 3, 1), spec("val_unseen", 1, 1)],
            out_dir: dir.path().join("out2"),
            ..cfg
        };
        let e = generate(&too_many, false, &|_, _| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("holds 3"), "{e}");
    }

    #[test]
    fn config_errors_are_all_listed() {
        let text = "instructions_per_path = 0\n[[splits]]\nsplit = \"nope\"\nscenes = 0\npaths_per_scene = 1\n[sampler]\nmin_geodesic = 20.0\n";
        let e = DatasetConfig::from_toml(text, "test.toml")
            .unwrap_err()
            .to_string();
        for needle in [
            "test.toml",
            "instructions_per_path",
            "splits[0].split",
            "splits[0] (nope)",
            "sampler.min_geodesic",
        ] {
            assert!(e.contains(needle), "{needle} missing from {e}");
        }
        let e = DatasetConfig::from_toml("bogus = 1\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("bogus"), "{e}");
    }
}
