//! The policy server's wire format: JSON request and response bodies, the action table it
//! publishes, and [`ApiError`], a 4xx/5xx status with the message a client is shown.
//!
//! Version 1, under `/v1/`:
//!
//! | method | path | body | answer |
//! |---|---|---|---|
//! | GET | `/v1/info` | — | [`Info`]: the model, its action table, the limits |
//! | POST | `/v1/episodes` | [`OpenEpisode`] (JSON) | 201, [`Opened`] |
//! | POST | `/v1/episodes/{id}/step` | a frame: `image/png`, or raw RGB bytes (`application/octet-stream`, HWC, the policy's size unless `X-Frame-Size: WxH` names another) | [`StepReply`] |
//! | DELETE | `/v1/episodes/{id}` | — | 204 |
//!
//! Errors are `{"error": "..."}` with 400 (malformed JSON, image or instruction), 404 (unknown
//! path or episode), 405 (method), 409 (the episode ended or its context is full), 413 (body
//! over the limit), 415 (content type), 429 (episode cap reached).

use policy::actions::{END_OF_TURN, MergedAction};
use serde::{Deserialize, Serialize};
use simcore::motion::Action;

/// The protocol's version (the path prefix).
pub const API_VERSION: u32 = 1;

/// The name of action token `token` (`FORWARD_25` … `STOP`, `END_OF_TURN`).
pub fn token_name(token: u32) -> &'static str {
    const NAMES: [&str; 11] = [
        "FORWARD_25",
        "FORWARD_50",
        "FORWARD_75",
        "LEFT_15",
        "LEFT_30",
        "LEFT_45",
        "RIGHT_15",
        "RIGHT_30",
        "RIGHT_45",
        "STOP",
        "END_OF_TURN",
    ];
    NAMES.get(token as usize).copied().unwrap_or("UNKNOWN")
}

/// VLN-CE's name of primitive action `a` (habitat's action ids 0–3).
pub fn primitive_name(a: Action) -> &'static str {
    match a {
        Action::Stop => "STOP",
        Action::MoveForward => "MOVE_FORWARD",
        Action::TurnLeft => "TURN_LEFT",
        Action::TurnRight => "TURN_RIGHT",
    }
}

/// `POST /v1/episodes`: the instruction as text (tokenised with the model's vocabulary) or as
/// token ids; greedy decoding unless a temperature is given.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpenEpisode {
    /// The instruction's text.
    #[serde(default)]
    pub instruction: Option<String>,
    /// The instruction as ids of the model's vocabulary (R2R-CE's `instruction_tokens`,
    /// padding zeros allowed at the end).
    #[serde(default)]
    pub instruction_tokens: Option<Vec<u32>>,
    /// Sample at this temperature (> 0) instead of decoding greedily.
    #[serde(default)]
    pub temperature: Option<f32>,
    /// Seed of the sampler (with `temperature`; default 0).
    #[serde(default)]
    pub seed: Option<u64>,
}

/// The answer to [`OpenEpisode`].
#[derive(Debug, Serialize, Deserialize)]
pub struct Opened {
    /// The episode's id, for its `step` and `DELETE` paths.
    pub episode: String,
    /// The served policy's version.
    pub policy_version: u64,
    /// Tokens the instruction became (after the vocabulary, without padding).
    pub instruction_tokens: Vec<u32>,
    /// How many of them were not in the vocabulary (`<unk>`).
    pub unknown_words: usize,
    /// The instruction was longer than the model's `max_instruction_len` and was cut to it
    /// (`instruction_tokens` is what the model sees).
    pub instruction_truncated: bool,
    /// The frame size the policy sees (other sizes are resized).
    pub frame_width: usize,
    /// The frame height (equal to the width).
    pub frame_height: usize,
}

/// The answer to one frame: the turn's action chunk.
#[derive(Debug, Serialize, Deserialize)]
pub struct StepReply {
    /// Turn index from 0.
    pub turn: u32,
    /// The decoded action tokens: the chunk, then `END_OF_TURN` unless it ended in STOP.
    pub tokens: Vec<u32>,
    /// Their names.
    pub token_names: Vec<String>,
    /// Each token's log-prob under the decoding distribution.
    pub log_probs: Vec<f32>,
    /// The chunk as VLN-CE primitive action ids (0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3
    /// TURN_RIGHT), to execute in order.
    pub primitives: Vec<u8>,
    /// Their names.
    pub primitive_names: Vec<String>,
    /// The chunk ended the episode with STOP.
    pub stop: bool,
    /// The model's context has no room for another turn: the episode cannot go on (an
    /// in-process evaluation counts it as the step budget running out).
    pub context_full: bool,
    /// The served policy's version.
    pub policy_version: u64,
}

/// One row of the action table in [`Info`].
#[derive(Debug, Serialize, Deserialize)]
pub struct ActionToken {
    /// Token id.
    pub id: u32,
    /// Name.
    pub name: String,
    /// The primitive it repeats (`null` for END_OF_TURN).
    pub primitive: Option<u8>,
    /// How many times.
    pub repeats: usize,
}

/// `GET /v1/info`.
#[derive(Debug, Serialize, Deserialize)]
pub struct Info {
    /// [`API_VERSION`].
    pub api_version: u32,
    /// The served policy's version.
    pub policy_version: u64,
    /// The checkpoint served (its directory name).
    pub checkpoint: String,
    /// `multi_turn` or `single_turn`.
    pub paradigm: String,
    /// Frame side in pixels.
    pub image_size: usize,
    /// Frames are RGB-D (depth the fourth byte of each pixel, or a PNG's alpha), not RGB.
    pub depth: bool,
    /// Merged actions per turn at most.
    pub max_chunk: usize,
    /// Instruction vocabulary size.
    pub vocab_size: usize,
    /// The action tokens.
    pub actions: Vec<ActionToken>,
    /// Episodes open now.
    pub episodes_open: usize,
    /// At most this many at once.
    pub max_episodes: usize,
    /// Request bodies above this many bytes are refused.
    pub max_body_bytes: usize,
    /// Episodes idle this long are closed.
    pub idle_timeout_s: f64,
}

/// The action table of [`Info`].
pub fn action_table() -> Vec<ActionToken> {
    (MergedAction::ALL.iter())
        .map(|a| ActionToken {
            id: a.token(),
            name: token_name(a.token()).to_owned(),
            primitive: Some(a.primitive().id()),
            repeats: a.repeats(),
        })
        .chain(std::iter::once(ActionToken {
            id: END_OF_TURN,
            name: token_name(END_OF_TURN).to_owned(),
            primitive: None,
            repeats: 0,
        }))
        .collect()
}

/// A refused request: its status and the message the client gets as `{"error": ...}`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiError {
    /// HTTP status.
    pub status: u16,
    /// What was wrong.
    pub message: String,
}

impl ApiError {
    /// A refusal with `status`.
    pub fn new(status: u16, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }

    /// 400.
    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::new(400, message)
    }

    /// The JSON body.
    pub fn body(&self) -> String {
        serde_json::json!({ "error": self.message }).to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_action_table_names_every_token_once_in_id_order() {
        let table = action_table();
        assert_eq!(table.len(), policy::actions::ACTION_VOCAB_SIZE);
        for (i, row) in table.iter().enumerate() {
            assert_eq!(row.id as usize, i);
            assert_ne!(row.name, "UNKNOWN");
        }
        assert_eq!(table[1].name, "FORWARD_50");
        assert_eq!((table[1].primitive, table[1].repeats), (Some(1), 2));
        assert_eq!(table[9].primitive, Some(0), "STOP is habitat's action 0");
    }
}
