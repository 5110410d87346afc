//! `learner checkpoint export --out DIR`: everything a user outside this project needs to run a
//! trained policy, in one directory — the weights (`model.safetensors`), the vocabulary
//! (`vocab.json`) with the tokenizer's rules, the action table and chunking, the frame
//! preprocessing and the sequence layout, all described by `manifest.json` — and
//! `check_episode.json`, an episode decoded by this code with every action token's log-prob,
//! against which a re-implementation checks itself (`benches/torch_export.py` for PyTorch).

use std::path::Path;

use anyhow::{Context, Result};
use base64::Engine;
use burn::tensor::Device;
use policy::{Paradigm, Policy};
use serde_json::json;
use simcore::dataset::Vocab;

use crate::checkpoint::Checkpoint;

/// The manifest's `format` and version.
pub const EXPORT_FORMAT: &str = "activevln-policy-export";
/// Raised when a field changes meaning.
pub const EXPORT_FORMAT_VERSION: u32 = 1;
/// Turns of the check episode.
const CHECK_TURNS: usize = 6;

/// Writes the export of checkpoint `ckpt` with `vocab` into `out` (created; files in it
/// replaced). Returns the manifest.
pub fn export_dir(ckpt: &Path, vocab: &Vocab, out: &Path) -> Result<serde_json::Value> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let meta = Checkpoint::export(ckpt, &out.join("model.safetensors"))?;
    let (policy, _, _) = Checkpoint::load(ckpt, &Device::flex())?;
    let c = policy.config();
    if vocab.len() != c.vocab_size {
        anyhow::bail!(
            "the vocabulary has {} words but the policy's embedding has {}",
            vocab.len(),
            c.vocab_size
        );
    }
    write(out, "vocab.json", &serde_json::to_vec_pretty(vocab)?)?;
    let check = check_episode(&policy)?;
    write(out, "check_episode.json", &serde_json::to_vec(&check)?)?;
    let mut files = serde_json::Map::new();
    for name in ["model.safetensors", "vocab.json", "check_episode.json"] {
        let d = crate::checkpoint::digest(&std::fs::read(out.join(name))?);
        files.insert(name.into(), json!({ "bytes": d.bytes, "sha256": d.sha256 }));
    }
    let manifest = json!({
        "format": EXPORT_FORMAT,
        "format_version": EXPORT_FORMAT_VERSION,
        "schema_version": shm_schema::LAYOUT_VERSION,
        "checkpoint": {
            "name": ckpt.file_name().map(|n| n.to_string_lossy().into_owned()),
            "stage": meta.run.stage.to_string(),
            "step": meta.run.step,
            "policy_version": meta.run.policy_version,
            "metrics": meta.run.metrics,
            "model_shape_hash": meta.model_shape_hash,
        },
        "config": c,
        "files": files,
        "tokenizer": {
            "vocab_file": "vocab.json",
            "rule": "lower-case the text, split it at every character that is not alphanumeric \
                     (Unicode), drop empty pieces; each word's id is its index in word_list, \
                     words not in it are <unk>",
            "pad_id": Vocab::PAD,
            "unk_id": vocab.unk_index(),
            "padding": "the instruction always takes max_instruction_len positions: longer \
                        ones are truncated, shorter ones padded with pad_id; a pad position is \
                        a key no other position attends to",
            "max_instruction_len": c.max_instruction_len,
        },
        "actions": {
            "tokens": crate::serve::protocol::action_table(),
            "end_of_turn": policy::actions::END_OF_TURN,
            "stop": policy::actions::STOP,
            "max_chunk": c.max_chunk,
            "chunking": "one turn = one frame, then up to max_chunk merged actions, then \
                         END_OF_TURN (forced once max_chunk actions are out); a STOP ends the \
                         turn and the episode and has no END_OF_TURN. A merged action is \
                         `repeats` copies of VLN-CE primitive `primitive` (0 STOP, 1 \
                         MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT)",
        },
        "image": {
            "size": c.image_size,
            "channels": "RGB",
            "input": "H x W x 3 uint8, row-major (the renderer's camera frame)",
            "preprocessing": "value / 255 - 0.5 per channel, laid out as [3, H, W]; other \
                              sizes resized to image_size x image_size",
        },
        "model": {
            "sequence": match c.paradigm {
                Paradigm::MultiTurn => "the instruction's max_instruction_len word \
                    embeddings (padded), then per turn the frame's \
                    visual_tokens encoder tokens and the turn's action-token embeddings (STOP \
                    never fed), all plus pos_embed at their absolute position",
                Paradigm::SingleTurn => "one sequence per turn: the instruction's \
                    max_instruction_len word embeddings (padded), then the encoder tokens \
                    of the last history_frames frames (oldest first) and the turn's \
                    action-token embeddings (STOP never fed), plus pos_embed; no past actions",
            },
            "encoder": "per encoder_channels entry a 3x3 conv, stride 2, padding 1, then exact \
                        (erf) GELU; flatten [C, H, W]; encoder.proj to visual_tokens x d_model",
            "block": "pre-LayerNorm (eps 1e-5): x += out(attention(qkv(ln1(x)))); \
                      x += ff2(gelu(ff1(ln2(x)))); attention causal with scale 1/sqrt(d_head), \
                      qkv split as [q | k | v] along the feature axis, heads contiguous",
            "head": "head(ln_f(x)) at the last position gives the next action token's logits",
            "linear_weights": "stored [in, out]: y = x @ W + b",
        },
    });
    write(out, "manifest.json", &serde_json::to_vec_pretty(&manifest)?)?;
    Ok(manifest)
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> Result<()> {
    let path = dir.join(name);
    std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// A greedy multi-turn episode over synthetic frames: the instruction, each turn's frame (raw
/// RGB, base64) and decoded tokens with their log-probs at temperature 1.
fn check_episode(policy: &Policy) -> Result<serde_json::Value> {
    let c = policy.config();
    let instruction: Vec<u32> = (2..c.vocab_size.min(14) as u32).collect();
    let mut decoder = policy.start_episode(&instruction)?;
    let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(0);
    let b64 = base64::engine::general_purpose::STANDARD;
    let mut turns = Vec::new();
    for t in 0..CHECK_TURNS {
        if !decoder.has_room() {
            break;
        }
        let (s, n) = (c.image_size, c.frame_channels());
        let frame: Vec<u8> = (0..s * s * n)
            .map(|i| {
                let (p, ch) = (i / n, i % n);
                let (x, y) = (p % s, p / s);
                ((x * 7 + y * 13 + ch * 50 + t * 31) % 256) as u8
            })
            .collect();
        let turn = decoder.act(&frame, policy::Sampling::Greedy, &mut rng)?;
        turns.push(json!({
            "frame_rgb_base64": b64.encode(&frame),
            "tokens": turn.tokens,
            "log_probs": turn.log_probs,
        }));
        if turn.is_stop() {
            break;
        }
    }
    Ok(json!({
        "paradigm": c.paradigm,
        "instruction_tokens": instruction,
        "image_size": c.image_size,
        "turns": turns,
    }))
}
