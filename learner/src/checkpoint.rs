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
//!
//! # Files
//!
//! This file holds [`Checkpoint`]'s saving, loading and resuming; the rest lives beside it:
//!
//! - `meta.rs`: the format (version, file names), [`Stage`], [`RunState`], [`Meta`] and the
//!   self-hashed encoding of `meta.json`;
//! - `optimizer.rs`: [`OptimizerState`] and the bytes of `optimizer.bpk`;
//! - `safetensors_codec.rs`: weights ↔ safetensors bytes (dtypes, headers, f32 reading);
//! - `visitors.rs`: burn module visitors and mappers over the policy's parameters,
//!   [`model_shape`] and [`shape_hash`];
//! - `shapes.rs`: why a checkpoint does not fit a model (parameter shapes, config fields);
//! - `files.rs`: hashing, checking and atomically writing files;
//! - `tools.rs`: what `learner checkpoint list|inspect|verify|export|average|diff` computes.
//!
//! [`ModuleVisitor`]: burn::module::ModuleVisitor
//! [`ParamId`]: burn::module::ParamId

mod files;
mod meta;
mod optimizer;
mod safetensors_codec;
mod shapes;
mod tools;
mod visitors;

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use burn::optim::ModuleOptimizer;
use burn::tensor::Device;

use crate::error::{Error, Result};
pub(crate) use files::digest;
use files::{check_file, io_err, split_dir, sync_dir, unique_suffix, write_synced};
use policy::{Policy, PolicyConfig};
use safetensors_codec::{apply_safetensors, base_header, encode_safetensors};
use shapes::{shape_differences, with_config_differences};
use visitors::{collect_tensors, describe, lazy_shapes};

pub(crate) use files::write_atomic;
pub use files::{FileDigest, FileStatus};
pub use meta::{
    CHECKPOINTS_DIR, FORMAT_VERSION, LATEST_FILE, META_FILE, MODEL_FILE, Meta, OPTIMIZER_FILE,
    ParamShape, RunState, Stage,
};
pub use optimizer::OptimizerState;
pub use safetensors_codec::{NamedTensor, SAFETENSORS_FORMAT, read_safetensors_f32};
pub(crate) use safetensors_codec::{float_weights, with_float_weights};
pub use tools::{CheckpointDiff, ListEntry, TensorDiff, Verification};
pub use visitors::{model_shape, shape_hash};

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
        // Weights gone NaN or infinite are no checkpoint: refusing keeps the last good one the
        // newest.
        if let Some(t) = float_weights(policy)
            .iter()
            .find(|t| t.values.iter().any(|v| !v.is_finite()))
        {
            return Err(Error::InvalidCheckpoint(format!(
                "refusing to save {}: parameter {} is not finite",
                dir.display(),
                t.name
            )));
        }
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
        header.insert("param_ids".to_owned(), meta::to_json(&ids)?);
        let model = encode_safetensors(&tensors, header)?;
        let mut files = BTreeMap::new();
        write_synced(&tmp.join(MODEL_FILE), &model)?;
        files.insert(MODEL_FILE.to_owned(), digest(&model));
        drop(model);
        if crash == Some(CrashPoint::AfterModel) {
            return Err(simulated_crash());
        }
        if let Some(optimizer) = optimizer {
            let bytes = optimizer::encode(optimizer)?;
            write_synced(&tmp.join(OPTIMIZER_FILE), &bytes[..])?;
            files.insert(OPTIMIZER_FILE.to_owned(), digest(&bytes[..]));
        }
        let (created_at, created_at_unix_ms) = meta::created_now();
        let mut meta = Meta {
            format_version: FORMAT_VERSION,
            config: policy.config().clone(),
            model_shape,
            model_shape_hash,
            run: run.clone(),
            created_at,
            created_at_unix_ms,
            files,
            meta_sha256: meta::PLACEHOLDER_HASH.to_owned(),
        };
        let text = meta::encode(&mut meta)?;
        write_synced(&tmp.join(META_FILE), text.as_bytes())?;
        sync_dir(tmp)?;
        Ok(meta)
    }

    /// Reads and checks `meta.json` only: it parses, its own hash matches and its format is
    /// not newer than [`FORMAT_VERSION`]. The data files are not read.
    pub fn read_meta(dir: &Path) -> Result<Meta> {
        let path = dir.join(META_FILE);
        let raw = fs::read(&path).map_err(|e| io_err(&path, e))?;
        meta::decode(raw, &path)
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
        let optimizer = match optimizer {
            Some(bytes) => Some(optimizer::decode(bytes, &dir.join(OPTIMIZER_FILE))?),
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
    /// iteration), if any. A resume picks its stage's own: an RL checkpoint is newer than the
    /// IL ones it started from, yet IL resumes from the last IL one.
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
}

fn simulated_crash() -> Error {
    Error::InvalidCheckpoint("simulated crash".to_owned())
}

#[cfg(test)]
mod tests;
