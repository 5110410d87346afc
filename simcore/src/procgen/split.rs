//! Dataset splits and their seeds: which scenes a split's episodes use, the seed and id of each
//! scene, and the disjoint episode seed ranges (see the module docs of [`super`]).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::{ProcgenConfig, generate_apartment};
use crate::scene::Scene;

/// A dataset split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Training episodes in training scenes.
    Train,
    /// Validation episodes in the training scenes.
    ValSeen,
    /// Validation episodes in scenes never trained on.
    ValUnseen,
    /// Test episodes in scenes of their own.
    Test,
}

impl Split {
    /// All splits.
    pub const ALL: [Split; 4] = [Split::Train, Split::ValSeen, Split::ValUnseen, Split::Test];

    /// The split's name: "train", "val_seen", "val_unseen" or "test".
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::ValSeen => "val_seen",
            Split::ValUnseen => "val_unseen",
            Split::Test => "test",
        }
    }

    /// The split whose scenes this split's episodes use (val_seen uses train's).
    pub fn scene_split(self) -> Split {
        match self {
            Split::ValSeen => Split::Train,
            s => s,
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A split name that is not one of ours.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown split `{0}` (expected one of: train, val_seen, val_unseen, test)")]
pub struct UnknownSplit(pub String);

impl FromStr for Split {
    type Err = UnknownSplit;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Split::ALL
            .into_iter()
            .find(|sp| sp.name() == s)
            .ok_or_else(|| UnknownSplit(s.to_string()))
    }
}

/// The seed of scene `index` of `split`: `tag << 32 | index`, with tag 1 for train (and
/// val_seen, which shares train's scenes), 2 for val_unseen and 3 for test.
pub fn scene_seed(split: Split, index: u32) -> u64 {
    let tag: u64 = match split.scene_split() {
        Split::Train | Split::ValSeen => 1,
        Split::ValUnseen => 2,
        Split::Test => 3,
    };
    (tag << 32) | index as u64
}

/// The first episode seed of `split`; each split owns `2^56` seeds from there, disjoint from
/// the other three (val_seen included: its episodes differ from train's, its scenes do not).
pub fn episode_seed_base(split: Split) -> u64 {
    let k: u64 = match split {
        Split::Train => 1,
        Split::ValSeen => 2,
        Split::ValUnseen => 3,
        Split::Test => 4,
    };
    k << 56
}

/// The scene id of scene `index` of `split`, e.g. `procgen/train/000017`; val_seen names the
/// train scenes.
pub fn scene_id(split: Split, index: u32) -> String {
    format!("procgen/{}/{index:06}", split.scene_split().name())
}

/// Scene `index` of `split` (see [`scene_seed`] and [`scene_id`]).
pub fn generate_split_scene(split: Split, index: u32, cfg: &ProcgenConfig) -> Scene {
    generate_apartment(&scene_id(split, index), scene_seed(split, index), cfg)
}
