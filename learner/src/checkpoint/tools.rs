//! What the `learner checkpoint list|inspect|verify|export|average|diff` tools compute (the
//! CLI, `cli/checkpoint.rs`, only prints it): [`Checkpoint::verify`], [`Checkpoint::list`],
//! [`Checkpoint::export`], [`Checkpoint::average`], [`Checkpoint::read_tensors`] and
//! [`Checkpoint::diff`] (`inspect` is [`Checkpoint::read_meta`]).

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

use burn::tensor::Device;
use safetensors::tensor::{SafeTensors, TensorView};

use super::files::{check_file, dir_bytes, io_err, write_atomic};
use super::meta::{META_FILE, MODEL_FILE, Meta, metrics_json, to_value};
use super::safetensors_codec::{
    NamedTensor, base_header, read_safetensors_f32, with_float_weights,
};
use super::shapes::{json_differences, shape_differences, with_config_differences};
use super::{Checkpoint, FileStatus};
use crate::error::{Error, Result};
use policy::Policy;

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

impl Checkpoint {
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
