//! The checkpoint format: its version and file names, the run state saved with the weights
//! ([`Stage`], [`RunState`]), and `meta.json` ([`Meta`]) with its self-hash.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use chrono::{DateTime, SecondsFormat, Utc};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::files::{FileDigest, hex};
use crate::error::{Error, Result};
use policy::PolicyConfig;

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

/// `meta_sha256` while the hash of `meta.json` is computed.
pub(super) const PLACEHOLDER_HASH: &str =
    "0000000000000000000000000000000000000000000000000000000000000000";

/// Training stage a checkpoint was taken in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// Imitation learning.
    #[default]
    Il,
    /// Reinforcement learning (GRPO).
    Rl,
    /// DAgger (a round's checkpoint).
    Dagger,
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Stage::Il => "il",
            Stage::Rl => "rl",
            Stage::Dagger => "dagger",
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

/// The contents of `meta.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    /// Checkpoint format version ([`FORMAT_VERSION`] when written by this code).
    pub format_version: u32,
    /// The full policy configuration.
    pub config: PolicyConfig,
    /// Every parameter's name, shape and dtype, in module order.
    pub model_shape: Vec<ParamShape>,
    /// SHA-256 of the model-shape description (see [`shape_hash`](super::shape_hash)).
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

/// The text of `meta.json` for `meta` (whose `meta_sha256` is [`PLACEHOLDER_HASH`]), with
/// `meta_sha256` set to the SHA-256 of the text with the placeholder; `meta` gets the hash too.
pub(super) fn encode(meta: &mut Meta) -> Result<String> {
    let text = serde_json::to_string_pretty(&*meta)
        .map_err(|e| Error::InvalidCheckpoint(format!("cannot encode meta.json: {e}")))?;
    let hash = hex(&Sha256::digest(text.as_bytes()));
    let text = text.replacen(
        &meta_hash_field(PLACEHOLDER_HASH),
        &meta_hash_field(&hash),
        1,
    );
    meta.meta_sha256 = hash;
    Ok(text)
}

/// Parses the bytes of `meta.json` (read from `path`, which errors name), refusing a newer
/// format than [`FORMAT_VERSION`] and a text whose own hash does not match.
pub(super) fn decode(raw: Vec<u8>, path: &Path) -> Result<Meta> {
    let corrupt = |reason: String| Error::CorruptFile {
        path: path.to_path_buf(),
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
            path: path.to_path_buf(),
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
    let meta: Meta =
        serde_json::from_value(value).map_err(|e| corrupt(format!("bad metadata: {e}")))?;
    // Every listed file is a plain name inside the checkpoint directory: a crafted meta.json
    // (whose self-hash anyone can recompute) must not make a reader open a path elsewhere.
    if let Some(name) = meta.files.keys().find(|n| !is_plain_file_name(n)) {
        return Err(corrupt(format!(
            "lists {name:?}, which is not a plain file name in the checkpoint directory"
        )));
    }
    Ok(meta)
}

/// A name without directories, `..` or anything a path would read as leaving the folder.
fn is_plain_file_name(name: &str) -> bool {
    !name.is_empty() && name != "." && name != ".." && !name.contains(['/', '\\', '\0'])
}

fn meta_hash_field(hash: &str) -> String {
    format!("\"meta_sha256\": \"{hash}\"")
}

/// The creation time of a checkpoint saved now: `created_at` (see [`rfc3339`]) and
/// `created_at_unix_ms`, both of the same instant.
pub(super) fn created_now() -> (String, u64) {
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default();
    (rfc3339(now.as_secs()), now.as_millis() as u64)
}

/// `YYYY-MM-DDTHH:MM:SSZ` (RFC 3339, UTC, whole seconds) for seconds since the Unix epoch.
pub(super) fn rfc3339(secs: u64) -> String {
    i64::try_from(secs)
        .ok()
        .and_then(|secs| DateTime::<Utc>::from_timestamp(secs, 0))
        .expect("a time within chrono's range (about 262,000 years)")
        .to_rfc3339_opts(SecondsFormat::Secs, true)
}

/// `v` as compact JSON; an error is an invalid checkpoint.
pub(super) fn to_json<T: Serialize + ?Sized>(v: &T) -> Result<String> {
    serde_json::to_string(v)
        .map_err(|e| Error::InvalidCheckpoint(format!("cannot encode JSON: {e}")))
}

/// `v` as a JSON value; an error is an invalid checkpoint.
pub(super) fn to_value<T: Serialize>(v: &T) -> Result<serde_json::Value> {
    serde_json::to_value(v)
        .map_err(|e| Error::InvalidCheckpoint(format!("cannot encode JSON: {e}")))
}

/// `metrics` as a JSON map whose non-finite values are `null` (as in `meta.json`).
pub(super) fn metrics_json(metrics: &BTreeMap<String, f64>) -> Result<String> {
    let m: BTreeMap<&String, Option<f64>> = metrics
        .iter()
        .map(|(k, v)| (k, v.is_finite().then_some(*v)))
        .collect();
    to_json(&m)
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
