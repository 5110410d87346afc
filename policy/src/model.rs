//! The multi-turn navigation policy: a small CNN that turns each frame into K visual tokens, a
//! causal pre-LN transformer over the interleaved sequence `[instruction, V1, A1, V2, A2, …]`
//! (A_t = the turn's action tokens, chunk then END_OF_TURN) and an action head.
//!
//! Training uses [`Policy::forward_sequence`] (teacher forcing over whole sequences); acting
//! uses [`Policy::begin`] and [`DecodeState`], which keeps a true per-layer KV cache across
//! turns, or [`Policy::start_episode`], which also covers the single-turn paradigm. Both paths
//! compute the same log-probs (tested to 1e-4).
//!
//! # Sequence layout
//!
//! Positions `0..max_instruction_len` hold the instruction, truncated or padded with
//! [`simcore::dataset::Vocab::PAD`]; padded positions are masked as attention keys. Each frame
//! then takes `visual_tokens` positions and each action token one. The output at position `p`
//! predicts the token at `p + 1` when that is an action token: the last visual token of a turn
//! predicts the first action, each action token predicts the next, and END_OF_TURN (followed
//! by a frame) and STOP (the end) predict nothing.
//!
//! Positions are learned absolute embeddings, so the KV-cached decoder and the full forward see
//! identical inputs.
//!
//! # Backends
//!
//! There are no backend generics: the same [`Policy`] runs on `Device::flex()` (actor) and on
//! `Device::flex().autodiff()` (learner). Use `policy.valid()` to drop autodiff for rollouts.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{
    Embedding, EmbeddingConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig, PaddingConfig2d,
};
use burn::store::ModuleRecord;
use burn::tensor::activation::{gelu, log_softmax};
use burn::tensor::module::attention;
use burn::tensor::ops::AttentionModuleOptions;
use burn::tensor::{Bool, Bytes, Device, Int, Tensor, TensorData};
use rand::Rng;
use serde::{Deserialize, Serialize};
use simcore::dataset::Vocab;

use crate::actions::{ACTION_VOCAB_SIZE, END_OF_TURN, STOP, is_action_token};
use crate::error::{Error, Result};
use crate::kv_cache::{KvCache, LayerCache};

mod window;
pub use window::SlidingDecoder;

/// How past context enters each decision (the paper's ablation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Paradigm {
    /// One sequence per episode: instruction, then every frame and every past action.
    #[default]
    MultiTurn,
    /// One sequence per step: instruction and the last `history_frames` frames, no past actions.
    SingleTurn,
}

/// Architecture and sequence limits of a [`Policy`].
///
/// The defaults are a quickstart model that trains on 2 CPU cores (1.41 M parameters with a
/// 1000-word vocabulary; the encoder's projection is 0.52 M of them).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyConfig {
    /// Multi-turn or single-turn context. Default `multi_turn`.
    pub paradigm: Paradigm,
    /// Width of the transformer. Default 128.
    pub d_model: usize,
    /// Attention heads; must divide `d_model`. Default 4.
    pub n_heads: usize,
    /// Transformer layers. Default 3.
    pub n_layers: usize,
    /// Hidden width of the feed-forward blocks. Default 512.
    pub d_ff: usize,
    /// Visual tokens per frame (K). Default 4.
    pub visual_tokens: usize,
    /// Side of the square input frames in pixels. Default 64.
    pub image_size: usize,
    /// Frames carry depth as a fourth channel beside RGB (the actors then render it; see
    /// `simcore::render::Frame::observation` for its encoding). VLN-CE's agents see depth.
    /// Default false: RGB only.
    pub depth: bool,
    /// Output channels of the encoder's stride-2 3×3 convolutions, one entry per layer; the image
    /// side must be divisible by `2^len`. Default `[32, 64, 64, 64]` (64×64 → 4×4).
    pub encoder_channels: Vec<usize>,
    /// Stop gradients at the encoder output, so IL/RL leave the CNN untouched. Default false.
    pub freeze_encoder: bool,
    /// Instruction vocabulary size, pad (id 0) included. Default 1000.
    pub vocab_size: usize,
    /// Instruction positions; longer instructions are truncated. Default 64.
    pub max_instruction_len: usize,
    /// Most positions a sequence may use (instruction included). Default 512.
    pub max_seq_len: usize,
    /// Most merged actions per turn before END_OF_TURN is forced. Default 3.
    pub max_chunk: usize,
    /// Frames a single-turn step sees (the current one included). Default 8.
    pub history_frames: usize,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            paradigm: Paradigm::MultiTurn,
            d_model: 128,
            n_heads: 4,
            n_layers: 3,
            d_ff: 512,
            visual_tokens: 4,
            image_size: 64,
            depth: false,
            encoder_channels: vec![32, 64, 64, 64],
            freeze_encoder: false,
            vocab_size: 1000,
            max_instruction_len: 64,
            max_seq_len: 512,
            max_chunk: crate::actions::DEFAULT_MAX_CHUNK,
            history_frames: 8,
        }
    }
}

impl PolicyConfig {
    /// Checks every constraint and reports all violations at once.
    pub fn validate(&self) -> Result<()> {
        let mut problems = Vec::new();
        if self.d_model == 0 || self.n_heads == 0 || !self.d_model.is_multiple_of(self.n_heads) {
            problems.push(format!(
                "n_heads {} must divide d_model {}",
                self.n_heads, self.d_model
            ));
        }
        for (name, v) in [
            ("n_layers", self.n_layers),
            ("d_ff", self.d_ff),
            ("visual_tokens", self.visual_tokens),
            ("vocab_size", self.vocab_size),
            ("max_chunk", self.max_chunk),
            ("history_frames", self.history_frames),
        ] {
            if v == 0 {
                problems.push(format!("{name} must be positive"));
            }
        }
        let div = 1usize << self.encoder_channels.len().min(16);
        if self.encoder_channels.is_empty() || self.encoder_channels.contains(&0) {
            problems.push("encoder_channels must be non-empty and positive".to_owned());
        } else if self.image_size == 0 || !self.image_size.is_multiple_of(div) {
            problems.push(format!(
                "image_size {} must be a positive multiple of {div} (2^encoder layers)",
                self.image_size
            ));
        }
        let min_len = self.max_instruction_len + self.visual_tokens + self.max_chunk + 1;
        if self.max_seq_len < min_len {
            problems.push(format!(
                "max_seq_len {} must hold at least one turn ({min_len})",
                self.max_seq_len
            ));
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(Error::InvalidConfig(problems.join("; ")))
        }
    }

    /// Channels of a frame: RGB, then depth when the policy sees it.
    pub fn frame_channels(&self) -> usize {
        3 + usize::from(self.depth)
    }

    /// Bytes of one frame (`frame_channels * image_size²`, interleaved per pixel).
    pub fn frame_bytes(&self) -> usize {
        self.frame_channels() * self.image_size * self.image_size
    }
}

impl PolicyConfig {
    /// A policy small enough for unit tests of the policy and of the training code: two layers
    /// of width 32, 16×16 frames, a 40-word vocabulary and 12 instruction positions.
    pub fn tiny_for_tests() -> Self {
        Self {
            d_model: 32,
            n_heads: 2,
            n_layers: 2,
            d_ff: 64,
            image_size: 16,
            encoder_channels: vec![8, 8],
            vocab_size: 40,
            max_instruction_len: 12,
            max_seq_len: 96,
            ..Self::default()
        }
    }
}

/// The CNN frame encoder: stride-2 3×3 convolutions with GELU, then a linear map of the
/// flattened feature map to K visual tokens.
#[derive(Module, Debug)]
pub struct ImageEncoder {
    convs: Vec<Conv2d>,
    proj: Linear,
    #[module(skip)]
    tokens: usize,
    #[module(skip)]
    d_model: usize,
}

impl ImageEncoder {
    fn new(config: &PolicyConfig, device: &Device) -> Self {
        let mut convs = Vec::new();
        let mut c_in = config.frame_channels();
        for &c in &config.encoder_channels {
            convs.push(
                Conv2dConfig::new([c_in, c], [3, 3])
                    .with_stride([2, 2])
                    .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                    .init(device),
            );
            c_in = c;
        }
        let side = config.image_size >> config.encoder_channels.len();
        let proj = LinearConfig::new(c_in * side * side, config.visual_tokens * config.d_model)
            .init(device);
        Self {
            convs,
            proj,
            tokens: config.visual_tokens,
            d_model: config.d_model,
        }
    }

    /// Encodes `[n, C, H, W]` images (values in [-0.5, 0.5]) into `[n, K, d_model]` tokens.
    pub fn forward(&self, images: Tensor<4>) -> Tensor<3> {
        let n = images.dims()[0];
        let mut x = images;
        for conv in &self.convs {
            x = gelu(conv.forward(x));
        }
        let [_, c, h, w] = x.dims();
        let flat: Tensor<2> = x.reshape([n, c * h * w]);
        self.proj
            .forward(flat)
            .reshape([n, self.tokens, self.d_model])
    }
}

/// One pre-LN transformer block with a hand-written causal attention that can use a KV cache.
#[derive(Module, Debug)]
pub struct Block {
    ln1: LayerNorm,
    qkv: Linear,
    out: Linear,
    ln2: LayerNorm,
    ff1: Linear,
    ff2: Linear,
    #[module(skip)]
    n_heads: usize,
}

impl Block {
    fn new(config: &PolicyConfig, device: &Device) -> Self {
        let d = config.d_model;
        Self {
            ln1: LayerNormConfig::new(d).init(device),
            qkv: LinearConfig::new(d, 3 * d).init(device),
            out: LinearConfig::new(d, d).init(device),
            ln2: LayerNormConfig::new(d).init(device),
            ff1: LinearConfig::new(d, config.d_ff).init(device),
            ff2: LinearConfig::new(config.d_ff, d).init(device),
            n_heads: config.n_heads,
        }
    }

    /// `x`: `[b, s, d]`; `mask`: `[b, 1, s, s_total]` with `true` = not attended; with a cache
    /// the new keys and values are appended and attention covers the whole cached prefix.
    fn forward(
        &self,
        x: Tensor<3>,
        mask: Tensor<4, Bool>,
        cache: Option<&mut LayerCache>,
    ) -> Tensor<3> {
        let [b, s, d] = x.dims();
        let h = self.n_heads;
        let dh = d / h;
        let qkv = self.qkv.forward(self.ln1.forward(x.clone()));
        let heads = |t: Tensor<3>| t.reshape([b, s, h, dh]).swap_dims(1, 2);
        let q = heads(qkv.clone().narrow(2, 0, d));
        let k = heads(qkv.clone().narrow(2, d, d));
        let v = heads(qkv.narrow(2, 2 * d, d));
        let (k, v) = match cache {
            Some(c) => c.append(k, v),
            None => (k, v),
        };
        let s_k = k.dims()[2];
        let mask = mask.expand([b, h, s, s_k]);
        let options = AttentionModuleOptions {
            scale: None,
            softcap: None,
            is_causal: false,
        };
        let ctx = attention(q, k, v, Some(mask), None, options);
        let ctx: Tensor<3> = ctx.swap_dims(1, 2).reshape([b, s, d]);
        let x = x + self.out.forward(ctx);
        let y = self
            .ff2
            .forward(gelu(self.ff1.forward(self.ln2.forward(x.clone()))));
        x + y
    }
}

/// One element of a [`Sequence`] after the instruction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SeqItem {
    /// A frame (index into the batch's frame list); it takes `visual_tokens` positions.
    Frame(usize),
    /// An action-vocabulary token (see [`crate::actions`]), a target of the loss.
    Action(u32),
    /// An action token given as context only: in the input, never a target (DAgger's executed
    /// history before the labelled turn).
    Given(u32),
    /// A target on a side branch (DAgger's label of a turn whose executed chunk differs): a run
    /// of labels takes the positions the turn's executed tokens take after it, attends what
    /// came before and its own run, and is attended by nothing else, so the tokens after the
    /// run see the executed history alone.
    Label(u32),
}

/// A token sequence for teacher forcing: the instruction, then frames and action tokens.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Sequence {
    /// Instruction token ids (`Vocab` ids; padding 0 is allowed and masked).
    pub instruction: Vec<u32>,
    /// Frames and action tokens in order.
    pub items: Vec<SeqItem>,
}

impl Sequence {
    /// A multi-turn sequence: turn `t` is frame `frames[t]` then `turns[t]`'s tokens (chunk and
    /// END_OF_TURN, as decoded).
    pub fn multi_turn(instruction: &[u32], frames: &[usize], turns: &[Vec<u32>]) -> Self {
        let mut items = Vec::new();
        for (f, tokens) in frames.iter().zip(turns) {
            items.push(SeqItem::Frame(*f));
            items.extend(tokens.iter().map(|&t| SeqItem::Action(t)));
        }
        Self {
            instruction: instruction.to_vec(),
            items,
        }
    }

    /// A single-turn sequence: the given history frames, then one turn's tokens.
    pub fn single_turn(instruction: &[u32], frames: &[usize], tokens: &[u32]) -> Self {
        let items = frames
            .iter()
            .map(|&f| SeqItem::Frame(f))
            .chain(tokens.iter().map(|&t| SeqItem::Action(t)))
            .collect();
        Self {
            instruction: instruction.to_vec(),
            items,
        }
    }

    /// Shifts the frame indices by `base`: the sequence's episode's frames start there in a
    /// batch's frame list.
    pub fn shift_frames(&mut self, base: usize) {
        for item in &mut self.items {
            if let SeqItem::Frame(f) = item {
                *f += base;
            }
        }
    }

    /// Slots this sequence takes in a batch with instruction length `l` and `k` tokens per
    /// frame (label runs included).
    pub fn len_with(&self, l: usize, k: usize) -> usize {
        l + self
            .items
            .iter()
            .map(|it| match it {
                SeqItem::Frame(_) => k,
                SeqItem::Action(_) | SeqItem::Given(_) | SeqItem::Label(_) => 1,
            })
            .sum::<usize>()
    }

    /// Positions of the context this sequence needs (label runs share the executed tokens'):
    /// what `max_seq_len` bounds.
    pub fn positions_with(&self, l: usize, k: usize) -> usize {
        let labels = (self.items.iter())
            .filter(|it| matches!(it, SeqItem::Label(_)))
            .count();
        self.len_with(l, k) - labels
    }

    /// Whether any item is a [`SeqItem::Label`].
    pub fn has_labels(&self) -> bool {
        self.items.iter().any(|it| matches!(it, SeqItem::Label(_)))
    }
}

/// The training sequences of one episode under `config.paradigm`: turn `t` observed frame `t`
/// (an index into the episode's frames) and emitted `turns[t]`.
///
/// Multi-turn gives one sequence; single-turn gives one per turn, each with the last
/// `history_frames` frames.
pub fn episode_sequences(
    config: &PolicyConfig,
    instruction: &[u32],
    turns: &[Vec<u32>],
) -> Vec<Sequence> {
    let frames: Vec<usize> = (0..turns.len()).collect();
    match config.paradigm {
        Paradigm::MultiTurn => vec![Sequence::multi_turn(instruction, &frames, turns)],
        Paradigm::SingleTurn => turns
            .iter()
            .enumerate()
            .map(|(t, tokens)| {
                let first = (t + 1).saturating_sub(config.history_frames);
                Sequence::single_turn(instruction, &frames[first..=t], tokens)
            })
            .collect(),
    }
}

/// The training sequences of a DAgger episode: turn `t` observed frame `t`, executed
/// `executed[t]` and was labelled `labels[t]` (the expert's chunk from there). Only the labels
/// are targets, each in the context of the frames and executed tokens before it (the history
/// the policy sees when it acts). Multi-turn gives one sequence: a turn whose executed chunk is
/// its label is a target as it stands; otherwise the label is a [`SeqItem::Label`] run that no
/// later token sees, followed by the executed tokens as context. Single-turn gives one
/// sequence per turn, with the last `history_frames` frames.
pub fn labelled_sequences(
    config: &PolicyConfig,
    instruction: &[u32],
    executed: &[Vec<u32>],
    labels: &[Vec<u32>],
) -> Vec<Sequence> {
    match config.paradigm {
        Paradigm::SingleTurn => episode_sequences(config, instruction, labels),
        Paradigm::MultiTurn => {
            let mut items = Vec::new();
            for (t, (exec, label)) in executed.iter().zip(labels).enumerate() {
                items.push(SeqItem::Frame(t));
                if exec == label {
                    items.extend(exec.iter().map(|&tok| SeqItem::Action(tok)));
                } else {
                    items.extend(label.iter().map(|&tok| SeqItem::Label(tok)));
                    items.extend(exec.iter().map(|&tok| SeqItem::Given(tok)));
                }
            }
            vec![Sequence {
                instruction: instruction.to_vec(),
                items,
            }]
        }
    }
}

/// The training sequences of a recovery demonstration (DART): turn `t` observed frame `t` and
/// executed `executed[t]`, which the expert chose unless `perturbed[t]` (a random chunk). Only
/// the expert's turns are targets; a perturbed turn's tokens are context, as the policy will
/// see its own mistakes. Multi-turn gives one sequence; single-turn one per expert turn.
pub fn perturbed_sequences(
    config: &PolicyConfig,
    instruction: &[u32],
    executed: &[Vec<u32>],
    perturbed: &[bool],
) -> Vec<Sequence> {
    let frames: Vec<usize> = (0..executed.len()).collect();
    match config.paradigm {
        Paradigm::SingleTurn => (executed.iter().zip(perturbed).enumerate())
            .filter(|(_, (_, p))| !**p)
            .map(|(t, (tokens, _))| {
                let first = (t + 1).saturating_sub(config.history_frames);
                Sequence::single_turn(instruction, &frames[first..=t], tokens)
            })
            .collect(),
        Paradigm::MultiTurn => {
            let mut items = Vec::new();
            for (t, (tokens, &p)) in executed.iter().zip(perturbed).enumerate() {
                items.push(SeqItem::Frame(t));
                let item = if p { SeqItem::Given } else { SeqItem::Action };
                items.extend(tokens.iter().map(|&tok| item(tok)));
            }
            vec![Sequence {
                instruction: instruction.to_vec(),
                items,
            }]
        }
    }
}

/// The result of [`Policy::forward_sequence`].
#[derive(Clone, Debug)]
pub struct SequenceOutput {
    /// Action-head logits at every position, `[batch, positions, ACTION_VOCAB_SIZE]`.
    pub logits: Tensor<3>,
    /// The next-token target per position, `[batch, positions]` (0 where `mask` is 0).
    pub targets: Tensor<2, Int>,
    /// 1.0 where a position predicts an action token, else 0.0, `[batch, positions]`.
    pub mask: Tensor<2>,
    /// Per sequence, the positions with a target, in order (one per action token).
    pub target_positions: Vec<Vec<usize>>,
}

impl SequenceOutput {
    /// Log-probs of the targets, `[batch, positions]`, at sampling temperature `temperature`
    /// (logits divided by it; 1.0 for plain log-probs), zero where there is no target.
    pub fn target_log_probs(&self, temperature: f32) -> Tensor<2> {
        let [b, t, _] = self.logits.dims();
        let logits = if temperature > 0.0 && temperature != 1.0 {
            self.logits.clone().div_scalar(temperature)
        } else {
            self.logits.clone()
        };
        let logp = log_softmax(logits, 2)
            .gather(2, self.targets.clone().unsqueeze_dim(2))
            .reshape([b, t]);
        logp * self.mask.clone()
    }

    /// [`Self::target_log_probs`] read back per sequence, one value per action token in order.
    pub fn per_sequence_log_probs(&self, temperature: f32) -> Vec<Vec<f32>> {
        let t = self.logits.dims()[1];
        let flat = to_vec(self.target_log_probs(temperature));
        self.target_positions
            .iter()
            .enumerate()
            .map(|(b, ps)| ps.iter().map(|&p| flat[b * t + p]).collect())
            .collect()
    }
}

/// The navigation policy (see the module docs).
#[derive(Module, Debug)]
pub struct Policy {
    encoder: ImageEncoder,
    word_embed: Embedding,
    action_embed: Embedding,
    pos_embed: Embedding,
    blocks: Vec<Block>,
    ln_f: LayerNorm,
    head: Linear,
    #[module(skip)]
    config: PolicyConfig,
}

impl Policy {
    /// A randomly initialised policy on `device` (`Device::flex()` or
    /// `Device::flex().autodiff()`).
    pub fn new(config: &PolicyConfig, device: &Device) -> Result<Self> {
        Ok(Self::lazy(config, device)?.materialized())
    }

    /// The modules with their parameters not drawn yet (what a record is loaded into: its
    /// weights replace them before anything uses them).
    fn lazy(config: &PolicyConfig, device: &Device) -> Result<Self> {
        config.validate()?;
        let d = config.d_model;
        Ok(Self {
            encoder: ImageEncoder::new(config, device),
            word_embed: EmbeddingConfig::new(config.vocab_size, d).init(device),
            action_embed: EmbeddingConfig::new(ACTION_VOCAB_SIZE, d).init(device),
            pos_embed: EmbeddingConfig::new(config.max_seq_len, d).init(device),
            blocks: (0..config.n_layers)
                .map(|_| Block::new(config, device))
                .collect(),
            ln_f: LayerNormConfig::new(d).init(device),
            head: LinearConfig::new(d, ACTION_VOCAB_SIZE).init(device),
            config: config.clone(),
        })
    }

    /// Draws every parameter now, in module order. burn initialises a parameter lazily, when
    /// it is first used; left lazy, the backend seed's draws would go to parameters in the
    /// order of first use — which the number of gradient shards (threads forking the policy)
    /// changes — so the initial weights would depend on `run.grad_shards`, not on the seed
    /// alone.
    fn materialized(self) -> Self {
        struct Touch;
        impl burn::module::ModuleVisitor for Touch {
            fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
                let _ = param.val();
            }
        }
        self.visit(&mut Touch);
        self
    }

    /// The configuration this policy was built with.
    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    /// The same weights with the image encoder frozen (`true`: no gradient reaches it) or
    /// trained; the architecture is unchanged.
    pub fn with_frozen_encoder(mut self, freeze: bool) -> Self {
        self.config.freeze_encoder = freeze;
        self
    }

    /// The device the parameters live on.
    pub fn device(&self) -> Device {
        self.head.weight.val().device()
    }

    /// The weights as burnpack bytes (a [`ModuleRecord`]), for snapshots and checkpoints.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let bytes = self.clone().into_record().into_bytes()?;
        Ok(bytes[..].to_vec())
    }

    /// A policy with `config`'s architecture on `device` and the weights in `bytes`
    /// (from [`Self::to_bytes`]); fails when shapes or names do not match.
    pub fn from_bytes(config: &PolicyConfig, bytes: &[u8], device: &Device) -> Result<Self> {
        let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))?;
        Ok(Self::lazy(config, device)?.try_load_record(record)?)
    }

    /// Parameter counts per top-level module (`encoder`, `word_embed`, `action_embed`,
    /// `pos_embed`, `blocks.N`, `ln_f`, `head`); their sum is [`Module::num_params`].
    pub fn parameter_counts(&self) -> Vec<(String, usize)> {
        let mut out = vec![
            ("encoder".to_owned(), self.encoder.num_params()),
            ("word_embed".to_owned(), self.word_embed.num_params()),
            ("action_embed".to_owned(), self.action_embed.num_params()),
            ("pos_embed".to_owned(), self.pos_embed.num_params()),
        ];
        for (i, b) in self.blocks.iter().enumerate() {
            out.push((format!("blocks.{i}"), b.num_params()));
        }
        out.push(("ln_f".to_owned(), self.ln_f.num_params()));
        out.push(("head".to_owned(), self.head.num_params()));
        out
    }

    /// Encodes frames (HWC bytes of `image_size²` pixels, RGB or RGB-D) into `[n, K, d_model]`
    /// visual tokens, outside the autodiff graph when the encoder is frozen.
    pub fn encode_frames(&self, frames: &[&[u8]]) -> Result<Tensor<3>> {
        let c = &self.config;
        let (s, per, channels) = (c.image_size, c.frame_bytes(), c.frame_channels());
        let mut data = vec![0f32; frames.len() * per];
        for (i, f) in frames.iter().enumerate() {
            if f.len() != per {
                return Err(Error::FrameSize {
                    got: f.len(),
                    expected: per,
                    size: s,
                });
            }
            let img = &mut data[i * per..(i + 1) * per];
            for (p, px) in f.chunks_exact(channels).enumerate() {
                for (ch, &v) in px.iter().enumerate() {
                    img[ch * s * s + p] = f32::from(v) / 255.0 - 0.5;
                }
            }
        }
        let images = Tensor::<4>::from_data(
            TensorData::new(data, [frames.len(), channels, s, s]),
            &self.device(),
        );
        // A frozen encoder runs without autodiff and its tokens enter the graph as constants.
        // (`detach` on its output leaked: burn kept the encoder's graph of every step that no
        // backward pass ever consumed, ~0.4 GB per RL iteration.)
        Ok(if c.freeze_encoder && images.is_autodiff() {
            self.encoder.valid().forward(images.inner()).autodiff()
        } else {
            self.encoder.forward(images)
        })
    }

    fn check_instruction(&self, instruction: &[u32]) -> Result<Vec<u32>> {
        let l = self.config.max_instruction_len;
        let mut ids: Vec<u32> = instruction.iter().copied().take(l).collect();
        if let Some(&token) = ids.iter().find(|&&t| t as usize >= self.config.vocab_size) {
            return Err(Error::InvalidInstructionToken {
                token,
                vocab: self.config.vocab_size,
            });
        }
        ids.resize(l, Vocab::PAD);
        Ok(ids)
    }

    /// Teacher-forced forward pass over a batch of sequences (right-padded to the longest).
    ///
    /// `frames` holds HWC RGB bytes; [`SeqItem::Frame`] indexes into it, and a frame used by
    /// several sequences is encoded once.
    pub fn forward_sequence(&self, seqs: &[Sequence], frames: &[&[u8]]) -> Result<SequenceOutput> {
        if seqs.is_empty() {
            return Err(Error::EmptyBatch);
        }
        let c = &self.config;
        let (l, k, v, d) = (
            c.max_instruction_len,
            c.visual_tokens,
            c.vocab_size,
            c.d_model,
        );
        let b = seqs.len();
        let t = seqs.iter().map(|s| s.len_with(l, k)).max().unwrap_or(l);
        let positions = (seqs.iter().map(|s| s.positions_with(l, k)))
            .max()
            .unwrap_or(l);
        if positions > c.max_seq_len {
            return Err(Error::SequenceTooLong {
                len: positions,
                max: c.max_seq_len,
            });
        }
        let labelled = seqs.iter().any(Sequence::has_labels);
        let a = ACTION_VOCAB_SIZE;
        let vis_base = v + a;
        // Row of the embedding table each position reads; end padding reads the pad word.
        let mut rows = vec![0i64; b * t];
        let mut masked = vec![true; b * t];
        let mut targets = vec![0i64; b * t];
        let mut loss_mask = vec![0f32; b * t];
        let mut target_positions = Vec::with_capacity(b);
        // Per slot: its position id, and the label run it belongs to (0: none).
        let mut pos_ids: Vec<i64> = (0..b).flat_map(|_| 0..t as i64).collect();
        let mut branch = vec![0u32; b * t];
        for (bi, seq) in seqs.iter().enumerate() {
            let row = &mut rows[bi * t..(bi + 1) * t];
            let msk = &mut masked[bi * t..(bi + 1) * t];
            for (p, &w) in self.check_instruction(&seq.instruction)?.iter().enumerate() {
                row[p] = i64::from(w);
                msk[p] = w == Vocab::PAD;
            }
            let mut p = l;
            // The position id of the next slot outside label runs, and of the next label.
            let (mut pos, mut label_pos, mut run) = (l, l, 0u32);
            let mut positions = Vec::new();
            for item in &seq.items {
                match *item {
                    SeqItem::Frame(f) => {
                        if f >= frames.len() {
                            return Err(Error::FrameIndex {
                                index: f,
                                count: frames.len(),
                            });
                        }
                        for j in 0..k {
                            row[p + j] = (vis_base + f * k + j) as i64;
                            msk[p + j] = false;
                            pos_ids[bi * t + p + j] = (pos + j) as i64;
                        }
                        p += k;
                        pos += k;
                    }
                    SeqItem::Action(tok) | SeqItem::Given(tok) | SeqItem::Label(tok) => {
                        if !is_action_token(tok) {
                            return Err(Error::InvalidActionToken(tok));
                        }
                        let label = matches!(item, SeqItem::Label(_));
                        let after_run = branch[bi * t + p - 1] != 0;
                        if label && !after_run {
                            // A new label run, at the positions the executed tokens take next.
                            run += 1;
                            label_pos = pos;
                        }
                        if matches!(item, SeqItem::Action(_)) && after_run {
                            return Err(Error::TargetAfterLabels);
                        }
                        if !matches!(item, SeqItem::Given(_)) {
                            // The previous slot predicts this token.
                            targets[bi * t + p - 1] = i64::from(tok);
                            loss_mask[bi * t + p - 1] = 1.0;
                            positions.push(p - 1);
                        }
                        row[p] = (v + tok as usize) as i64;
                        msk[p] = false;
                        if label {
                            pos_ids[bi * t + p] = label_pos as i64;
                            branch[bi * t + p] = run;
                            label_pos += 1;
                        } else {
                            pos_ids[bi * t + p] = pos as i64;
                            pos += 1;
                        }
                        p += 1;
                    }
                }
            }
            // End padding reads position 0 (it is masked and never a target).
            pos_ids[bi * t + p..(bi + 1) * t].fill(0);
            target_positions.push(positions);
        }
        let device = self.device();
        let mut parts = vec![self.word_embed.weight.val(), self.action_embed.weight.val()];
        if !frames.is_empty() {
            let vis = self.encode_frames(frames)?;
            parts.push(vis.reshape([frames.len() * k, d]));
        }
        let table = Tensor::cat(parts, 0);
        let idx = Tensor::<1, Int>::from_data(TensorData::new(rows, [b * t]), &device);
        let x: Tensor<3> = table.select(0, idx).reshape([b, t, d]);
        let x = if labelled {
            let ids = Tensor::<1, Int>::from_data(TensorData::new(pos_ids, [b * t]), &device);
            x + self
                .pos_embed
                .weight
                .val()
                .select(0, ids)
                .reshape([b, t, d])
        } else {
            // Slot = position: the plain broadcast (and its gradient) of every other batch.
            x + self
                .pos_embed
                .weight
                .val()
                .narrow(0, 0, t)
                .unsqueeze_dim::<3>(0)
        };

        let mut mask = vec![false; b * t * t];
        for bi in 0..b {
            let branch = &branch[bi * t..(bi + 1) * t];
            for q in 0..t {
                let m = &mut mask[(bi * t + q) * t..(bi * t + q + 1) * t];
                for (kk, mk) in m.iter_mut().enumerate() {
                    let other_run = branch[kk] != 0 && branch[kk] != branch[q];
                    *mk = kk > q || (kk != q && masked[bi * t + kk]) || other_run;
                }
            }
        }
        let mask = Tensor::<4, Bool>::from_data(TensorData::new(mask, [b, 1, t, t]), &device);
        let mut x = x;
        for block in &self.blocks {
            x = block.forward(x, mask.clone(), None);
        }
        let logits = self.head.forward(self.ln_f.forward(x));
        Ok(SequenceOutput {
            logits,
            targets: Tensor::<2, Int>::from_data(TensorData::new(targets, [b, t]), &device),
            mask: Tensor::<2>::from_data(TensorData::new(loss_mask, [b, t]), &device),
            target_positions,
        })
    }

    /// Starts incremental decoding: runs the instruction through the model into a fresh KV
    /// cache. The state owns a (cheap, shared-weight) clone of the policy.
    pub fn begin(&self, instruction: &[u32]) -> Result<DecodeState> {
        let ids = self.check_instruction(instruction)?;
        let masked: Vec<bool> = ids.iter().map(|&w| w == Vocab::PAD).collect();
        let n = ids.len();
        let idx = Tensor::<1, Int>::from_data(
            TensorData::new(ids.iter().map(|&w| i64::from(w)).collect(), [n]),
            &self.device(),
        );
        let x = self
            .word_embed
            .weight
            .val()
            .select(0, idx)
            .unsqueeze_dim::<3>(0);
        let mut state = DecodeState {
            policy: self.clone(),
            cache: KvCache::new(self.config.n_layers),
            last_logits: None,
            ended: false,
            turn_start: None,
        };
        state.feed(x, &masked)?;
        state.last_logits = None;
        Ok(state)
    }

    /// Starts an evaluated episode: as [`Self::start_episode`], but a multi-turn context slides
    /// over its recent turns instead of filling up ([`SlidingDecoder`]), so that the episode
    /// runs to STOP or its step limit.
    pub fn start_evaluation(&self, instruction: &[u32]) -> Result<EpisodeDecoder> {
        Ok(match self.start_episode(instruction)? {
            EpisodeDecoder::MultiTurn(state) => {
                EpisodeDecoder::Sliding(SlidingDecoder::new(state, instruction))
            }
            single => single,
        })
    }

    /// Starts an episode under the configured paradigm (see [`EpisodeDecoder`]).
    pub fn start_episode(&self, instruction: &[u32]) -> Result<EpisodeDecoder> {
        let prefix = self.begin(instruction)?;
        Ok(match self.config.paradigm {
            Paradigm::MultiTurn => EpisodeDecoder::MultiTurn(prefix),
            Paradigm::SingleTurn => EpisodeDecoder::SingleTurn {
                prefix,
                history: Vec::new(),
            },
        })
    }
}

/// How [`DecodeState::sample_turn`] picks tokens.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Sampling {
    /// The most likely token; log-probs are reported at temperature 1.
    Greedy,
    /// Sample from `softmax(logits / temperature)`; log-probs are of that distribution.
    Temperature(f32),
}

/// The tokens of one decoded turn.
#[derive(Clone, Debug, PartialEq)]
pub struct Turn {
    /// Action tokens in order: the chunk, then END_OF_TURN unless the chunk ended in STOP.
    pub tokens: Vec<u32>,
    /// Behaviour log-prob of each token (under the sampling distribution).
    pub log_probs: Vec<f32>,
    /// Whether each token was chosen by the policy (false: END_OF_TURN forced after
    /// `max_chunk` actions; its log-prob is still the model's).
    pub sampled: Vec<bool>,
}

impl Turn {
    /// Whether the turn ended the episode with STOP.
    pub fn is_stop(&self) -> bool {
        self.tokens.last() == Some(&STOP)
    }
}

/// Incremental decoding state: the KV cache of everything seen so far, carried across turns.
#[derive(Clone, Debug)]
pub struct DecodeState {
    policy: Policy,
    cache: KvCache,
    last_logits: Option<Vec<f32>>,
    ended: bool,
    /// Where the last decoded turn began: the cache length and the logits after its frame.
    turn_start: Option<(usize, Vec<f32>)>,
}

impl DecodeState {
    /// Positions decoded so far.
    pub fn len(&self) -> usize {
        self.cache.len()
    }

    /// Whether nothing has been decoded (never true after [`Policy::begin`]).
    pub fn is_empty(&self) -> bool {
        self.cache.is_empty()
    }

    /// Whether the episode ended with STOP.
    pub fn has_ended(&self) -> bool {
        self.ended
    }

    /// Runs `x` (`[1, s, d]`, embeddings without positions) through the model, appending to the
    /// cache, and keeps the action-head logits of the last position.
    fn feed(&mut self, x: Tensor<3>, masked: &[bool]) -> Result<()> {
        let p = &self.policy;
        let s = x.dims()[1];
        let n = self.cache.len();
        let total = n + s;
        if total > p.config.max_seq_len {
            return Err(Error::SequenceTooLong {
                len: total,
                max: p.config.max_seq_len,
            });
        }
        let device = p.device();
        let pos = p
            .pos_embed
            .weight
            .val()
            .narrow(0, n, s)
            .unsqueeze_dim::<3>(0);
        self.cache.masked_keys.extend_from_slice(masked);
        let mut mask = vec![false; s * total];
        for i in 0..s {
            let q = n + i;
            for kk in 0..total {
                mask[i * total + kk] = kk > q || (kk != q && self.cache.masked_keys[kk]);
            }
        }
        let mask = Tensor::<4, Bool>::from_data(TensorData::new(mask, [1, 1, s, total]), &device);
        let mut x = x + pos;
        for (block, cache) in p.blocks.iter().zip(self.cache.layers.iter_mut()) {
            x = block.forward(x, mask.clone(), Some(cache));
        }
        let d = p.config.d_model;
        let last = x.narrow(1, s - 1, 1).reshape([1, d]);
        let logits = p.head.forward(p.ln_f.forward(last));
        self.last_logits = Some(to_vec(logits));
        Ok(())
    }

    /// Appends a frame's K visual tokens (HWC RGB bytes of `image_size²`).
    pub fn observe(&mut self, frame_rgb: &[u8]) -> Result<()> {
        let tokens = self.policy.encode_frames(&[frame_rgb])?;
        self.observe_tokens(tokens)
    }

    /// Appends a [`simcore::render::Frame`].
    pub fn observe_frame(&mut self, frame: &simcore::render::Frame) -> Result<()> {
        self.observe(&frame.rgb)
    }

    /// Appends already encoded visual tokens `[n, K, d]` (from [`Policy::encode_frames`]).
    pub fn observe_tokens(&mut self, tokens: Tensor<3>) -> Result<()> {
        if self.ended {
            return Err(Error::EpisodeEnded);
        }
        let [n, k, d] = tokens.dims();
        let x = tokens.reshape([1, n * k, d]);
        self.feed(x, &vec![false; n * k])
    }

    /// Appends a known action token (teacher forcing) and returns its log-prob at
    /// temperature 1 given everything before it.
    pub fn push_action(&mut self, token: u32) -> Result<f32> {
        let logp = log_probs(self.last_logits.as_ref().ok_or(Error::NoObservation)?, 1.0);
        let lp = *logp
            .get(token as usize)
            .ok_or(Error::InvalidActionToken(token))?;
        self.append_action(token)?;
        Ok(lp)
    }

    fn append_action(&mut self, token: u32) -> Result<()> {
        if self.ended {
            return Err(Error::EpisodeEnded);
        }
        if token == STOP {
            // Nothing is ever decoded after STOP, so it is not fed.
            self.ended = true;
            self.last_logits = None;
            return Ok(());
        }
        let p = &self.policy;
        let idx =
            Tensor::<1, Int>::from_data(TensorData::new(vec![i64::from(token)], [1]), &p.device());
        let x = p
            .action_embed
            .weight
            .val()
            .select(0, idx)
            .unsqueeze_dim::<3>(0);
        self.feed(x, &[false])?;
        if token == END_OF_TURN {
            // After END_OF_TURN comes a frame, which no action position predicts.
            self.last_logits = None;
        }
        Ok(())
    }

    /// Decodes one turn after an observation: up to `max_chunk` merged actions, then
    /// END_OF_TURN (forced once the chunk is full); a STOP ends the turn and the episode.
    /// Every token is fed back into the cache, so the next [`Self::observe`] continues it.
    pub fn sample_turn(
        &mut self,
        sampling: Sampling,
        rng: &mut impl Rng,
        max_chunk: usize,
    ) -> Result<Turn> {
        if self.ended {
            return Err(Error::EpisodeEnded);
        }
        let mut turn = Turn {
            tokens: Vec::new(),
            log_probs: Vec::new(),
            sampled: Vec::new(),
        };
        let after_frame = self.last_logits.clone().ok_or(Error::NoObservation)?;
        self.turn_start = Some((self.cache.len(), after_frame));
        loop {
            let logits = self.last_logits.as_ref().ok_or(Error::NoObservation)?;
            let temperature = match sampling {
                Sampling::Greedy => 1.0,
                Sampling::Temperature(t) => t,
            };
            let logp = log_probs(logits, temperature);
            let forced = turn.tokens.len() >= max_chunk;
            let token = if forced {
                END_OF_TURN
            } else {
                match sampling {
                    Sampling::Greedy => argmax(&logp),
                    Sampling::Temperature(_) => sample(&logp, rng),
                }
            };
            turn.tokens.push(token);
            turn.log_probs.push(logp[token as usize]);
            turn.sampled.push(!forced);
            self.append_action(token)?;
            if token == STOP || token == END_OF_TURN {
                return Ok(turn);
            }
        }
    }

    /// Replaces the last decoded turn's tokens by `tokens` (a chunk and END_OF_TURN, or one
    /// ending in STOP): what was executed instead (DAgger's expert), so that the history the
    /// policy acts on next is the executed one.
    pub fn replace_turn(&mut self, tokens: &[u32]) -> Result<()> {
        let (len, after_frame) = self.turn_start.clone().ok_or(Error::NoObservation)?;
        self.cache.truncate(len);
        self.ended = false;
        self.last_logits = Some(after_frame);
        for &tok in tokens {
            self.append_action(tok)?;
        }
        Ok(())
    }

    /// Greedy [`Self::sample_turn`].
    pub fn greedy_turn(&mut self, max_chunk: usize) -> Result<Turn> {
        let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(0);
        self.sample_turn(Sampling::Greedy, &mut rng, max_chunk)
    }
}

/// Acting under either paradigm, one call per environment step.
#[derive(Clone, Debug)]
pub enum EpisodeDecoder {
    /// One growing cached sequence for the whole episode.
    MultiTurn(DecodeState),
    /// Multi-turn with a context that slides over the recent turns once full (evaluation).
    Sliding(SlidingDecoder),
    /// The cached instruction prefix, copied for every step, plus the encoded recent frames.
    SingleTurn {
        /// The state after the instruction.
        prefix: DecodeState,
        /// Visual tokens `[1, K, d]` of the last `history_frames` frames, oldest first.
        history: Vec<Tensor<3>>,
    },
}

impl EpisodeDecoder {
    /// Whether one more turn (a frame's visual tokens and a full chunk with END_OF_TURN) fits
    /// the model's `max_seq_len`. Single-turn and sliding decoders always have room: their
    /// context does not grow.
    pub fn has_room(&self) -> bool {
        match self {
            EpisodeDecoder::MultiTurn(state) => {
                let c = &state.policy.config;
                state.len() + c.visual_tokens + c.max_chunk < c.max_seq_len
            }
            EpisodeDecoder::Sliding(_) | EpisodeDecoder::SingleTurn { .. } => true,
        }
    }

    /// Replaces the last turn's tokens by the executed `tokens` ([`DecodeState::replace_turn`]);
    /// a single-turn decoder keeps no past actions, so nothing changes there.
    pub fn replace_turn(&mut self, tokens: &[u32]) -> Result<()> {
        match self {
            EpisodeDecoder::MultiTurn(state) => state.replace_turn(tokens),
            EpisodeDecoder::Sliding(s) => s.replace_turn(tokens),
            EpisodeDecoder::SingleTurn { .. } => Ok(()),
        }
    }

    /// For a sliding decoder that has slid: the first turn decoded after a slide and how many
    /// slides there were.
    pub fn slides(&self) -> Option<(u32, u32)> {
        match self {
            EpisodeDecoder::Sliding(s) => s.first_slide().map(|first| (first, s.slides())),
            _ => None,
        }
    }

    /// Observes a frame (HWC RGB bytes) and decodes this step's turn with the configured
    /// `max_chunk`.
    pub fn act(
        &mut self,
        frame_rgb: &[u8],
        sampling: Sampling,
        rng: &mut impl Rng,
    ) -> Result<Turn> {
        match self {
            EpisodeDecoder::MultiTurn(state) => {
                let max_chunk = state.policy.config.max_chunk;
                state.observe(frame_rgb)?;
                state.sample_turn(sampling, rng, max_chunk)
            }
            EpisodeDecoder::Sliding(decoder) => decoder.act(frame_rgb, sampling, rng),
            EpisodeDecoder::SingleTurn { prefix, history } => {
                let config = &prefix.policy.config;
                let (max_chunk, keep) = (config.max_chunk, config.history_frames);
                history.push(prefix.policy.encode_frames(&[frame_rgb])?);
                if history.len() > keep {
                    history.remove(0);
                }
                let mut state = prefix.clone();
                state.observe_tokens(Tensor::cat(history.clone(), 0))?;
                state.sample_turn(sampling, rng, max_chunk)
            }
        }
    }
}

/// Log-softmax of `logits / temperature` in f64.
fn log_probs(logits: &[f32], temperature: f32) -> Vec<f32> {
    let t = f64::from(if temperature > 0.0 { temperature } else { 1.0 });
    let z: Vec<f64> = logits.iter().map(|&x| f64::from(x) / t).collect();
    let m = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let lse = m + z.iter().map(|x| (x - m).exp()).sum::<f64>().ln();
    z.iter().map(|x| (x - lse) as f32).collect()
}

fn argmax(xs: &[f32]) -> u32 {
    let mut best = 0;
    for (i, &x) in xs.iter().enumerate() {
        if x > xs[best] {
            best = i;
        }
    }
    best as u32
}

fn sample(logp: &[f32], rng: &mut impl Rng) -> u32 {
    let u: f64 = rng.random();
    let mut acc = 0.0;
    for (i, &lp) in logp.iter().enumerate() {
        acc += f64::from(lp).exp();
        if u < acc {
            return i as u32;
        }
    }
    argmax(logp)
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("float tensor reads back as f32")
}

#[cfg(test)]
mod tests;
