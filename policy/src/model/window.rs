//! A multi-turn decoder whose context slides, for evaluation: VLN-CE runs every evaluated
//! episode to STOP or its step limit (500), and a 512-position context holds some 50 turns, so
//! a full context must not be what ends an episode. When the next turn would not fit, the cache
//! is rebuilt from the instruction and the most recent turns (at most half the positions left
//! after the instruction, so a rebuild is rare), at fresh positions right after the
//! instruction: the policy then sees the recent part of its history, as it would early in an
//! episode.
//!
//! Training never slides: the learner scores a rollout as one sequence from the instruction,
//! so rollouts end when their context is full ([`super::EpisodeDecoder::has_room`]).

use std::collections::VecDeque;

use burn::tensor::{Int, Tensor, TensorData};
use rand::Rng;

use super::{DecodeState, Sampling, Turn};
use crate::error::Result;

/// One turn as it sits in the cache: the frame's visual tokens `[1, K, d]` and the action
/// tokens decoded after it (the chunk, then END_OF_TURN).
#[derive(Clone, Debug)]
struct CachedTurn {
    visual: Tensor<3>,
    actions: Vec<u32>,
}

impl CachedTurn {
    fn positions(&self) -> usize {
        self.visual.dims()[1] + self.actions.len()
    }
}

/// A multi-turn episode whose context drops its oldest turns instead of filling up.
#[derive(Clone, Debug)]
pub struct SlidingDecoder {
    state: DecodeState,
    instruction: Vec<u32>,
    turns: VecDeque<CachedTurn>,
    slides: u32,
    decoded: u32,
    first_slide: Option<u32>,
}

impl SlidingDecoder {
    /// Continues `state` (just after `instruction`, nothing observed yet).
    pub(super) fn new(state: DecodeState, instruction: &[u32]) -> Self {
        Self {
            state,
            instruction: instruction.to_vec(),
            turns: VecDeque::new(),
            slides: 0,
            decoded: 0,
            first_slide: None,
        }
    }

    /// How many times the context has been rebuilt from its recent turns.
    pub fn slides(&self) -> u32 {
        self.slides
    }

    /// The index of the first turn decoded after a slide: where a decoder without the window
    /// would have ended the episode with a full context.
    pub fn first_slide(&self) -> Option<u32> {
        self.first_slide
    }

    /// Turns in the cache now (the newest ones).
    pub fn cached_turns(&self) -> usize {
        self.turns.len()
    }

    /// Positions in the cache now.
    pub fn len(&self) -> usize {
        self.state.len()
    }

    /// Whether nothing is cached (never true: the instruction is).
    pub fn is_empty(&self) -> bool {
        self.state.is_empty()
    }

    /// Observes a frame and decodes this step's turn, first sliding the context when a whole
    /// turn (the frame's tokens and a full chunk with END_OF_TURN) would not fit.
    pub fn act(&mut self, frame: &[u8], sampling: Sampling, rng: &mut impl Rng) -> Result<Turn> {
        let c = &self.state.policy.config;
        let (k, max_chunk, max_len) = (c.visual_tokens, c.max_chunk, c.max_seq_len);
        if self.state.len() + k + max_chunk + 1 > max_len {
            self.first_slide.get_or_insert(self.decoded);
            self.slide()?;
        }
        let visual = self.state.policy.encode_frames(&[frame])?;
        self.state.observe_tokens(visual.clone())?;
        let turn = self.state.sample_turn(sampling, rng, max_chunk)?;
        self.turns.push_back(CachedTurn {
            visual,
            actions: turn.tokens.clone(),
        });
        self.decoded += 1;
        Ok(turn)
    }

    /// Replaces the last turn's tokens by the executed ones ([`DecodeState::replace_turn`]).
    pub fn replace_turn(&mut self, tokens: &[u32]) -> Result<()> {
        self.state.replace_turn(tokens)?;
        if let Some(last) = self.turns.back_mut() {
            last.actions = tokens.to_vec();
        }
        Ok(())
    }

    /// Rebuilds the cache from the instruction and the newest turns that fit in half the
    /// positions after it, fed in one pass.
    fn slide(&mut self) -> Result<()> {
        let policy = self.state.policy.clone();
        let mut state = policy.begin(&self.instruction)?;
        let budget = policy.config.max_seq_len.saturating_sub(state.len()) / 2;
        let mut used = 0;
        let keep = (self.turns.iter().rev())
            .take_while(|t| {
                used += t.positions();
                used <= budget
            })
            .count();
        self.turns.drain(..self.turns.len() - keep);
        let mut parts = Vec::with_capacity(2 * keep);
        for t in &self.turns {
            parts.push(t.visual.clone());
            let n = t.actions.len();
            let ids = t.actions.iter().map(|&a| i64::from(a)).collect();
            let idx = Tensor::<1, Int>::from_data(TensorData::new(ids, [n]), &policy.device());
            let embedded = policy.action_embed.weight.val().select(0, idx);
            parts.push(embedded.unsqueeze_dim::<3>(0));
        }
        if !parts.is_empty() {
            let x = Tensor::cat(parts, 1);
            let n = x.dims()[1];
            state.feed(x, &vec![false; n])?;
            // The last kept token is an END_OF_TURN: a frame comes next, no action is predicted.
            state.last_logits = None;
        }
        self.state = state;
        self.slides += 1;
        Ok(())
    }
}
