//! Training checkpoints: one directory per save, written atomically and verified on load.
//!
//! # Layout
//!
//! ```text
//! <run>/checkpoints/
//!     latest                 # one line: the name of the newest checkpoint directory
//!     step_000500/
//!         model.safetensors  # policy weights, tensor names = module paths
//!         optimizer.bpk      # AdamW state (burn optimiser record bytes), optional
//!         meta.json          # Meta: config, model shape, run state, file hashes
//! ```
//!
//! `model.safetensors` is written with the `safetensors` crate directly from the parameter
//! tensors (collected with a [`ModuleVisitor`], so names match burn's own record paths such
//! as `blocks.0.qkv.weight`). burn's `safetensors` feature was not used: it pulls in
//! burn-store and re-unifies features across the burn tree for several minutes of build time,
//! and it does not persist [`ParamId`]s. The ids are kept in the safetensors metadata header
//! (`param_ids`) so that a reloaded policy keeps the ids the optimiser state is keyed by.
//!
//! # Atomicity
//!
//! [`Checkpoint::save`] writes everything into a hidden temp directory beside the target
//! (`.tmp-<name>-…`), fsyncs every file and the directory, renames it into place, fsyncs the
//! parent and then replaces `latest` through a fsynced temp file and a rename. A crash at any
//! point leaves either no new checkpoint (only a hidden temp directory, which has no
//! `meta.json` until every other file is complete and which [`Checkpoint::list`] skips) or a
//! complete one. `meta.json` carries a SHA-256 of every other file and of itself, so
//! truncation or a flipped bit anywhere is refused by [`Checkpoint::load`].

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::{ModuleOptimizer, OptimizerRecord};
use burn::tensor::{Bytes, DType, Device, Tensor, TensorData};
use safetensors::tensor::{Dtype as StDtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::{Error, Result};
use crate::policy::{Policy, PolicyConfig};

/// The checkpoint format this code writes; loading refuses anything newer.
pub const FORMAT_VERSION: u32 = 1;
/// Weights file inside a checkpoint directory.
pub const MODEL_FILE: &str = "model.safetensors";
/// Optimiser state file inside a checkpoint directory.
pub const OPTIMIZER_FILE: &str = "optimizer.bpk";
/// Metadata file inside a checkpoint directory.
pub const META_FILE: &str = "meta.json";
/// Pointer file beside the checkpoint directories naming the newest one.
pub const LATEST_FILE: &str = "latest";
/// Sub-directory of a run directory that holds its checkpoints.
pub const CHECKPOINTS_DIR: &str = "checkpoints";
/// `format` value in the safetensors metadata header of files written here.
pub const SAFETENSORS_FORMAT: &str = "activevln-policy";

const PLACEHOLDER_HASH: &str = "0000000000000000000000000000000000000000000000000000000000000000";

/// Training stage a checkpoint was taken in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// Imitation learning.
    #[default]
    Il,
    /// Reinforcement learning (GRPO).
    Rl,
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Stage::Il => "il",
            Stage::Rl => "rl",
        })
    }
}

/// What the caller knows about the run at save time: everything besides weights and optimiser
/// state that resuming the same run needs.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    /// Optimiser steps taken so far.
    pub step: u64,
    /// Epoch (IL) counter.
    #[serde(default)]
    pub epoch: u64,
    /// Iteration (RL) counter.
    #[serde(default)]
    pub iteration: u64,
    /// Training stage.
    pub stage: Stage,
    /// Opaque RNG state words, returned unchanged on load.
    #[serde(default)]
    pub rng_state: Vec<u64>,
    /// Layout version of the shared-memory schema the run used.
    #[serde(default)]
    pub schema_version: u32,
    /// Last policy version published to the actors (RL resumes numbering after it).
    #[serde(default)]
    pub policy_version: u64,
    /// The next free task id of the stage (RL resumes numbering from it).
    #[serde(default)]
    pub next_task: u64,
    /// Free-form metrics; non-finite values are stored as `null` and read back as NaN.
    #[serde(default, with = "metrics_serde")]
    pub metrics: BTreeMap<String, f64>,
}

/// One parameter of the model-shape description.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ParamShape {
    /// Module path, e.g. `blocks.0.qkv.weight`.
    pub name: String,
    /// Dimensions.
    pub shape: Vec<usize>,
    /// Element type as a safetensors dtype name (`F32`, …).
    pub dtype: String,
}

/// Size and SHA-256 of one file of a checkpoint.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileDigest {
    /// Lower-case hex SHA-256 of the file's bytes.
    pub sha256: String,
    /// File size in bytes.
    pub bytes: u64,
}

/// The contents of `meta.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    /// Checkpoint format version ([`FORMAT_VERSION`] when written by this code).
    pub format_version: u32,
    /// The full policy configuration.
    pub config: PolicyConfig,
    /// Every parameter's name, shape and dtype, in module order.
    pub model_shape: Vec<ParamShape>,
    /// SHA-256 of the model-shape description (see [`shape_hash`]).
    pub model_shape_hash: String,
    /// Step, stage, RNG state, schema version, metrics.
    #[serde(flatten)]
    pub run: RunState,
    /// Creation time, RFC 3339 UTC.
    pub created_at: String,
    /// Creation time in milliseconds since the Unix epoch.
    pub created_at_unix_ms: u64,
    /// Every other file of the directory, by name.
    pub files: BTreeMap<String, FileDigest>,
    /// SHA-256 of this file with this field set to 64 zeros.
    pub meta_sha256: String,
}

impl Meta {
    /// Whether the checkpoint holds optimiser state.
    pub fn has_optimizer(&self) -> bool {
        self.files.contains_key(OPTIMIZER_FILE)
    }

    /// Total bytes of the checkpoint's files (meta.json excluded).
    pub fn data_bytes(&self) -> u64 {
        self.files.values().map(|f| f.bytes).sum()
    }
}

/// Saved AdamW (or any [`ModuleOptimizer`]) state, ready to be put into a fresh optimiser.
#[derive(Debug)]
pub struct OptimizerState {
    record: OptimizerRecord,
}

impl OptimizerState {
    /// Loads the state into `optimizer` (built from the same optimiser config as the run's);
    /// it attaches to the parameters of the policy returned by the same load.
    pub fn apply(self, optimizer: ModuleOptimizer) -> ModuleOptimizer {
        optimizer.load_record(self.record)
    }

    /// The raw burn record.
    pub fn into_record(self) -> OptimizerRecord {
        self.record
    }
}

/// The outcome of checking one file against `meta.json`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FileStatus {
    /// Size and hash match.
    Ok,
    /// The file does not exist or cannot be read.
    Unreadable(String),
    /// The size differs (truncated or extended).
    WrongSize {
        /// Bytes recorded in meta.json.
        expected: u64,
        /// Bytes on disk.
        actual: u64,
    },
    /// The size matches but the content hash does not.
    WrongHash {
        /// Hash recorded in meta.json.
        expected: String,
        /// Hash of the file on disk.
        actual: String,
    },
}

impl std::fmt::Display for FileStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FileStatus::Ok => f.write_str("ok"),
            FileStatus::Unreadable(e) => write!(f, "unreadable: {e}"),
            FileStatus::WrongSize { expected, actual } => {
                write!(
                    f,
                    "truncated or resized: {actual} bytes, expected {expected}"
                )
            }
            FileStatus::WrongHash { expected, actual } => {
                write!(f, "sha256 mismatch: {actual}, expected {expected}")
            }
        }
    }
}

/// The result of [`Checkpoint::verify`]: a readable `meta.json` and the status of every file it
/// lists.
#[derive(Clone, Debug)]
pub struct Verification {
    /// The parsed, self-consistent metadata.
    pub meta: Meta,
    /// One entry per file listed in `meta.json`, in name order.
    pub files: Vec<(String, FileStatus)>,
}

impl Verification {
    /// Whether every file matched.
    pub fn is_ok(&self) -> bool {
        self.files.iter().all(|(_, s)| *s == FileStatus::Ok)
    }
}

/// One checkpoint directory of a run, as [`Checkpoint::list`] reports it.
#[derive(Clone, Debug)]
pub struct ListEntry {
    /// Directory name (`step_000500`).
    pub name: String,
    /// Full path.
    pub path: PathBuf,
    /// Metadata, or why it could not be read.
    pub meta: std::result::Result<Meta, String>,
    /// Bytes of all files in the directory.
    pub bytes: u64,
    /// Whether `latest` names this directory.
    pub is_latest: bool,
}

/// One tensor read from a safetensors file, as f32.
#[derive(Clone, Debug)]
pub struct NamedTensor {
    /// Module path.
    pub name: String,
    /// Dimensions.
    pub shape: Vec<usize>,
    /// Values in row-major order.
    pub values: Vec<f32>,
}

/// Per-tensor comparison in a [`CheckpointDiff`].
#[derive(Clone, Debug, PartialEq)]
pub enum TensorDiff {
    /// Same shape: L2 norm of `b - a` and the largest `|b - a|`.
    Values {
        /// Module path.
        name: String,
        /// `‖b − a‖₂`.
        l2: f64,
        /// `max |b − a|`.
        max_abs: f64,
        /// `‖a‖₂`, for scale.
        norm_a: f64,
    },
    /// Present in both with different shapes.
    Shape {
        /// Module path.
        name: String,
        /// Shape in `a`.
        a: Vec<usize>,
        /// Shape in `b`.
        b: Vec<usize>,
    },
    /// Present only in `a`.
    OnlyA(String),
    /// Present only in `b`.
    OnlyB(String),
}

/// The differences between two checkpoints ([`Checkpoint::diff`]).
#[derive(Clone, Debug)]
pub struct CheckpointDiff {
    /// Config fields that differ: `(field, value in a, value in b)` as JSON.
    pub config: Vec<(String, String, String)>,
    /// Run-state fields that differ (step, stage, …): `(field, a, b)`.
    pub run: Vec<(String, String, String)>,
    /// One entry per tensor name in either checkpoint, in name order.
    pub tensors: Vec<TensorDiff>,
    /// Every metric in either checkpoint: `(name, a, b)`.
    pub metrics: Vec<(String, Option<f64>, Option<f64>)>,
}

/// Saving, loading, verifying, listing, exporting and comparing checkpoints. All functions are
/// associated; the type holds nothing.
#[derive(Clone, Copy, Debug)]
pub struct Checkpoint;

/// Where a simulated crash stops [`Checkpoint::save`] (tests only).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum CrashPoint {
    AfterModel,
    BeforeRename,
    BeforeLatest,
}

impl Checkpoint {
    /// `<run_dir>/checkpoints/step_<step:06>`.
    pub fn step_dir(run_dir: &Path, step: u64) -> PathBuf {
        run_dir
            .join(CHECKPOINTS_DIR)
            .join(format!("step_{step:06}"))
    }

    /// Saves `policy` (and `optimizer` unless `None`, e.g. for export) with `run` into the
    /// checkpoint directory `dir`, atomically, replacing an existing one, and points the
    /// `latest` file beside it at `dir`. Returns the written metadata.
    pub fn save(
        dir: &Path,
        policy: &Policy,
        optimizer: Option<&ModuleOptimizer>,
        run: &RunState,
    ) -> Result<Meta> {
        Self::save_inner(dir, policy, optimizer, run, None, true)
    }

    /// [`Self::save`] without optimiser state that leaves the `latest` file alone: for weights
    /// that are not the run's training state (an average of checkpoints, a weight EMA).
    pub fn save_detached(dir: &Path, policy: &Policy, run: &RunState) -> Result<Meta> {
        Self::save_inner(dir, policy, None, run, None, false)
    }

    /// [`Self::save`] into [`Self::step_dir`]`(run_dir, run.step)`; returns the directory.
    pub fn save_step(
        run_dir: &Path,
        policy: &Policy,
        optimizer: Option<&ModuleOptimizer>,
        run: &RunState,
    ) -> Result<(PathBuf, Meta)> {
        let dir = Self::step_dir(run_dir, run.step);
        let meta = Self::save(&dir, policy, optimizer, run)?;
        Ok((dir, meta))
    }

    fn save_inner(
        dir: &Path,
        policy: &Policy,
        optimizer: Option<&ModuleOptimizer>,
        run: &RunState,
        crash: Option<CrashPoint>,
        point_latest: bool,
    ) -> Result<Meta> {
        let (parent, name) = split_dir(dir)?;
        fs::create_dir_all(&parent).map_err(|e| io_err(&parent, e))?;
        let tmp = parent.join(format!(".tmp-{name}-{}", unique_suffix()));
        fs::create_dir(&tmp).map_err(|e| io_err(&tmp, e))?;
        let written = Self::write_contents(&tmp, policy, optimizer, run, crash);
        let meta = match written {
            Ok(meta) => meta,
            Err(e) => {
                // A simulated crash leaves its debris behind, as a real one would.
                if crash.is_none() {
                    let _ = fs::remove_dir_all(&tmp);
                }
                return Err(e);
            }
        };
        if crash == Some(CrashPoint::BeforeRename) {
            return Err(simulated_crash());
        }
        let result = (|| {
            if dir.exists() {
                let old = parent.join(format!(".old-{name}-{}", unique_suffix()));
                fs::rename(dir, &old).map_err(|e| io_err(dir, e))?;
                fs::rename(&tmp, dir).map_err(|e| io_err(dir, e))?;
                fs::remove_dir_all(&old).map_err(|e| io_err(&old, e))?;
            } else {
                fs::rename(&tmp, dir).map_err(|e| io_err(dir, e))?;
            }
            sync_dir(&parent)
        })();
        if let Err(e) = result {
            let _ = fs::remove_dir_all(&tmp);
            return Err(e);
        }
        if crash == Some(CrashPoint::BeforeLatest) {
            return Err(simulated_crash());
        }
        if point_latest {
            write_atomic(&parent.join(LATEST_FILE), format!("{name}\n").as_bytes())?;
        }
        Ok(meta)
    }

    fn write_contents(
        tmp: &Path,
        policy: &Policy,
        optimizer: Option<&ModuleOptimizer>,
        run: &RunState,
        crash: Option<CrashPoint>,
    ) -> Result<Meta> {
        let tensors = collect_tensors(policy);
        let model_shape = describe(&tensors);
        let model_shape_hash = shape_hash(&model_shape);
        let mut header = base_header(policy.config(), &model_shape_hash)?;
        let ids: BTreeMap<&str, String> = tensors
            .iter()
            .map(|t| (t.path.as_str(), t.id.val().to_string()))
            .collect();
        header.insert("param_ids".to_owned(), to_json(&ids)?);
        let model = encode_safetensors(&tensors, header)?;
        let mut files = BTreeMap::new();
        write_synced(&tmp.join(MODEL_FILE), &model)?;
        files.insert(MODEL_FILE.to_owned(), digest(&model));
        drop(model);
        if crash == Some(CrashPoint::AfterModel) {
            return Err(simulated_crash());
        }
        if let Some(optimizer) = optimizer {
            let bytes = optimizer.into_bytes()?;
            write_synced(&tmp.join(OPTIMIZER_FILE), &bytes[..])?;
            files.insert(OPTIMIZER_FILE.to_owned(), digest(&bytes[..]));
        }
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or_default();
        let mut meta = Meta {
            format_version: FORMAT_VERSION,
            config: policy.config().clone(),
            model_shape,
            model_shape_hash,
            run: run.clone(),
            created_at: rfc3339(now.as_secs()),
            created_at_unix_ms: now.as_millis() as u64,
            files,
            meta_sha256: PLACEHOLDER_HASH.to_owned(),
        };
        let text = serde_json::to_string_pretty(&meta)
            .map_err(|e| Error::InvalidCheckpoint(format!("cannot encode meta.json: {e}")))?;
        let hash = hex(&Sha256::digest(text.as_bytes()));
        let text = text.replacen(
            &meta_hash_field(PLACEHOLDER_HASH),
            &meta_hash_field(&hash),
            1,
        );
        meta.meta_sha256 = hash;
        write_synced(&tmp.join(META_FILE), text.as_bytes())?;
        sync_dir(tmp)?;
        Ok(meta)
    }

    /// Reads and checks `meta.json` only: it parses, its own hash matches and its format is
    /// not newer than [`FORMAT_VERSION`]. The data files are not read.
    pub fn read_meta(dir: &Path) -> Result<Meta> {
        let path = dir.join(META_FILE);
        let raw = fs::read(&path).map_err(|e| io_err(&path, e))?;
        let corrupt = |reason: String| Error::CorruptFile {
            path: path.clone(),
            reason,
        };
        let text = String::from_utf8(raw).map_err(|_| corrupt("not UTF-8".to_owned()))?;
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| corrupt(format!("not JSON: {e}")))?;
        let version = value
            .get("format_version")
            .and_then(serde_json::Value::as_u64)
            .ok_or_else(|| corrupt("no format_version".to_owned()))?;
        if version > u64::from(FORMAT_VERSION) {
            return Err(Error::UnsupportedFormat {
                path: path.clone(),
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let stored = value
            .get("meta_sha256")
            .and_then(serde_json::Value::as_str)
            .ok_or_else(|| corrupt("no meta_sha256".to_owned()))?
            .to_owned();
        let field = meta_hash_field(&stored);
        if !text.contains(&field) {
            return Err(corrupt(
                "meta_sha256 field is not in canonical form".to_owned(),
            ));
        }
        let canonical = text.replacen(&field, &meta_hash_field(PLACEHOLDER_HASH), 1);
        let actual = hex(&Sha256::digest(canonical.as_bytes()));
        if actual != stored {
            return Err(corrupt(format!(
                "sha256 mismatch: {actual}, expected {stored}"
            )));
        }
        serde_json::from_value(value).map_err(|e| corrupt(format!("bad metadata: {e}")))
    }

    /// Re-hashes every file `meta.json` lists and reports each one's status. Fails only when
    /// `meta.json` itself is missing, corrupt or of a newer format.
    pub fn verify(dir: &Path) -> Result<Verification> {
        let meta = Self::read_meta(dir)?;
        let files = meta
            .files
            .iter()
            .map(|(name, want)| {
                let status = match fs::read(dir.join(name)) {
                    Ok(bytes) => check_file(&bytes, want),
                    Err(e) => FileStatus::Unreadable(e.to_string()),
                };
                (name.clone(), status)
            })
            .collect();
        Ok(Verification { meta, files })
    }

    /// Reads a file listed in `meta` and refuses it unless size and hash match.
    fn read_verified(dir: &Path, meta: &Meta, name: &str) -> Result<Vec<u8>> {
        let path = dir.join(name);
        let want = meta.files.get(name).ok_or_else(|| Error::CorruptFile {
            path: path.clone(),
            reason: "not listed in meta.json".to_owned(),
        })?;
        let bytes = fs::read(&path).map_err(|e| io_err(&path, e))?;
        match check_file(&bytes, want) {
            FileStatus::Ok => Ok(bytes),
            status => Err(Error::CorruptFile {
                path,
                reason: status.to_string(),
            }),
        }
    }

    /// Loads a checkpoint onto `device` with the configuration it was saved with: the policy
    /// (with the parameter ids the optimiser state refers to), the optimiser state if saved,
    /// and the metadata (step, stage, RNG state, …). Every file is verified first.
    pub fn load(dir: &Path, device: &Device) -> Result<(Policy, Option<OptimizerState>, Meta)> {
        let meta = Self::read_meta(dir)?;
        let config = meta.config.clone();
        Self::load_checked(dir, meta, &config, device)
    }

    /// [`Self::load`] into a policy built from `config` (the caller's expectation, e.g. the
    /// run's config file with `freeze_encoder` changed). Refused, naming both shapes of every
    /// differing parameter, when the checkpoint's weights do not fit that architecture.
    pub fn load_with_config(
        dir: &Path,
        config: &PolicyConfig,
        device: &Device,
    ) -> Result<(Policy, Option<OptimizerState>, Meta)> {
        let meta = Self::read_meta(dir)?;
        Self::load_checked(dir, meta, config, device)
    }

    fn load_checked(
        dir: &Path,
        meta: Meta,
        config: &PolicyConfig,
        device: &Device,
    ) -> Result<(Policy, Option<OptimizerState>, Meta)> {
        // Hash every file before using any of them.
        let model = Self::read_verified(dir, &meta, MODEL_FILE)?;
        let optimizer = if meta.has_optimizer() {
            Some(Self::read_verified(dir, &meta, OPTIMIZER_FILE)?)
        } else {
            None
        };
        if shape_hash(&meta.model_shape) != meta.model_shape_hash {
            return Err(Error::CorruptFile {
                path: dir.join(META_FILE),
                reason: "model_shape_hash does not match model_shape".to_owned(),
            });
        }
        let policy = Policy::new(config, device)?;
        let expected = lazy_shapes(&policy);
        if let Some(details) = shape_differences(&meta.model_shape, &expected) {
            return Err(Error::ModelShapeMismatch {
                path: dir.to_path_buf(),
                details: with_config_differences(details, &meta.config, config),
            });
        }
        let model_path = dir.join(MODEL_FILE);
        let policy = apply_safetensors(policy, &model, &model_path)?;
        let optimizer =
            match optimizer {
                Some(bytes) => {
                    let record = OptimizerRecord::from_bytes(Bytes::from_bytes_vec(bytes))
                        .map_err(|e| Error::CorruptFile {
                            path: dir.join(OPTIMIZER_FILE),
                            reason: e.to_string(),
                        })?;
                    Some(OptimizerState { record })
                }
                None => None,
            };
        Ok((policy, optimizer, meta))
    }

    /// The checkpoints directory of `run_dir`: `run_dir/checkpoints` when that exists, else
    /// `run_dir` itself (so both a run and its checkpoints directory are accepted).
    pub fn checkpoints_dir(run_dir: &Path) -> PathBuf {
        let sub = run_dir.join(CHECKPOINTS_DIR);
        if sub.is_dir() {
            sub
        } else {
            run_dir.to_path_buf()
        }
    }

    /// Resumes a run: [`Self::load`] of the checkpoint `latest` points at, or `None` when the
    /// run has no `latest` yet (`run_dir` as in [`Self::checkpoints_dir`]).
    #[allow(clippy::type_complexity)]
    pub fn load_latest(
        run_dir: &Path,
        device: &Device,
    ) -> Result<Option<(PathBuf, Policy, Option<OptimizerState>, Meta)>> {
        let Some(dir) = Self::latest(run_dir)? else {
            return Ok(None);
        };
        let (policy, optimizer, meta) = Self::load(&dir, device)?;
        Ok(Some((dir, policy, optimizer, meta)))
    }

    /// The newest readable checkpoint of `stage` with optimiser state in the run (by step, then
    /// iteration), if any. A resume picks its stage's own: an RL checkpoint is newer than the IL ones it started
    /// from, yet IL resumes from the last IL one.
    pub fn latest_of_stage(run_dir: &Path, stage: Stage) -> Result<Option<PathBuf>> {
        if !Self::checkpoints_dir(run_dir).is_dir() {
            return Ok(None);
        }
        let newest = Self::list(run_dir)?
            .into_iter()
            .filter_map(|e| match e.meta {
                // Only a checkpoint with optimiser state can resume training (averaged and
                // EMA checkpoints have none).
                Ok(m) if m.run.stage == stage && m.has_optimizer() => {
                    Some(((m.run.step, m.run.iteration), e.path))
                }
                Ok(_) => None,
                Err(why) => {
                    tracing::warn!("skipping checkpoint {}: {why}", e.path.display());
                    None
                }
            })
            .max_by(|a, b| a.0.cmp(&b.0));
        Ok(newest.map(|(_, p)| p))
    }

    /// The checkpoint `latest` points at, if any (`run_dir` as in [`Self::checkpoints_dir`]).
    pub fn latest(run_dir: &Path) -> Result<Option<PathBuf>> {
        let base = Self::checkpoints_dir(run_dir);
        let path = base.join(LATEST_FILE);
        match fs::read_to_string(&path) {
            Ok(text) => {
                let name = text.trim();
                if name.is_empty() || name.contains('/') || name.starts_with('.') {
                    return Err(Error::CorruptFile {
                        path,
                        reason: format!("bad checkpoint name {name:?}"),
                    });
                }
                Ok(Some(base.join(name)))
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(io_err(&path, e)),
        }
    }

    /// Every checkpoint directory of a run (hidden temp directories skipped), ordered by step
    /// then name.
    pub fn list(run_dir: &Path) -> Result<Vec<ListEntry>> {
        let base = Self::checkpoints_dir(run_dir);
        let latest = Self::latest(run_dir)
            .ok()
            .flatten()
            .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()));
        let mut out = Vec::new();
        for entry in fs::read_dir(&base).map_err(|e| io_err(&base, e))? {
            let entry = entry.map_err(|e| io_err(&base, e))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let path = entry.path();
            if name.starts_with('.') || !path.is_dir() {
                continue;
            }
            let bytes = dir_bytes(&path);
            let meta = Self::read_meta(&path).map_err(|e| e.to_string());
            if meta.is_err() && !path.join(META_FILE).exists() {
                continue; // not a checkpoint directory
            }
            out.push(ListEntry {
                is_latest: latest.as_deref() == Some(name.as_str()),
                name,
                path,
                meta,
                bytes,
            });
        }
        out.sort_by(|a, b| {
            let step = |e: &ListEntry| e.meta.as_ref().map(|m| m.run.step).unwrap_or(u64::MAX);
            step(a).cmp(&step(b)).then_with(|| a.name.cmp(&b.name))
        });
        Ok(out)
    }

    /// Writes a standalone safetensors file of the checkpoint's weights to `out` (atomically),
    /// after verifying the checkpoint. The metadata header holds `format`, `format_version`,
    /// `policy_config` (JSON), `model_shape_hash`, `step`, `stage` and `metrics` (JSON).
    pub fn export(dir: &Path, out: &Path) -> Result<Meta> {
        let meta = Self::read_meta(dir)?;
        let model = Self::read_verified(dir, &meta, MODEL_FILE)?;
        let model_path = dir.join(MODEL_FILE);
        let st = SafeTensors::deserialize(&model).map_err(|e| Error::CorruptFile {
            path: model_path.clone(),
            reason: e.to_string(),
        })?;
        let mut header = base_header(&meta.config, &meta.model_shape_hash)?;
        header.insert("step".to_owned(), meta.run.step.to_string());
        header.insert("stage".to_owned(), meta.run.stage.to_string());
        header.insert("metrics".to_owned(), metrics_json(&meta.run.metrics)?);
        let views: Vec<(String, TensorView<'_>)> = st.tensors();
        let bytes = safetensors::serialize(views, Some(header))
            .map_err(|e| Error::Safetensors(e.to_string()))?;
        if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
            fs::create_dir_all(parent).map_err(|e| io_err(parent, e))?;
        }
        write_atomic(out, &bytes)?;
        Ok(meta)
    }

    /// Averages the weights of the checkpoints `dirs` parameter by parameter, with equal
    /// weights, and saves the mean to `out` without optimiser state and without touching any
    /// `latest` file. (The mean of a run's late checkpoints — checkpoint averaging, as in SWA —
    /// smooths the noise of the last updates.) Every input is verified and must have the last
    /// one's model shape (else refused with both shapes named); the saved run state is the last
    /// input's, its metrics replaced by `averaged_checkpoints`.
    pub fn average(dirs: &[PathBuf], out: &Path, device: &Device) -> Result<Meta> {
        let Some(last) = dirs.last() else {
            return Err(Error::InvalidCheckpoint(
                "averaging needs at least one checkpoint".to_owned(),
            ));
        };
        // Every weight is replaced below, and every input (this one too) is verified there.
        let meta = Self::read_meta(last)?;
        let policy = Policy::new(&meta.config, device)?;
        let expected: Vec<(String, Vec<usize>)> = meta
            .model_shape
            .iter()
            .map(|p| (p.name.clone(), p.shape.clone()))
            .collect();
        let mut sums: Vec<(String, Vec<usize>, Vec<f64>)> = Vec::new();
        for dir in dirs {
            let (m, tensors) = Self::read_tensors(dir)?;
            if let Some(details) = shape_differences(&m.model_shape, &expected) {
                return Err(Error::ModelShapeMismatch {
                    path: dir.clone(),
                    details: with_config_differences(details, &m.config, &meta.config),
                });
            }
            if sums.is_empty() {
                sums = tensors
                    .iter()
                    .map(|t| (t.name.clone(), t.shape.clone(), vec![0.0; t.values.len()]))
                    .collect();
            }
            // Same shapes, and both lists are in name order.
            for ((_, _, acc), t) in sums.iter_mut().zip(&tensors) {
                for (a, &v) in acc.iter_mut().zip(&t.values) {
                    *a += f64::from(v);
                }
            }
        }
        let n = dirs.len() as f64;
        let mean: Vec<NamedTensor> = sums
            .into_iter()
            .map(|(name, shape, acc)| NamedTensor {
                name,
                shape,
                values: acc.iter().map(|a| (a / n) as f32).collect(),
            })
            .collect();
        let policy = with_float_weights(policy, &mean, out)?;
        let mut run = meta.run.clone();
        run.metrics = BTreeMap::from([("averaged_checkpoints".to_owned(), n)]);
        Self::save_detached(out, &policy, &run)
    }

    /// Reads the weights of a verified checkpoint as f32 tensors, in name order.
    pub fn read_tensors(dir: &Path) -> Result<(Meta, Vec<NamedTensor>)> {
        let meta = Self::read_meta(dir)?;
        let model = Self::read_verified(dir, &meta, MODEL_FILE)?;
        let tensors = read_safetensors_f32(&model, &dir.join(MODEL_FILE))?;
        Ok((meta, tensors))
    }

    /// Compares two checkpoints: config, run state, every tensor and every metric.
    pub fn diff(a: &Path, b: &Path) -> Result<CheckpointDiff> {
        let (meta_a, ta) = Self::read_tensors(a)?;
        let (meta_b, tb) = Self::read_tensors(b)?;
        let config = json_differences(&to_value(&meta_a.config)?, &to_value(&meta_b.config)?);
        let mut run_a = to_value(&meta_a.run)?;
        let mut run_b = to_value(&meta_b.run)?;
        for v in [&mut run_a, &mut run_b] {
            if let Some(obj) = v.as_object_mut() {
                obj.remove("metrics");
            }
        }
        let run = json_differences(&run_a, &run_b);
        let mut by_name: BTreeMap<&str, (Option<&NamedTensor>, Option<&NamedTensor>)> =
            BTreeMap::new();
        for t in &ta {
            by_name.entry(&t.name).or_default().0 = Some(t);
        }
        for t in &tb {
            by_name.entry(&t.name).or_default().1 = Some(t);
        }
        let tensors = by_name
            .into_iter()
            .map(|(name, pair)| match pair {
                (Some(x), Some(y)) if x.shape != y.shape => TensorDiff::Shape {
                    name: name.to_owned(),
                    a: x.shape.clone(),
                    b: y.shape.clone(),
                },
                (Some(x), Some(y)) => {
                    let (mut sq, mut max_abs, mut norm) = (0f64, 0f64, 0f64);
                    for (p, q) in x.values.iter().zip(&y.values) {
                        let d = f64::from(*q) - f64::from(*p);
                        sq += d * d;
                        max_abs = max_abs.max(d.abs());
                        norm += f64::from(*p) * f64::from(*p);
                    }
                    TensorDiff::Values {
                        name: name.to_owned(),
                        l2: sq.sqrt(),
                        max_abs,
                        norm_a: norm.sqrt(),
                    }
                }
                (Some(_), None) => TensorDiff::OnlyA(name.to_owned()),
                _ => TensorDiff::OnlyB(name.to_owned()),
            })
            .collect();
        let keys: BTreeSet<&String> = meta_a
            .run
            .metrics
            .keys()
            .chain(meta_b.run.metrics.keys())
            .collect();
        let metrics = keys
            .into_iter()
            .map(|k| {
                (
                    k.clone(),
                    meta_a.run.metrics.get(k).copied(),
                    meta_b.run.metrics.get(k).copied(),
                )
            })
            .collect();
        Ok(CheckpointDiff {
            config,
            run,
            tensors,
            metrics,
        })
    }
}

/// SHA-256 (hex) of a model-shape description: one `name dtype [d0, d1, …]` line per
/// parameter, in order.
pub fn shape_hash(shape: &[ParamShape]) -> String {
    let mut h = Sha256::new();
    for p in shape {
        h.update(format!("{} {} {:?}\n", p.name, p.dtype, p.shape).as_bytes());
    }
    hex(&h.finalize())
}

/// The model-shape description of `policy` (reads the parameter values to learn dtypes).
pub fn model_shape(policy: &Policy) -> Vec<ParamShape> {
    describe(&collect_tensors(policy))
}

/// Reads every tensor of a safetensors buffer as f32 (F32, F64, F16 and BF16 are converted).
/// `path` names the source in errors.
pub fn read_safetensors_f32(bytes: &[u8], path: &Path) -> Result<Vec<NamedTensor>> {
    let corrupt = |reason: String| Error::CorruptFile {
        path: path.to_path_buf(),
        reason,
    };
    let st = SafeTensors::deserialize(bytes).map_err(|e| corrupt(e.to_string()))?;
    let mut out: Vec<NamedTensor> = st
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            let values = view_to_f32(&view)
                .ok_or_else(|| corrupt(format!("{name}: unsupported dtype {}", view.dtype())))?;
            Ok(NamedTensor {
                name,
                shape: view.shape().to_vec(),
                values,
            })
        })
        .collect::<Result<_>>()?;
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Tensors ↔ safetensors

/// One parameter tensor with its module path and id.
struct CollectedTensor {
    path: String,
    id: ParamId,
    data: TensorData,
}

/// Collects float parameters by module path, exactly as burn's own record collector does.
#[derive(Default)]
struct Collector {
    path: Vec<String>,
    tensors: Vec<CollectedTensor>,
}

impl ModuleVisitor for Collector {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.tensors.push(CollectedTensor {
            path: self.path.join("."),
            id: param.id,
            data: param.transform_for_save().val().into_data(),
        });
    }
}

/// Shapes of a module's float parameters without materialising them (dtype reported as the
/// checkpoint's, which is not compared).
#[derive(Default)]
struct ShapeCollector {
    path: Vec<String>,
    shapes: Vec<(String, Vec<usize>)>,
}

impl ModuleVisitor for ShapeCollector {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.shapes
            .push((self.path.join("."), param.lazy_shape().to_vec()));
    }
}

/// Replaces float parameters with tensors by module path, keeping recorded ids.
struct Loader {
    path: Vec<String>,
    tensors: HashMap<String, (TensorData, Option<ParamId>)>,
    problems: Vec<String>,
}

impl ModuleMapper for Loader {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let path = self.path.join(".");
        let Some((data, id)) = self.tensors.remove(&path) else {
            self.problems.push(format!("{path}: missing from the file"));
            return param;
        };
        let want = param.lazy_shape().to_vec();
        if data.shape().as_slice() != want.as_slice() {
            self.problems.push(format!(
                "{path}: file {:?} vs model {want:?}",
                data.shape().as_slice()
            ));
            return param;
        }
        let device = param.lazy_device();
        let dtype = data.dtype();
        let tensor = Tensor::from_data(data, (&device, dtype));
        let id = id.unwrap_or(param.id);
        param.transform_for_load(tensor, id)
    }
}

fn collect_tensors(policy: &Policy) -> Vec<CollectedTensor> {
    let mut c = Collector::default();
    policy.visit(&mut c);
    c.tensors
}

fn lazy_shapes(policy: &Policy) -> Vec<(String, Vec<usize>)> {
    let mut c = ShapeCollector::default();
    policy.visit(&mut c);
    c.shapes
}

fn describe(tensors: &[CollectedTensor]) -> Vec<ParamShape> {
    tensors
        .iter()
        .map(|t| ParamShape {
            name: t.path.clone(),
            shape: t.data.shape().to_vec(),
            dtype: st_dtype(t.data.dtype())
                .map_or_else(|| format!("{:?}", t.data.dtype()), |d| d.to_string()),
        })
        .collect()
}

fn st_dtype(d: DType) -> Option<StDtype> {
    Some(match d {
        DType::F64 => StDtype::F64,
        DType::F32 | DType::Flex32 => StDtype::F32,
        DType::F16 => StDtype::F16,
        DType::BF16 => StDtype::BF16,
        DType::I64 => StDtype::I64,
        DType::I32 => StDtype::I32,
        DType::I16 => StDtype::I16,
        DType::I8 => StDtype::I8,
        DType::U64 => StDtype::U64,
        DType::U32 => StDtype::U32,
        DType::U16 => StDtype::U16,
        DType::U8 => StDtype::U8,
        _ => return None,
    })
}

fn burn_dtype(d: StDtype) -> Option<DType> {
    Some(match d {
        StDtype::F64 => DType::F64,
        StDtype::F32 => DType::F32,
        StDtype::F16 => DType::F16,
        StDtype::BF16 => DType::BF16,
        StDtype::I64 => DType::I64,
        StDtype::I32 => DType::I32,
        StDtype::I16 => DType::I16,
        StDtype::I8 => DType::I8,
        StDtype::U64 => DType::U64,
        StDtype::U32 => DType::U32,
        StDtype::U16 => DType::U16,
        StDtype::U8 => DType::U8,
        _ => return None,
    })
}

/// The metadata header every policy safetensors file gets.
fn base_header(config: &PolicyConfig, shape_hash: &str) -> Result<HashMap<String, String>> {
    let mut h = HashMap::new();
    h.insert("format".to_owned(), SAFETENSORS_FORMAT.to_owned());
    h.insert("format_version".to_owned(), FORMAT_VERSION.to_string());
    h.insert("policy_config".to_owned(), to_json(config)?);
    h.insert("model_shape_hash".to_owned(), shape_hash.to_owned());
    Ok(h)
}

fn encode_safetensors(
    tensors: &[CollectedTensor],
    header: HashMap<String, String>,
) -> Result<Vec<u8>> {
    let views = tensors
        .iter()
        .map(|t| {
            let dtype = st_dtype(t.data.dtype()).ok_or_else(|| {
                Error::Safetensors(format!(
                    "{}: unsupported dtype {:?}",
                    t.path,
                    t.data.dtype()
                ))
            })?;
            let view = TensorView::new(dtype, t.data.shape().to_vec(), t.data.as_bytes())
                .map_err(|e| Error::Safetensors(format!("{}: {e}", t.path)))?;
            Ok((t.path.clone(), view))
        })
        .collect::<Result<Vec<_>>>()?;
    safetensors::serialize(views, Some(header)).map_err(|e| Error::Safetensors(e.to_string()))
}

fn apply_safetensors(policy: Policy, bytes: &[u8], path: &Path) -> Result<Policy> {
    let corrupt = |reason: String| Error::CorruptFile {
        path: path.to_path_buf(),
        reason,
    };
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| corrupt(e.to_string()))?;
    let ids: BTreeMap<String, String> =
        match header.metadata().as_ref().and_then(|m| m.get("param_ids")) {
            Some(json) => {
                serde_json::from_str(json).map_err(|e| corrupt(format!("param_ids: {e}")))?
            }
            None => BTreeMap::new(),
        };
    let st = SafeTensors::deserialize(bytes).map_err(|e| corrupt(e.to_string()))?;
    let mut tensors = HashMap::new();
    for (name, view) in st.tensors() {
        let dtype = burn_dtype(view.dtype())
            .ok_or_else(|| corrupt(format!("{name}: unsupported dtype {}", view.dtype())))?;
        let data = if dtype == DType::F32 {
            let values = view_to_f32(&view).unwrap_or_default();
            TensorData::new(values, view.shape().to_vec())
        } else {
            TensorData::from_bytes_vec(view.data().to_vec(), view.shape().to_vec(), dtype)
        };
        let id = ids
            .get(&name)
            .and_then(|s| s.parse::<u64>().ok())
            .map(ParamId::from);
        tensors.insert(name, (data, id));
    }
    load_tensors(policy, tensors, path)
}

/// `policy` with its float parameters replaced by `tensors` (by module path), refused naming
/// `path` and every parameter that is missing, extra or of another shape.
fn load_tensors(
    policy: Policy,
    tensors: HashMap<String, (TensorData, Option<ParamId>)>,
    path: &Path,
) -> Result<Policy> {
    let mut loader = Loader {
        path: Vec::new(),
        tensors,
        problems: Vec::new(),
    };
    let policy = policy.map(&mut loader);
    let mut unused: Vec<&String> = loader.tensors.keys().collect();
    unused.sort();
    for name in unused {
        loader
            .problems
            .push(format!("{name}: in the file but not in the model"));
    }
    if loader.problems.is_empty() {
        Ok(policy)
    } else {
        Err(Error::CorruptFile {
            path: path.to_path_buf(),
            reason: loader.problems.join("; "),
        })
    }
}

/// The policy's float parameters as f32 tensors, in name order (as [`Checkpoint::read_tensors`]
/// gives a checkpoint's).
pub(crate) fn float_weights(policy: &Policy) -> Vec<NamedTensor> {
    let mut out: Vec<NamedTensor> = collect_tensors(policy)
        .into_iter()
        .map(|t| NamedTensor {
            name: t.path,
            shape: t.data.shape().to_vec(),
            values: t
                .data
                .convert::<f32>()
                .try_to_vec::<f32>()
                .expect("converted to f32"),
        })
        .collect();
    out.sort_by(|a, b| a.name.cmp(&b.name));
    out
}

/// `policy` with its float parameters set to `weights` (parameter ids kept); `origin` names
/// the weights' source in errors.
pub(crate) fn with_float_weights(
    policy: Policy,
    weights: &[NamedTensor],
    origin: &Path,
) -> Result<Policy> {
    let tensors = weights
        .iter()
        .map(|t| {
            let data = TensorData::new(t.values.clone(), t.shape.clone());
            (t.name.clone(), (data, None))
        })
        .collect();
    load_tensors(policy, tensors, origin)
}

fn view_to_f32(view: &TensorView<'_>) -> Option<Vec<f32>> {
    let d = view.data();
    Some(match view.dtype() {
        StDtype::F32 => d
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        StDtype::F64 => d
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8-byte chunk")) as f32)
            .collect(),
        StDtype::BF16 => d
            .chunks_exact(2)
            .map(|c| f32::from_bits(u32::from(u16::from_le_bytes([c[0], c[1]])) << 16))
            .collect(),
        StDtype::F16 => d
            .chunks_exact(2)
            .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
            .collect(),
        _ => return None,
    })
}

fn f16_to_f32(h: u16) -> f32 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = i32::from((h >> 10) & 0x1f);
    let frac = f32::from(h & 0x3ff);
    sign * match exp {
        0 => frac * 2f32.powi(-24),
        31 if frac == 0.0 => f32::INFINITY,
        31 => f32::NAN,
        e => (1.0 + frac / 1024.0) * 2f32.powi(e - 15),
    }
}

// ---------------------------------------------------------------------------------------------
// Shape comparison

/// `None` when names and shapes agree, else one `name: checkpoint [..] vs model [..]` entry per
/// differing parameter (at most 12, then a count) and both shape hashes.
fn shape_differences(ckpt: &[ParamShape], model: &[(String, Vec<usize>)]) -> Option<String> {
    let model_map: BTreeMap<&str, &Vec<usize>> =
        model.iter().map(|(n, s)| (n.as_str(), s)).collect();
    let ckpt_map: BTreeMap<&str, &Vec<usize>> =
        ckpt.iter().map(|p| (p.name.as_str(), &p.shape)).collect();
    let mut diffs = Vec::new();
    for p in ckpt {
        match model_map.get(p.name.as_str()) {
            Some(s) if **s == p.shape => {}
            Some(s) => diffs.push(format!(
                "{}: checkpoint {:?} vs model {s:?}",
                p.name, p.shape
            )),
            None => diffs.push(format!(
                "{}: checkpoint {:?} vs model absent",
                p.name, p.shape
            )),
        }
    }
    for (name, s) in model {
        if !ckpt_map.contains_key(name.as_str()) {
            diffs.push(format!("{name}: checkpoint absent vs model {s:?}"));
        }
    }
    if diffs.is_empty() {
        return None;
    }
    let n = diffs.len();
    let mut text = diffs.into_iter().take(12).collect::<Vec<_>>().join("; ");
    if n > 12 {
        text.push_str(&format!("; and {} more", n - 12));
    }
    let model_desc: Vec<ParamShape> = model
        .iter()
        .map(|(name, shape)| ParamShape {
            name: name.clone(),
            shape: shape.clone(),
            dtype: ckpt
                .first()
                .map_or_else(|| "F32".to_owned(), |p| p.dtype.clone()),
        })
        .collect();
    text.push_str(&format!(
        " ({n} parameters differ; checkpoint shape hash {}, model shape hash {})",
        short(&shape_hash(ckpt)),
        short(&shape_hash(&model_desc))
    ));
    Some(text)
}

fn with_config_differences(details: String, ckpt: &PolicyConfig, model: &PolicyConfig) -> String {
    let (Ok(a), Ok(b)) = (serde_json::to_value(ckpt), serde_json::to_value(model)) else {
        return details;
    };
    let diffs = json_differences(&a, &b);
    if diffs.is_empty() {
        return details;
    }
    let cfg: Vec<String> = diffs
        .iter()
        .map(|(k, x, y)| format!("{k}: checkpoint {x} vs model {y}"))
        .collect();
    format!("{details}; config differs: {}", cfg.join(", "))
}

/// Top-level fields of two JSON objects that differ: `(field, a, b)`, absent shown as `-`.
fn json_differences(a: &serde_json::Value, b: &serde_json::Value) -> Vec<(String, String, String)> {
    let empty = serde_json::Map::new();
    let oa = a.as_object().unwrap_or(&empty);
    let ob = b.as_object().unwrap_or(&empty);
    let keys: BTreeSet<&String> = oa.keys().chain(ob.keys()).collect();
    keys.into_iter()
        .filter_map(|k| {
            let (x, y) = (oa.get(k), ob.get(k));
            (x != y).then(|| {
                let show =
                    |v: Option<&serde_json::Value>| v.map_or("-".to_owned(), |v| v.to_string());
                (k.clone(), show(x), show(y))
            })
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Files

fn check_file(bytes: &[u8], want: &FileDigest) -> FileStatus {
    if bytes.len() as u64 != want.bytes {
        return FileStatus::WrongSize {
            expected: want.bytes,
            actual: bytes.len() as u64,
        };
    }
    let actual = hex(&Sha256::digest(bytes));
    if actual == want.sha256 {
        FileStatus::Ok
    } else {
        FileStatus::WrongHash {
            expected: want.sha256.clone(),
            actual,
        }
    }
}

fn digest(bytes: &[u8]) -> FileDigest {
    FileDigest {
        sha256: hex(&Sha256::digest(bytes)),
        bytes: bytes.len() as u64,
    }
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = File::create(path).map_err(|e| io_err(path, e))?;
    f.write_all(bytes).map_err(|e| io_err(path, e))?;
    f.sync_all().map_err(|e| io_err(path, e))
}

fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir)
        .and_then(|f| f.sync_all())
        .map_err(|e| io_err(dir, e))
}

/// Writes `bytes` to `path` through a fsynced temp file beside it and a rename.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let (parent, name) = split_dir(path)?;
    let tmp = parent.join(format!(".{name}.tmp-{}", unique_suffix()));
    let result = write_synced(&tmp, bytes)
        .and_then(|()| fs::rename(&tmp, path).map_err(|e| io_err(path, e)))
        .and_then(|()| sync_dir(&parent));
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Parent (`.` when none) and file name of `path`.
fn split_dir(path: &Path) -> Result<(PathBuf, String)> {
    let name = path
        .file_name()
        .ok_or_else(|| Error::InvalidCheckpoint(format!("{} has no file name", path.display())))?
        .to_string_lossy()
        .into_owned();
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((parent, name))
}

fn dir_bytes(dir: &Path) -> u64 {
    fs::read_dir(dir)
        .map(|it| {
            it.filter_map(|e| e.ok()?.metadata().ok())
                .filter(|m| m.is_file())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0)
}

fn unique_suffix() -> String {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default()
        .as_nanos();
    format!("{}-{nanos}", std::process::id())
}

fn io_err(path: &Path, error: std::io::Error) -> Error {
    Error::Io {
        path: path.to_path_buf(),
        error,
    }
}

// ---------------------------------------------------------------------------------------------
// Small helpers

fn simulated_crash() -> Error {
    Error::InvalidCheckpoint("simulated crash".to_owned())
}

fn meta_hash_field(hash: &str) -> String {
    format!("\"meta_sha256\": \"{hash}\"")
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn short(hash: &str) -> &str {
    &hash[..hash.len().min(12)]
}

fn to_json<T: Serialize + ?Sized>(v: &T) -> Result<String> {
    serde_json::to_string(v)
        .map_err(|e| Error::InvalidCheckpoint(format!("cannot encode JSON: {e}")))
}

fn to_value<T: Serialize>(v: &T) -> Result<serde_json::Value> {
    serde_json::to_value(v)
        .map_err(|e| Error::InvalidCheckpoint(format!("cannot encode JSON: {e}")))
}

fn metrics_json(metrics: &BTreeMap<String, f64>) -> Result<String> {
    let m: BTreeMap<&String, Option<f64>> = metrics
        .iter()
        .map(|(k, v)| (k, v.is_finite().then_some(*v)))
        .collect();
    to_json(&m)
}

/// `YYYY-MM-DDTHH:MM:SSZ` for seconds since the Unix epoch.
fn rfc3339(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Civil from days (H. Hinnant).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// Metrics as a JSON map whose non-finite values are `null`.
mod metrics_serde {
    use std::collections::BTreeMap;

    use serde::ser::SerializeMap;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(m: &BTreeMap<String, f64>, s: S) -> Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(Some(m.len()))?;
        for (k, v) in m {
            map.serialize_entry(k, &v.is_finite().then_some(*v))?;
        }
        map.end()
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<BTreeMap<String, f64>, D::Error> {
        let m: BTreeMap<String, Option<f64>> = BTreeMap::deserialize(d)?;
        Ok(m.into_iter()
            .map(|(k, v)| (k, v.unwrap_or(f64::NAN)))
            .collect())
    }
}

#[cfg(test)]
mod tests;
