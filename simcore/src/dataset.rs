//! VLN-CE dataset files: episodes (`R2R_VLNCE_v1-3`), dense ground truth (`{split}_gt.json.gz`)
//! and R2R-CE submissions (predictions), read and written as gzip JSON (or plain JSON when the
//! file name does not end in `.gz`).
//!
//! Reading mirrors habitat-lab / VLN-CE (`VLNCEDatasetV1.from_json`): unknown extra fields are
//! ignored, `episode_id` and `trajectory_id` may be integers or strings and are kept as strings
//! (VLN-CE casts them with `str`), `instruction_vocab` is required and gets `<unk>` prepended when
//! its `word_list` lacks it. Every malformed input is refused with [`Error::BadDataset`] naming
//! the file, the episode (index and id) and the field; the JSON is decoded into a
//! [`serde_json::Value`] first and then walked, so the messages are more precise than serde's.
//!
//! Writing emits ids as JSON integers when they are canonical decimal integers (as in the real
//! files) and as strings otherwise, so that write → read gives back an identical value.

use crate::error::{Error, Result};
use crate::pose::Pose;
use glam::Vec3;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use std::collections::{BTreeMap, HashMap};
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

/// VLN-CE's fixed instruction length: `instruction_tokens` are zero-padded to 200.
pub const VLNCE_PAD_LEN: usize = 200;

/// habitat's default scene-path prefix, stripped from `scene_id` before joining `scenes_dir`.
pub const DEFAULT_SCENE_PATH_PREFIX: &str = "data/scene_datasets/";

// ---------------------------------------------------------------------------------------------
// Episodes

/// One VLN-CE episode (an `R2R_VLNCE_v1-3` record).
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    /// Episode id (an integer in real files; kept as its decimal string).
    pub episode_id: String,
    /// R2R path id (about three instructions share one), as a string.
    pub trajectory_id: String,
    /// Scene path relative to the scenes directory, e.g. `mp3d/7y3sRwLe3Va/7y3sRwLe3Va.glb`.
    pub scene_id: String,
    /// Start position in metres.
    pub start_position: Vec3,
    /// Start rotation as an `[x, y, z, w]` quaternion about +Y.
    pub start_rotation: [f32; 4],
    /// Extra information.
    pub info: EpisodeInfo,
    /// Goals (R2R has exactly one).
    pub goals: Vec<Goal>,
    /// The instruction.
    pub instruction: Instruction,
    /// Sparse reference path (the MP3D nav-graph nodes).
    pub reference_path: Vec<Vec3>,
}

impl Episode {
    /// The start pose (yaw taken from `start_rotation`).
    pub fn start_pose(&self) -> Pose {
        Pose::new(
            self.start_position,
            Pose::yaw_from_xyzw(self.start_rotation),
        )
    }
}

/// An episode's `info` object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeInfo {
    /// Geodesic start–goal distance from the dataset (SPL recomputes its own).
    pub geodesic_distance: f64,
}

/// A navigation goal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Goal {
    /// Goal position in metres.
    pub position: Vec3,
    /// Goal radius in metres (3.0 in R2R-CE; habitat allows `null`).
    pub radius: Option<f32>,
}

/// An episode's instruction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Instruction {
    /// The instruction text.
    pub instruction_text: String,
    /// Token ids indexing the dataset's `word_list`, zero-padded (to [`VLNCE_PAD_LEN`] in
    /// VLN-CE). Empty when the file has none (RxR-CE): [`crate::benchmark`] then tokenises the
    /// text with the vocabulary built from the train split.
    #[serde(default)]
    pub instruction_tokens: Vec<u32>,
    /// RxR's instruction id (what its leaderboard predictions are keyed by); `None` in R2R.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instruction_id: Option<String>,
    /// RxR's language tag (`en-US`, `en-IN`, `hi-IN`, `te-IN`); `None` in R2R.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub language: Option<String>,
}

impl Instruction {
    /// The token ids without the zero padding (what a policy reads).
    pub fn unpadded_tokens(&self) -> Vec<u32> {
        self.instruction_tokens
            .iter()
            .copied()
            .take_while(|&t| t != Vocab::PAD)
            .collect()
    }
}

/// An episode file: `{"episodes": [...], "instruction_vocab": {"word_list": [...]}}`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeDataset {
    /// The episodes, in file order.
    pub episodes: Vec<Episode>,
    /// The instruction vocabulary.
    pub instruction_vocab: Vocab,
}

impl EpisodeDataset {
    /// Reads an episode file (gzip when the name ends in `.gz`).
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let value = read_json(path)?;
        Self::from_json_value(&value).map_err(|problem| bad(path, problem))
    }

    /// Writes an episode file (gzip when the name ends in `.gz`).
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        write_json(path.as_ref(), &self.to_json_value())
    }

    /// Reads an RxR-CE role file (`{split}_{role}.json.gz`): like [`read`](Self::read), but
    /// without `instruction_vocab` (RxR has none; the result's vocabulary is then empty but for
    /// `<unk>`) and with `instruction.instruction_id` required.
    pub fn read_rxr(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let value = read_json(path)?;
        let ds = Self::from_json_value_with(&value, VocabRule::Optional)
            .map_err(|problem| bad(path, problem))?;
        if let Some(e) = ds
            .episodes
            .iter()
            .find(|e| e.instruction.instruction_id.is_none())
        {
            return Err(bad(
                path,
                format!(
                    "episode {:?}: missing field `instruction.instruction_id` (an RxR-CE file \
                     keys its predictions by it)",
                    e.episode_id
                ),
            ));
        }
        Ok(ds)
    }

    /// Decodes a parsed episode file; the error names the episode and field.
    pub fn from_json_value(value: &Value) -> Result<Self, String> {
        Self::from_json_value_with(value, VocabRule::Required)
    }

    fn from_json_value_with(value: &Value, vocab: VocabRule) -> Result<Self, String> {
        let top = value
            .as_object()
            .ok_or_else(|| format!("expected a JSON object at the top, got {}", kind(value)))?;
        let episodes = top
            .get("episodes")
            .ok_or("missing field `episodes`")?
            .as_array()
            .ok_or("field `episodes`: expected an array")?;
        let episodes = episodes
            .iter()
            .enumerate()
            .map(|(i, e)| episode_from_value(i, e))
            .collect::<Result<Vec<_>, _>>()?;
        let instruction_vocab = match (top.get("instruction_vocab"), vocab) {
            (Some(v), _) => {
                Vocab::from_json_value(v).map_err(|e| format!("field `instruction_vocab`: {e}"))?
            }
            (None, VocabRule::Optional) => Vocab::new(Vec::new()),
            (None, VocabRule::Required) => {
                return Err("missing field `instruction_vocab` (synthetic files need \
                     \"instruction_vocab\": {\"word_list\": []})"
                    .into());
            }
        };
        Ok(Self {
            episodes,
            instruction_vocab,
        })
    }

    /// Encodes as the JSON of an episode file.
    pub fn to_json_value(&self) -> Value {
        let episodes = self.episodes.iter().map(episode_to_value).collect();
        let mut top = Map::new();
        top.insert("episodes".into(), Value::Array(episodes));
        top.insert(
            "instruction_vocab".into(),
            self.instruction_vocab.to_json_value(),
        );
        Value::Object(top)
    }
}

/// Whether an episode file must carry `instruction_vocab` (VLN-CE's R2R loader requires it;
/// RxR files have none).
#[derive(Clone, Copy)]
enum VocabRule {
    Required,
    Optional,
}

fn episode_from_value(index: usize, value: &Value) -> Result<Episode, String> {
    let obj = value
        .as_object()
        .ok_or_else(|| format!("episode #{index}: expected an object, got {}", kind(value)))?;
    let episode_id = obj
        .get("episode_id")
        .ok_or_else(|| format!("episode #{index}: missing field `episode_id`"))
        .and_then(|v| {
            id_from_value(v).map_err(|e| format!("episode #{index}: field `episode_id`: {e}"))
        })?;
    let ctx = format!("episode #{index} (episode_id {episode_id:?})");
    let with_ctx = |e: String| format!("{ctx}: {e}");
    let trajectory_id = obj
        .get("trajectory_id")
        .ok_or_else(|| "missing field `trajectory_id`".to_string())
        .and_then(|v| id_from_value(v).map_err(|e| format!("field `trajectory_id`: {e}")))
        .map_err(with_ctx)?;
    let scene_id: String = take(obj, "", "scene_id").map_err(with_ctx)?;
    let start_position: Vec3 = take(obj, "", "start_position").map_err(with_ctx)?;
    let start_rotation: [f32; 4] = take(obj, "", "start_rotation").map_err(with_ctx)?;

    let info = object(obj, "", "info").map_err(with_ctx)?;
    let info = EpisodeInfo {
        geodesic_distance: take(info, "info.", "geodesic_distance").map_err(with_ctx)?,
    };

    let goals = obj
        .get("goals")
        .ok_or_else(|| with_ctx("missing field `goals`".into()))?
        .as_array()
        .ok_or_else(|| with_ctx("field `goals`: expected an array".into()))?;
    let goals = goals
        .iter()
        .enumerate()
        .map(|(g, goal)| {
            let prefix = format!("goals[{g}].");
            let goal = goal
                .as_object()
                .ok_or_else(|| format!("field `goals[{g}]`: expected an object"))?;
            Ok(Goal {
                position: take(goal, &prefix, "position")?,
                radius: match goal.get("radius") {
                    None => None,
                    Some(_) => take(goal, &prefix, "radius")?,
                },
            })
        })
        .collect::<Result<Vec<_>, String>>()
        .map_err(with_ctx)?;
    if goals.is_empty() {
        return Err(with_ctx(
            "field `goals`: empty (a VLN episode needs its goal)".into(),
        ));
    }

    let instr = object(obj, "", "instruction").map_err(with_ctx)?;
    let optional_id = |key: &str| match instr.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => id_from_value(v)
            .map(Some)
            .map_err(|e| with_ctx(format!("field `instruction.{key}`: {e}"))),
    };
    let instruction = Instruction {
        instruction_text: take(instr, "instruction.", "instruction_text").map_err(with_ctx)?,
        instruction_tokens: match instr.get("instruction_tokens") {
            None => Vec::new(),
            Some(_) => take(instr, "instruction.", "instruction_tokens").map_err(with_ctx)?,
        },
        instruction_id: optional_id("instruction_id")?,
        language: optional_id("language")?,
    };
    let reference_path: Vec<Vec3> = take(obj, "", "reference_path").map_err(with_ctx)?;
    Ok(Episode {
        episode_id,
        trajectory_id,
        scene_id,
        start_position,
        start_rotation,
        info,
        goals,
        instruction,
        reference_path,
    })
}

fn episode_to_value(e: &Episode) -> Value {
    let mut m = Map::new();
    m.insert("episode_id".into(), id_to_value(&e.episode_id));
    m.insert("trajectory_id".into(), id_to_value(&e.trajectory_id));
    m.insert("scene_id".into(), Value::String(e.scene_id.clone()));
    m.insert("start_position".into(), to_value(&e.start_position));
    m.insert("start_rotation".into(), to_value(&e.start_rotation));
    m.insert("info".into(), to_value(&e.info));
    m.insert("goals".into(), to_value(&e.goals));
    m.insert("instruction".into(), to_value(&e.instruction));
    m.insert("reference_path".into(), to_value(&e.reference_path));
    Value::Object(m)
}

/// An id given as a JSON integer or string, as a string (`str(x)` in python).
fn id_from_value(v: &Value) -> Result<String, String> {
    match v {
        Value::String(s) => Ok(s.clone()),
        Value::Number(n) => Ok(n.to_string()),
        other => Err(format!(
            "expected an integer or a string, got {}",
            kind(other)
        )),
    }
}

/// An id as a JSON integer when it is a canonical decimal integer, else as a string.
fn id_to_value(id: &str) -> Value {
    if let Ok(n) = id.parse::<i64>()
        && n.to_string() == id
    {
        return Value::from(n);
    }
    if let Ok(n) = id.parse::<u64>()
        && n.to_string() == id
    {
        return Value::from(n);
    }
    Value::String(id.to_string())
}

// ---------------------------------------------------------------------------------------------
// Ground truth

/// One episode of `{split}_gt.json.gz`: the oracle follower's dense trajectory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GtEpisode {
    /// One position per follower step (what nDTW compares against).
    pub locations: Vec<Vec3>,
    /// The follower's actions (`STOP = 0, MOVE_FORWARD = 1, TURN_LEFT = 2, TURN_RIGHT = 3`).
    /// Empty when the file has none.
    pub actions: Vec<u32>,
    /// Number of MOVE_FORWARD actions (0 when the file has none).
    pub forward_steps: u32,
}

/// Reads a GT file: episode id → [`GtEpisode`]. `locations` is required; `actions` and
/// `forward_steps` (unused by the metrics) default to empty / 0 when absent.
pub fn read_gt(path: impl AsRef<Path>) -> Result<BTreeMap<String, GtEpisode>> {
    let path = path.as_ref();
    let value = read_json(path)?;
    gt_from_value(&value).map_err(|problem| bad(path, problem))
}

fn gt_from_value(value: &Value) -> Result<BTreeMap<String, GtEpisode>, String> {
    let top = value
        .as_object()
        .ok_or_else(|| format!("expected an object of episodes, got {}", kind(value)))?;
    let mut out = BTreeMap::new();
    for (id, entry) in top {
        let with_ctx = |e: String| format!("episode {id:?}: {e}");
        let obj = entry
            .as_object()
            .ok_or_else(|| with_ctx(format!("expected an object, got {}", kind(entry))))?;
        let locations = take(obj, "", "locations").map_err(with_ctx)?;
        let actions = match obj.get("actions") {
            None => Vec::new(),
            Some(_) => take(obj, "", "actions").map_err(with_ctx)?,
        };
        let forward_steps = match obj.get("forward_steps") {
            None => 0,
            Some(_) => take(obj, "", "forward_steps").map_err(with_ctx)?,
        };
        out.insert(
            id.clone(),
            GtEpisode {
                locations,
                actions,
                forward_steps,
            },
        );
    }
    Ok(out)
}

/// Writes a GT file (gzip when the name ends in `.gz`).
pub fn write_gt(path: impl AsRef<Path>, gt: &BTreeMap<String, GtEpisode>) -> Result<()> {
    write_json(path.as_ref(), &to_value(gt))
}

// ---------------------------------------------------------------------------------------------
// Predictions

/// One step of an R2R-CE submission trajectory.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PredictionStep {
    /// Agent position in metres.
    pub position: Vec3,
    /// Heading in radians (habitat's `heading_from_quaternion`).
    pub heading: f32,
    /// Whether STOP was called at this step.
    pub stop: bool,
}

/// Reads predictions in the R2R-CE submission format
/// `{"<episode_id>": [{"position": [x, y, z], "heading": h, "stop": bool}, ...]}`. Errors name
/// the file, the episode id, the step and the field.
pub fn read_predictions(path: impl AsRef<Path>) -> Result<BTreeMap<String, Vec<PredictionStep>>> {
    let path = path.as_ref();
    let value = read_json(path)?;
    predictions_from_value(&value).map_err(|problem| bad(path, problem))
}

fn predictions_from_value(value: &Value) -> Result<BTreeMap<String, Vec<PredictionStep>>, String> {
    let top = value
        .as_object()
        .ok_or_else(|| format!("expected an object of episodes, got {}", kind(value)))?;
    let mut out = BTreeMap::new();
    for (id, steps) in top {
        let steps = steps.as_array().ok_or_else(|| {
            format!(
                "episode {id:?}: expected an array of steps, got {}",
                kind(steps)
            )
        })?;
        let steps = steps
            .iter()
            .enumerate()
            .map(|(s, step)| {
                let with_ctx = |e: String| format!("episode {id:?}, step {s}: {e}");
                let obj = step
                    .as_object()
                    .ok_or_else(|| with_ctx(format!("expected an object, got {}", kind(step))))?;
                Ok(PredictionStep {
                    position: take(obj, "", "position").map_err(with_ctx)?,
                    heading: take(obj, "", "heading").map_err(with_ctx)?,
                    stop: take(obj, "", "stop").map_err(with_ctx)?,
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        out.insert(id.clone(), steps);
    }
    Ok(out)
}

/// Writes predictions in the R2R-CE submission format (gzip when the name ends in `.gz`).
pub fn write_predictions(
    path: impl AsRef<Path>,
    predictions: &BTreeMap<String, Vec<PredictionStep>>,
) -> Result<()> {
    write_json(path.as_ref(), &to_value(predictions))
}

/// Reads RxR-CE leaderboard predictions: JSON lines `{"instruction_id": id, "path": [[x, y,
/// z], ...]}` (blank lines skipped), as instruction id → positions. Errors name the file, the
/// line and the field; an instruction id given twice is an error.
pub fn read_rxr_predictions(path: impl AsRef<Path>) -> Result<BTreeMap<String, Vec<Vec3>>> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut out = BTreeMap::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let ctx = |e: String| bad(path, format!("line {}: {e}", n + 1));
        let value: Value =
            serde_json::from_str(line).map_err(|e| ctx(format!("invalid JSON: {e}")))?;
        let obj = value
            .as_object()
            .ok_or_else(|| ctx(format!("expected an object, got {}", kind(&value))))?;
        let id = obj
            .get("instruction_id")
            .ok_or_else(|| ctx("missing field `instruction_id`".into()))
            .and_then(|v| {
                id_from_value(v).map_err(|e| ctx(format!("field `instruction_id`: {e}")))
            })?;
        let positions: Vec<Vec3> = take(obj, "", "path").map_err(ctx)?;
        if out.insert(id.clone(), positions).is_some() {
            return Err(ctx(format!("instruction_id {id:?} appears twice")));
        }
    }
    Ok(out)
}

/// Writes RxR-CE leaderboard predictions (JSON lines, one per instruction, in id order), with
/// consecutive repeated positions removed as the leaderboard expects.
pub fn write_rxr_predictions(
    path: impl AsRef<Path>,
    predictions: &BTreeMap<String, Vec<Vec3>>,
) -> Result<()> {
    let path = path.as_ref();
    let mut text = String::new();
    for (id, positions) in predictions {
        let mut path_points: Vec<Vec3> = Vec::with_capacity(positions.len());
        for p in positions {
            if path_points.last() != Some(p) {
                path_points.push(*p);
            }
        }
        let mut m = Map::new();
        m.insert("instruction_id".into(), id_to_value(id));
        m.insert("path".into(), to_value(&path_points));
        text.push_str(&Value::Object(m).to_string());
        text.push('\n');
    }
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

/// An RxR path (positions) as submission steps: heading 0, then a STOP entry repeating the
/// last position (RxR paths end where the agent stopped).
pub fn steps_of_rxr_path(positions: &[Vec3]) -> Vec<PredictionStep> {
    let step = |&position: &Vec3| PredictionStep {
        position,
        heading: 0.0,
        stop: false,
    };
    let mut steps: Vec<PredictionStep> = positions.iter().map(step).collect();
    if let Some(last) = positions.last() {
        steps.push(PredictionStep {
            stop: true,
            ..step(last)
        });
    }
    steps
}

// ---------------------------------------------------------------------------------------------
// Vocabulary

/// An instruction vocabulary (habitat's `VocabDict`; only `word_list` is stored in files).
///
/// Token ids index `word_list`. The pad id is always [`Vocab::PAD`] = 0, as in VLN-CE's padding
/// (the real vocabularies have `<pad>` first; a list without it still pads with 0).
#[derive(Clone, Debug)]
pub struct Vocab {
    word_list: Vec<String>,
    index: HashMap<String, u32>,
}

impl PartialEq for Vocab {
    fn eq(&self, other: &Self) -> bool {
        self.word_list == other.word_list
    }
}

impl Vocab {
    /// The padding id.
    pub const PAD: u32 = 0;
    /// The padding token.
    pub const PAD_TOKEN: &'static str = "<pad>";
    /// The unknown-word token.
    pub const UNK_TOKEN: &'static str = "<unk>";
    /// The start-of-sentence token.
    pub const START_TOKEN: &'static str = "<s>";
    /// The end-of-sentence token.
    pub const END_TOKEN: &'static str = "</s>";

    /// A vocabulary from a word list, prepending `<unk>` when missing (as habitat does). With
    /// duplicate words the last index wins (python's dict comprehension).
    pub fn new(mut word_list: Vec<String>) -> Self {
        if !word_list.iter().any(|w| w == Self::UNK_TOKEN) {
            word_list.insert(0, Self::UNK_TOKEN.to_string());
        }
        let index = word_list
            .iter()
            .enumerate()
            .map(|(i, w)| (w.clone(), i as u32))
            .collect();
        Self { word_list, index }
    }

    /// Builds a deterministic vocabulary from texts: `["<pad>", "<unk>", "<s>", "</s>"]` then
    /// every word (see [`split_words`]) seen at least `min_count` times, most frequent first,
    /// ties alphabetical.
    pub fn from_corpus<I, S>(texts: I, min_count: usize) -> Self
    where
        I: IntoIterator<Item = S>,
        S: AsRef<str>,
    {
        let specials = [
            Self::PAD_TOKEN,
            Self::UNK_TOKEN,
            Self::START_TOKEN,
            Self::END_TOKEN,
        ];
        let mut counts: HashMap<String, usize> = HashMap::new();
        for text in texts {
            for w in split_words(text.as_ref()) {
                *counts.entry(w).or_default() += 1;
            }
        }
        let mut words: Vec<(String, usize)> = counts
            .into_iter()
            .filter(|(w, c)| *c >= min_count && !specials.contains(&w.as_str()))
            .collect();
        words.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
        let list = specials
            .iter()
            .map(|s| s.to_string())
            .chain(words.into_iter().map(|(w, _)| w))
            .collect();
        Self::new(list)
    }

    /// The words, indexed by token id.
    pub fn word_list(&self) -> &[String] {
        &self.word_list
    }

    /// Number of words.
    pub fn len(&self) -> usize {
        self.word_list.len()
    }

    /// Whether the list is empty (never, since `<unk>` is always present).
    pub fn is_empty(&self) -> bool {
        self.word_list.is_empty()
    }

    /// The id of `<unk>`.
    pub fn unk_index(&self) -> u32 {
        self.index[Self::UNK_TOKEN]
    }

    /// The id of `word`, if known.
    pub fn index_of(&self, word: &str) -> Option<u32> {
        self.index.get(word).copied()
    }

    /// Token ids of `text` (see [`split_words`]); unknown words map to `<unk>`. Not padded.
    pub fn tokenize(&self, text: &str) -> Vec<u32> {
        let unk = self.unk_index();
        split_words(text)
            .iter()
            .map(|w| self.index_of(w).unwrap_or(unk))
            .collect()
    }

    /// [`Vocab::tokenize`], then truncated or zero-padded to `pad_len` ([`VLNCE_PAD_LEN`] in
    /// VLN-CE).
    pub fn encode(&self, text: &str, pad_len: usize) -> Vec<u32> {
        pad_tokens(self.tokenize(text), pad_len)
    }

    /// The vocabulary as stored in files: `{"word_list": [...]}`.
    pub fn to_json_value(&self) -> Value {
        let mut m = Map::new();
        m.insert("word_list".into(), to_value(&self.word_list));
        Value::Object(m)
    }

    /// Reads `{"word_list": [...], ...}` (other keys ignored).
    pub fn from_json_value(value: &Value) -> Result<Self, String> {
        let obj = value
            .as_object()
            .ok_or_else(|| format!("expected an object, got {}", kind(value)))?;
        Ok(Self::new(take(obj, "", "word_list")?))
    }
}

impl Serialize for Vocab {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.to_json_value().serialize(s)
    }
}

impl<'de> Deserialize<'de> for Vocab {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = Value::deserialize(d)?;
        Self::from_json_value(&v).map_err(serde::de::Error::custom)
    }
}

/// Lowercases `text` and splits it into words: maximal runs of alphanumeric characters;
/// everything else separates and is dropped.
///
/// This is simpler than habitat's `tokenize` (which splits on `[^\w-]+`, keeps the separators
/// as tokens, splits off `'s` and deletes `,` and `?`), so ids of punctuation-bearing texts can
/// differ from the dataset's `instruction_tokens`.
pub fn split_words(text: &str) -> Vec<String> {
    text.to_lowercase()
        .split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_string)
        .collect()
}

/// Truncates or zero-pads (with [`Vocab::PAD`]) `tokens` to exactly `len`.
pub fn pad_tokens(mut tokens: Vec<u32>, len: usize) -> Vec<u32> {
    tokens.resize(len, Vocab::PAD);
    tokens
}

// ---------------------------------------------------------------------------------------------
// Scenes

/// The scene file of `scene_id` under `scenes_dir`, joined as VLN-CE does: a leading
/// `data/scene_datasets/` is stripped, then the id is joined to the directory
/// (`mp3d/7y3sRwLe3Va/7y3sRwLe3Va.glb` → `scenes_dir/mp3d/7y3sRwLe3Va/7y3sRwLe3Va.glb`; an
/// absolute id is kept as is, like `os.path.join`).
pub fn resolve_scene_path(scenes_dir: impl AsRef<Path>, scene_id: &str) -> PathBuf {
    let id = scene_id
        .strip_prefix(DEFAULT_SCENE_PATH_PREFIX)
        .unwrap_or(scene_id);
    scenes_dir.as_ref().join(id)
}

// ---------------------------------------------------------------------------------------------
// JSON plumbing

fn is_gz(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "gz")
}

fn bad(path: &Path, problem: String) -> Error {
    Error::BadDataset {
        path: path.to_path_buf(),
        problem,
    }
}

/// Reads a JSON file, gunzipping it when its name ends in `.gz`.
pub fn read_json(path: &Path) -> Result<Value> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let reader: Box<dyn Read> = if is_gz(path) {
        Box::new(flate2::read::GzDecoder::new(BufReader::new(file)))
    } else {
        Box::new(BufReader::new(file))
    };
    serde_json::from_reader(reader).map_err(|e| {
        if e.is_io() {
            Error::io(path, e.into())
        } else {
            bad(path, format!("invalid JSON: {e}"))
        }
    })
}

/// Writes compact JSON, gzipped when the name ends in `.gz`.
pub fn write_json(path: &Path, value: &Value) -> Result<()> {
    let io = |e: std::io::Error| Error::io(path, e);
    let file = BufWriter::new(std::fs::File::create(path).map_err(io)?);
    if is_gz(path) {
        let mut enc = flate2::write::GzEncoder::new(file, flate2::Compression::default());
        serde_json::to_writer(&mut enc, value).map_err(|e| io(e.into()))?;
        enc.finish().map_err(io)?.flush().map_err(io)
    } else {
        let mut file = file;
        serde_json::to_writer(&mut file, value).map_err(|e| io(e.into()))?;
        file.flush().map_err(io)
    }
}

fn to_value<T: Serialize + ?Sized>(v: &T) -> Value {
    // Only plain data (no maps with non-string keys) is encoded here, so this cannot fail;
    // non-finite floats become null, as serde_json does.
    serde_json::to_value(v).unwrap_or(Value::Null)
}

/// `obj[key]` decoded as `T`; the error names `{prefix}{key}`.
fn take<T: DeserializeOwned>(
    obj: &Map<String, Value>,
    prefix: &str,
    key: &str,
) -> Result<T, String> {
    let v = obj
        .get(key)
        .ok_or_else(|| format!("missing field `{prefix}{key}`"))?;
    T::deserialize(v).map_err(|e| format!("field `{prefix}{key}`: {e} (got {})", kind(v)))
}

/// `obj[key]` as an object; the error names `{prefix}{key}`.
fn object<'a>(
    obj: &'a Map<String, Value>,
    prefix: &str,
    key: &str,
) -> Result<&'a Map<String, Value>, String> {
    let v = obj
        .get(key)
        .ok_or_else(|| format!("missing field `{prefix}{key}`"))?;
    v.as_object()
        .ok_or_else(|| format!("field `{prefix}{key}`: expected an object, got {}", kind(v)))
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a bool",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

#[cfg(test)]
mod tests;
