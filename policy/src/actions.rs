//! The action vocabulary: merged (compact) actions, END_OF_TURN, and the mapping between
//! VLN-CE primitive actions and multi-turn chunks.
//!
//! Following the ActiveVLN paper ("Compact Action Prediction"), runs of the same primitive are
//! merged into one action of up to three primitives (FORWARD 25/50/75 cm, TURN 15/30/45°, as
//! in NaVILA's label set), and one turn emits a chunk of up to `max_chunk` merged actions.
//!
//! Token ids are fixed (they index the policy's action head and embedding):
//!
//! | id | token        | primitives       |
//! |----|--------------|------------------|
//! | 0  | FORWARD_25   | 1 × MoveForward  |
//! | 1  | FORWARD_50   | 2 × MoveForward  |
//! | 2  | FORWARD_75   | 3 × MoveForward  |
//! | 3  | LEFT_15      | 1 × TurnLeft     |
//! | 4  | LEFT_30      | 2 × TurnLeft     |
//! | 5  | LEFT_45      | 3 × TurnLeft     |
//! | 6  | RIGHT_15     | 1 × TurnRight    |
//! | 7  | RIGHT_30     | 2 × TurnRight    |
//! | 8  | RIGHT_45     | 3 × TurnRight    |
//! | 9  | STOP         | Stop             |
//! | 10 | END_OF_TURN  | none             |
//!
//! A turn's tokens are its chunk followed by END_OF_TURN, except that a chunk ending in STOP
//! ends the episode and carries no END_OF_TURN. New special tokens go after id 10 and raise
//! [`ACTION_VOCAB_SIZE`].

use simcore::motion::Action;

use crate::error::{Error, Result};

/// Token id of FORWARD_25 (one forward primitive).
pub const FORWARD_25: u32 = 0;
/// Token id of FORWARD_50.
pub const FORWARD_50: u32 = 1;
/// Token id of FORWARD_75.
pub const FORWARD_75: u32 = 2;
/// Token id of LEFT_15 (one left-turn primitive).
pub const LEFT_15: u32 = 3;
/// Token id of LEFT_30.
pub const LEFT_30: u32 = 4;
/// Token id of LEFT_45.
pub const LEFT_45: u32 = 5;
/// Token id of RIGHT_15 (one right-turn primitive).
pub const RIGHT_15: u32 = 6;
/// Token id of RIGHT_30.
pub const RIGHT_30: u32 = 7;
/// Token id of RIGHT_45.
pub const RIGHT_45: u32 = 8;
/// Token id of STOP.
pub const STOP: u32 = 9;
/// Token id of END_OF_TURN, which closes a chunk that does not end in STOP.
pub const END_OF_TURN: u32 = 10;
/// Size of the action vocabulary (merged actions plus special tokens).
pub const ACTION_VOCAB_SIZE: usize = 11;
/// Most primitives one merged action stands for.
pub const MAX_MERGE: usize = 3;
/// Default number of merged actions per turn (the paper's "up to three").
pub const DEFAULT_MAX_CHUNK: usize = 3;

/// A merged action: `repeats()` copies of one primitive, or STOP.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum MergedAction {
    /// Forward one step (25 cm by default).
    Forward25 = 0,
    /// Forward two steps.
    Forward50 = 1,
    /// Forward three steps.
    Forward75 = 2,
    /// Turn left once (15° by default).
    Left15 = 3,
    /// Turn left twice.
    Left30 = 4,
    /// Turn left three times.
    Left45 = 5,
    /// Turn right once.
    Right15 = 6,
    /// Turn right twice.
    Right30 = 7,
    /// Turn right three times.
    Right45 = 8,
    /// End the episode.
    Stop = 9,
}

impl MergedAction {
    /// All merged actions in token-id order.
    pub const ALL: [MergedAction; 10] = [
        MergedAction::Forward25,
        MergedAction::Forward50,
        MergedAction::Forward75,
        MergedAction::Left15,
        MergedAction::Left30,
        MergedAction::Left45,
        MergedAction::Right15,
        MergedAction::Right30,
        MergedAction::Right45,
        MergedAction::Stop,
    ];

    /// The token id (see the module table).
    pub fn token(self) -> u32 {
        self as u32
    }

    /// The merged action with token id `token`; `None` for END_OF_TURN and unknown ids.
    pub fn from_token(token: u32) -> Option<Self> {
        Self::ALL.get(token as usize).copied()
    }

    /// The primitive this action repeats.
    pub fn primitive(self) -> Action {
        match self {
            MergedAction::Forward25 | MergedAction::Forward50 | MergedAction::Forward75 => {
                Action::MoveForward
            }
            MergedAction::Left15 | MergedAction::Left30 | MergedAction::Left45 => Action::TurnLeft,
            MergedAction::Right15 | MergedAction::Right30 | MergedAction::Right45 => {
                Action::TurnRight
            }
            MergedAction::Stop => Action::Stop,
        }
    }

    /// How many primitives this action stands for (1..=3; 1 for STOP).
    pub fn repeats(self) -> usize {
        match self {
            MergedAction::Stop => 1,
            a => (a as usize % MAX_MERGE) + 1,
        }
    }

    /// The merged action for `n` (1..=3) copies of `primitive`; STOP only for `n == 1`.
    pub fn from_primitive(primitive: Action, n: usize) -> Option<Self> {
        if !(1..=MAX_MERGE).contains(&n) {
            return None;
        }
        let base = match primitive {
            Action::Stop => return (n == 1).then_some(MergedAction::Stop),
            Action::MoveForward => 0,
            Action::TurnLeft => 3,
            Action::TurnRight => 6,
        };
        Self::from_token((base + n - 1) as u32)
    }

    /// The primitives this action expands to.
    pub fn primitives(self) -> impl Iterator<Item = Action> {
        std::iter::repeat_n(self.primitive(), self.repeats())
    }

    /// A short label for logs, e.g. `forward 50 cm`, `turn left 30 degree`, `stop`.
    pub fn label(self, geometry: &ActionGeometry) -> String {
        let n = self.repeats() as f32;
        match self.primitive() {
            Action::Stop => "stop".to_owned(),
            Action::MoveForward => format!("forward {} cm", (n * geometry.step_m * 100.0).round()),
            Action::TurnLeft => format!("turn left {} degree", (n * geometry.turn_deg).round()),
            Action::TurnRight => format!("turn right {} degree", (n * geometry.turn_deg).round()),
        }
    }
}

/// Size of one primitive; merged action k moves `k * step_m` or turns `k * turn_deg`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActionGeometry {
    /// Forward step in metres (VLN-CE: 0.25).
    pub step_m: f32,
    /// Turn angle in degrees (VLN-CE R2R: 15).
    pub turn_deg: f32,
}

impl Default for ActionGeometry {
    fn default() -> Self {
        Self {
            step_m: 0.25,
            turn_deg: 15.0,
        }
    }
}

/// Merges runs of the same primitive into merged actions of at most three primitives, greedily
/// from the start of each run (`F F F F L` gives FORWARD_75, FORWARD_25, LEFT_15), and splits
/// them into turns of at most `max_chunk` merged actions (`max_chunk` 0 is treated as 1).
///
/// Everything after the first Stop is ignored: STOP ends the episode, so it is always the last
/// action of the last turn.
pub fn primitives_to_turns(primitives: &[Action], max_chunk: usize) -> Vec<Vec<MergedAction>> {
    let max_chunk = max_chunk.max(1);
    let mut merged = Vec::new();
    let mut i = 0;
    while i < primitives.len() {
        let p = primitives[i];
        if p == Action::Stop {
            merged.push(MergedAction::Stop);
            break;
        }
        let mut n = 1;
        while n < MAX_MERGE && i + n < primitives.len() && primitives[i + n] == p {
            n += 1;
        }
        merged.push(MergedAction::from_primitive(p, n).expect("1..=3 copies of a move"));
        i += n;
    }
    merged.chunks(max_chunk).map(<[_]>::to_vec).collect()
}

/// Expands a chunk of merged actions back into primitives.
pub fn turn_to_primitives(turn: &[MergedAction]) -> Vec<Action> {
    turn.iter().flat_map(|a| a.primitives()).collect()
}

/// A turn's token ids: the chunk, then END_OF_TURN unless the chunk ends in STOP.
pub fn turn_tokens(turn: &[MergedAction]) -> Vec<u32> {
    let mut tokens: Vec<u32> = turn.iter().map(|a| a.token()).collect();
    if turn.last() != Some(&MergedAction::Stop) {
        tokens.push(END_OF_TURN);
    }
    tokens
}

/// Parses a turn's token ids back into its chunk, dropping a trailing END_OF_TURN.
///
/// Fails on unknown ids and on END_OF_TURN anywhere but last.
pub fn tokens_to_turn(tokens: &[u32]) -> Result<Vec<MergedAction>> {
    let body = match tokens.split_last() {
        Some((&END_OF_TURN, body)) => body,
        _ => tokens,
    };
    body.iter()
        .map(|&t| MergedAction::from_token(t).ok_or(Error::InvalidActionToken(t)))
        .collect()
}

/// Whether `token` is a valid action-vocabulary id.
pub fn is_action_token(token: u32) -> bool {
    (token as usize) < ACTION_VOCAB_SIZE
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use simcore::motion::Action::{MoveForward as F, Stop as S, TurnLeft as L, TurnRight as R};

    #[test]
    fn token_ids_are_fixed() {
        assert_eq!(MergedAction::Forward25.token(), FORWARD_25);
        assert_eq!(MergedAction::Forward75.token(), FORWARD_75);
        assert_eq!(MergedAction::Left15.token(), LEFT_15);
        assert_eq!(MergedAction::Left45.token(), LEFT_45);
        assert_eq!(MergedAction::Right15.token(), RIGHT_15);
        assert_eq!(MergedAction::Right45.token(), RIGHT_45);
        assert_eq!(MergedAction::Stop.token(), STOP);
        assert_eq!(MergedAction::from_token(END_OF_TURN), None);
        for a in MergedAction::ALL {
            assert_eq!(MergedAction::from_token(a.token()), Some(a));
            assert_eq!(
                MergedAction::from_primitive(a.primitive(), a.repeats()),
                Some(a)
            );
        }
        assert_eq!(MergedAction::from_primitive(S, 2), None);
        assert_eq!(MergedAction::from_primitive(F, 4), None);
    }

    #[test]
    fn merges_runs_and_chunks() {
        use MergedAction::*;
        let turns = primitives_to_turns(&[F, F, F, F, L], 3);
        assert_eq!(turns, vec![vec![Forward75, Forward25, Left15]]);
        let turns = primitives_to_turns(&[F, F, R, R, R, R, R, L, S, F], 3);
        assert_eq!(
            turns,
            vec![vec![Forward50, Right45, Right30], vec![Left15, Stop]]
        );
        assert_eq!(turn_tokens(&turns[0]), vec![1, 8, 7, END_OF_TURN]);
        assert_eq!(turn_tokens(&turns[1]), vec![3, STOP]);
        assert_eq!(tokens_to_turn(&[1, 8, 7, END_OF_TURN]).unwrap(), turns[0]);
        assert!(tokens_to_turn(&[END_OF_TURN, 1]).is_err());
        assert!(primitives_to_turns(&[], 3).is_empty());
    }

    #[test]
    fn labels_follow_geometry() {
        let g = ActionGeometry::default();
        assert_eq!(MergedAction::Forward50.label(&g), "forward 50 cm");
        assert_eq!(MergedAction::Left45.label(&g), "turn left 45 degree");
        let rxr = ActionGeometry {
            step_m: 0.25,
            turn_deg: 30.0,
        };
        assert_eq!(MergedAction::Right30.label(&rxr), "turn right 60 degree");
    }

    fn primitive_sequence() -> impl Strategy<Value = Vec<Action>> {
        prop::collection::vec(prop::sample::select(vec![F, L, R]), 0..60).prop_map(|mut v| {
            v.push(S);
            v
        })
    }

    proptest! {
        #[test]
        fn round_trip_is_identity(seq in primitive_sequence(), max_chunk in 1usize..5) {
            let turns = primitives_to_turns(&seq, max_chunk);
            for (i, t) in turns.iter().enumerate() {
                prop_assert!(!t.is_empty() && t.len() <= max_chunk);
                // STOP only ever closes the last turn.
                let stops = t.iter().filter(|a| **a == MergedAction::Stop).count();
                prop_assert_eq!(stops, usize::from(i + 1 == turns.len()));
                let tokens = turn_tokens(t);
                prop_assert_eq!(&tokens_to_turn(&tokens).unwrap(), t);
            }
            let back: Vec<Action> = turns.iter().flat_map(|t| turn_to_primitives(t)).collect();
            prop_assert_eq!(back, seq);
        }
    }
}
