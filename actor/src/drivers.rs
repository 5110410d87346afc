//! Turn policies an actor can run: the expert (imitation data, tests), uniform random (the
//! baseline), and the learner's policy snapshot. Each turn sees the current frame and emits a
//! chunk of merged actions as action tokens, with behaviour log-probs.

use policy::actions::{MergedAction, primitives_to_turns, tokens_to_turn, turn_tokens};
use policy::{EpisodeDecoder, Sampling};
use rand::Rng;
use rand_pcg::Pcg64Mcg;
use simcore::Pose;
use simcore::motion::Action;

/// What a policy decided for one turn.
#[derive(Clone, Debug, PartialEq)]
pub struct TurnDecision {
    /// Action tokens: the chunk, then END_OF_TURN unless it ended with STOP.
    pub tokens: Vec<u32>,
    /// Behaviour log-prob per token (0 for policies without a distribution: the expert).
    pub log_probs: Vec<f32>,
    /// The merged actions of the chunk.
    pub chunk: Vec<MergedAction>,
    /// Per token: forced rather than sampled (END_OF_TURN after `max_chunk` actions).
    pub forced: Vec<bool>,
}

impl TurnDecision {
    fn from_chunk(chunk: Vec<MergedAction>, log_probs: Option<Vec<f32>>) -> Self {
        let tokens = turn_tokens(&chunk);
        let log_probs = log_probs.unwrap_or_else(|| vec![0.0; tokens.len()]);
        Self {
            forced: vec![false; tokens.len()],
            tokens,
            log_probs,
            chunk,
        }
    }
}

/// A policy that acts one turn at a time.
pub trait TurnPolicy {
    /// The next turn, given the frame observed at `pose`.
    fn next_turn(&mut self, frame_rgb: &[u8], pose: &Pose) -> Result<TurnDecision, String>;
}

/// Replays the expert's trajectory (computed once at the start), chunked into turns exactly as
/// imitation learning chunks it.
pub struct ExpertDriver {
    turns: std::vec::IntoIter<Vec<MergedAction>>,
}

impl ExpertDriver {
    /// Chunks the expert's primitive actions into turns of at most `max_chunk` merged actions.
    pub fn new(primitives: &[Action], max_chunk: usize) -> Self {
        Self {
            turns: primitives_to_turns(primitives, max_chunk).into_iter(),
        }
    }
}

impl TurnPolicy for ExpertDriver {
    fn next_turn(&mut self, _frame: &[u8], _pose: &Pose) -> Result<TurnDecision, String> {
        // An expert that ran out of turns (step limit) stops.
        let chunk = self
            .turns
            .next()
            .unwrap_or_else(|| vec![MergedAction::Stop]);
        Ok(TurnDecision::from_chunk(chunk, None))
    }
}

/// Uniformly random turns: 1..=max_chunk merged actions drawn uniformly from all ten (STOP ends
/// the chunk), each with log-prob ln(1/10).
pub struct RandomDriver {
    rng: Pcg64Mcg,
    max_chunk: usize,
}

impl RandomDriver {
    /// A random policy seeded with `seed`.
    pub fn new(seed: u64, max_chunk: usize) -> Self {
        use rand::SeedableRng;
        Self {
            rng: Pcg64Mcg::seed_from_u64(seed),
            max_chunk: max_chunk.max(1),
        }
    }
}

impl TurnPolicy for RandomDriver {
    fn next_turn(&mut self, _frame: &[u8], _pose: &Pose) -> Result<TurnDecision, String> {
        let n = self.rng.random_range(1..=self.max_chunk);
        let mut chunk = Vec::with_capacity(n);
        for _ in 0..n {
            let a = MergedAction::ALL[self.rng.random_range(0..MergedAction::ALL.len())];
            chunk.push(a);
            if a == MergedAction::Stop {
                break;
            }
        }
        let p = -(MergedAction::ALL.len() as f32).ln();
        let tokens = turn_tokens(&chunk);
        Ok(TurnDecision {
            log_probs: vec![p; tokens.len()],
            forced: vec![false; tokens.len()],
            tokens,
            chunk,
        })
    }
}

/// The learner's policy, decoding with its KV cache across turns.
pub struct PolicyDriver {
    decoder: EpisodeDecoder,
    sampling: Sampling,
    rng: Pcg64Mcg,
}

impl PolicyDriver {
    /// Drives `decoder` (already started on the episode's instruction).
    pub fn new(decoder: EpisodeDecoder, sampling: Sampling, seed: u64) -> Self {
        use rand::SeedableRng;
        Self {
            decoder,
            sampling,
            rng: Pcg64Mcg::seed_from_u64(seed),
        }
    }
}

impl TurnPolicy for PolicyDriver {
    fn next_turn(&mut self, frame: &[u8], _pose: &Pose) -> Result<TurnDecision, String> {
        let turn = self
            .decoder
            .act(frame, self.sampling, &mut self.rng)
            .map_err(|e| e.to_string())?;
        let chunk = tokens_to_turn(&turn.tokens).map_err(|e| e.to_string())?;
        Ok(TurnDecision {
            forced: turn.sampled.iter().map(|s| !s).collect(),
            tokens: turn.tokens,
            log_probs: turn.log_probs,
            chunk,
        })
    }
}
