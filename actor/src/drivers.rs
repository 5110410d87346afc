//! Turn policies an actor can run: the expert (imitation data, tests), uniform random (the
//! baseline), the learner's policy snapshot, and DAgger's mix of the snapshot and the expert
//! that labels every state it visits. Each turn sees the current frame and emits a chunk of
//! merged actions as action tokens, with behaviour log-probs.

use glam::Vec3;
use policy::actions::{MAX_MERGE, MergedAction, primitives_to_turns, tokens_to_turn, turn_tokens};
use policy::{EpisodeDecoder, Sampling};
use rand::Rng;
use rand_pcg::Pcg64Mcg;
use simcore::Pose;
use simcore::expert::ExpertConfig;
use simcore::geodesic::PathFinder;
use simcore::motion::{Action, MotionConfig};

/// What a policy decided for one turn.
#[derive(Clone, Debug, PartialEq)]
pub struct TurnDecision {
    /// Action tokens of the executed chunk, then END_OF_TURN unless it ended with STOP.
    pub tokens: Vec<u32>,
    /// Behaviour log-prob per token (0 for policies without a distribution: the expert).
    pub log_probs: Vec<f32>,
    /// The merged actions of the chunk.
    pub chunk: Vec<MergedAction>,
    /// Per token: forced rather than sampled (END_OF_TURN after `max_chunk` actions).
    pub forced: Vec<bool>,
    /// DAgger: the expert's chunk from the turn's pose as tokens, whoever acted (none for
    /// other drivers).
    pub label: Option<Vec<u32>>,
    /// DAgger: the policy's own chunk differed from the label (false for other drivers).
    pub disagreed: bool,
}

impl TurnDecision {
    /// A turn decided elsewhere (a policy server, an outside client), as its action tokens
    /// and their log-probs; fails when the tokens do not parse as a turn.
    pub fn from_tokens(tokens: Vec<u32>, log_probs: Vec<f32>) -> Result<Self, String> {
        let chunk = tokens_to_turn(&tokens).map_err(|e| e.to_string())?;
        Ok(Self {
            forced: vec![false; tokens.len()],
            log_probs,
            tokens,
            chunk,
            label: None,
            disagreed: false,
        })
    }

    fn from_chunk(chunk: Vec<MergedAction>, log_probs: Option<Vec<f32>>) -> Self {
        let tokens = turn_tokens(&chunk);
        let log_probs = log_probs.unwrap_or_else(|| vec![0.0; tokens.len()]);
        Self {
            forced: vec![false; tokens.len()],
            tokens,
            log_probs,
            chunk,
            label: None,
            disagreed: false,
        }
    }
}

/// A policy that acts one turn at a time.
pub trait TurnPolicy {
    /// The next turn, given what was observed at `pose` (RGB bytes, or RGB-D: see
    /// `simcore::render::Frame::observation`).
    fn next_turn(&mut self, observation: &[u8], pose: &Pose) -> Result<TurnDecision, String>;

    /// Whether the policy can take no further turn (a multi-turn model's context is full): the
    /// episode then ends as if its step budget ran out.
    fn exhausted(&self) -> bool {
        false
    }

    /// For a policy whose context slides (an evaluation's): the first turn decoded after a
    /// slide and how many slides there were; `None` when it never slid.
    fn context_slides(&self) -> Option<(u32, u32)> {
        None
    }

    /// Its last turn was overruled and `tokens` executed instead (DAgger's mixture): a policy
    /// that keeps a history makes it the executed one.
    fn overruled(&mut self, _tokens: &[u32]) -> Result<(), String> {
        Ok(())
    }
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
    /// Draws from the moves only (a perturbation that must not end the episode).
    moves_only: bool,
}

impl RandomDriver {
    /// A random policy seeded with `seed`.
    pub fn new(seed: u64, max_chunk: usize) -> Self {
        use rand::SeedableRng;
        Self {
            rng: Pcg64Mcg::seed_from_u64(seed),
            max_chunk: max_chunk.max(1),
            moves_only: false,
        }
    }

    /// A random policy that never stops: the perturbation of recovery demonstrations.
    pub fn moves_only(seed: u64, max_chunk: usize) -> Self {
        Self {
            moves_only: true,
            ..Self::new(seed, max_chunk)
        }
    }
}

impl TurnPolicy for RandomDriver {
    fn next_turn(&mut self, _frame: &[u8], _pose: &Pose) -> Result<TurnDecision, String> {
        let n = self.rng.random_range(1..=self.max_chunk);
        let mut chunk = Vec::with_capacity(n);
        // STOP is the last of `ALL`.
        let choices = MergedAction::ALL.len() - usize::from(self.moves_only);
        for _ in 0..n {
            let a = MergedAction::ALL[self.rng.random_range(0..choices)];
            chunk.push(a);
            if a == MergedAction::Stop {
                break;
            }
        }
        let p = -(choices as f32).ln();
        let tokens = turn_tokens(&chunk);
        Ok(TurnDecision {
            log_probs: vec![p; tokens.len()],
            forced: vec![false; tokens.len()],
            tokens,
            chunk,
            label: None,
            disagreed: false,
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
    fn exhausted(&self) -> bool {
        !self.decoder.has_room()
    }

    fn context_slides(&self) -> Option<(u32, u32)> {
        self.decoder.slides()
    }

    fn overruled(&mut self, tokens: &[u32]) -> Result<(), String> {
        self.decoder.replace_turn(tokens).map_err(|e| e.to_string())
    }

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
            label: None,
            disagreed: false,
        })
    }
}

/// The expert's answer at any state: its shortest-path follower run from a pose, cut into the
/// turn imitation learning would give it.
#[derive(Clone, Copy)]
pub struct ExpertTeacher<'w> {
    /// The world's geodesics.
    pub paths: &'w PathFinder,
    /// The goal followed (the episode's first).
    pub goal: Vec3,
    /// Step length and turn angle.
    pub motion: &'w MotionConfig,
    /// The follower's settings (goal radius).
    pub expert: &'w ExpertConfig,
    /// Merged actions per turn.
    pub max_chunk: usize,
    /// Label STOP within this geodesic distance of the goal (`dagger.stop_radius`; none: the
    /// expert's own goal radius).
    pub stop_radius: Option<f32>,
}

impl ExpertTeacher<'_> {
    /// The expert's chunk from `pose`: the first turn of its rollout from there, chunked exactly
    /// as demonstrations are (`primitives_to_turns`); STOP where it cannot move on (at the goal
    /// or with the goal unreachable).
    pub fn chunk(&self, pose: Pose) -> Vec<MergedAction> {
        if let Some(r) = self.stop_radius
            && self.paths.geodesic_distance(pose.position, self.goal) <= r
        {
            return vec![MergedAction::Stop];
        }
        let max_chunk = self.max_chunk.max(1);
        // Enough primitives to fix the first turn: each merged action takes at most MAX_MERGE,
        // and one more shows where the last run of equal primitives ends.
        let cfg = ExpertConfig {
            max_steps: MAX_MERGE * max_chunk + 1,
            ..self.expert.clone()
        };
        let t = simcore::expert::rollout(self.paths, pose, self.goal, self.motion, &cfg);
        primitives_to_turns(&t.actions, max_chunk)
            .into_iter()
            .next()
            .unwrap_or_else(|| vec![MergedAction::Stop])
    }
}

/// DAgger's mixed policy π = β·expert + (1 − β)·policy, mixed per turn: the policy (the
/// learner's snapshot in a run) decodes every turn, and with probability β the expert's chunk
/// acts instead, which the policy is then told ([`TurnPolicy::overruled`]): its history is
/// what was executed, as VLN-CE's DAgger feeds its policy the executed previous action. The
/// decision's tokens are the executed chunk's and its label the expert's chunk from the turn's
/// pose: DAgger trains on the label in the context of what was executed. An overruled STOP
/// does not end the episode; the policy decodes on.
pub struct DaggerDriver<'w, P> {
    policy: P,
    teacher: ExpertTeacher<'w>,
    beta: f32,
    rng: Pcg64Mcg,
}

impl<'w, P: TurnPolicy> DaggerDriver<'w, P> {
    /// Mixes `policy` with `teacher` at `beta`; `seed` draws which turns the expert takes.
    pub fn new(policy: P, teacher: ExpertTeacher<'w>, beta: f32, seed: u64) -> Self {
        use rand::SeedableRng;
        Self {
            policy,
            teacher,
            beta,
            // Its own stream, apart from the policy's sampling RNG (seeded with `seed` too).
            rng: Pcg64Mcg::seed_from_u64(seed ^ 0x6461_6767_6572_5f62), // "dagger_b"
        }
    }
}

impl<P: TurnPolicy> TurnPolicy for DaggerDriver<'_, P> {
    fn exhausted(&self) -> bool {
        self.policy.exhausted()
    }

    fn next_turn(&mut self, frame: &[u8], pose: &Pose) -> Result<TurnDecision, String> {
        let label = self.teacher.chunk(*pose);
        let label_tokens = turn_tokens(&label);
        let expert = || {
            let mut d = TurnDecision::from_chunk(label.clone(), None);
            d.label = Some(label_tokens.clone());
            d
        };
        let own = self.policy.next_turn(frame, pose)?;
        let disagreed = own.chunk != label;
        let mut decision = if self.rng.random::<f32>() < self.beta {
            if disagreed {
                self.policy.overruled(&label_tokens)?;
            }
            expert()
        } else {
            TurnDecision {
                label: Some(label_tokens.clone()),
                ..own
            }
        };
        decision.disagreed = disagreed;
        Ok(decision)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use simcore::fixtures::two_rooms;
    use simcore::motion::step;
    use simcore::navmesh::{NavMesh, NavMeshSettings};

    fn paths() -> PathFinder {
        PathFinder::new(
            NavMesh::build(&two_rooms(), &NavMeshSettings::default()).unwrap(),
            4,
        )
    }

    const GOAL: Vec3 = Vec3::new(7.0, 0.0, 0.7);

    fn teacher<'w>(
        paths: &'w PathFinder,
        motion: &'w MotionConfig,
        expert: &'w ExpertConfig,
    ) -> ExpertTeacher<'w> {
        ExpertTeacher {
            paths,
            goal: GOAL,
            motion,
            expert,
            max_chunk: 3,
            stop_radius: None,
        }
    }

    /// Executes `chunk` from `pose`; the pose after it.
    fn execute(
        paths: &PathFinder,
        mut pose: Pose,
        chunk: &[MergedAction],
        m: &MotionConfig,
    ) -> Pose {
        for a in policy::actions::turn_to_primitives(chunk) {
            if a != Action::Stop {
                pose = step(paths.navmesh(), pose, a, m).pose;
            }
        }
        pose
    }

    #[test]
    fn on_the_expert_path_the_label_is_the_demonstration_turn() {
        let (pf, m, e) = (paths(), MotionConfig::default(), ExpertConfig::default());
        let t = teacher(&pf, &m, &e);
        let start = Pose::new(Vec3::new(1.0, 0.0, 0.5), 0.0);
        let demo = simcore::expert::rollout(&pf, start, GOAL, &m, &e);
        let turns = primitives_to_turns(&demo.actions, 3);
        // Every turn of the demonstration, asked from the pose where it began.
        let mut pose = start;
        for turn in &turns {
            assert_eq!(&t.chunk(pose), turn, "at {pose:?}");
            pose = execute(&pf, pose, turn, &m);
        }
        assert_eq!(turns.last().unwrap().last(), Some(&MergedAction::Stop));
    }

    #[test]
    fn a_state_off_the_expert_path_gets_the_corrective_chunk() {
        let (pf, m, e) = (paths(), MotionConfig::default(), ExpertConfig::default());
        let t = teacher(&pf, &m, &e);
        // The expert from (1, 0.5) heads east through the door; this agent stands in the far
        // corner of the first room facing west, away from both.
        let lost = Pose::new(Vec3::new(0.6, 0.0, 3.4), std::f32::consts::FRAC_PI_2);
        let first = t.chunk(lost);
        assert!(
            first
                .iter()
                .all(|a| matches!(a.primitive(), Action::TurnLeft | Action::TurnRight)),
            "facing away, the label turns first: {first:?}"
        );
        // Following the labels from there reaches the goal and stops inside its radius.
        let mut pose = lost;
        for _ in 0..60 {
            let chunk = t.chunk(pose);
            pose = execute(&pf, pose, &chunk, &m);
            if chunk.last() == Some(&MergedAction::Stop) {
                break;
            }
        }
        assert!(pf.geodesic_distance(pose.position, GOAL) <= e.goal_radius + 1e-3);
        // At the goal the label is STOP.
        assert_eq!(t.chunk(pose), vec![MergedAction::Stop]);
        // 2 m short of the goal the expert moves on; with a 3 m STOP radius it stops there.
        let near = Pose::new(Vec3::new(5.0, 0.0, 0.7), std::f32::consts::FRAC_PI_2);
        assert!(pf.geodesic_distance(near.position, GOAL) < 2.5);
        assert_ne!(t.chunk(near), vec![MergedAction::Stop]);
        let wide = ExpertTeacher {
            stop_radius: Some(3.0),
            ..t
        };
        assert_eq!(wide.chunk(near), vec![MergedAction::Stop]);
        assert_ne!(
            wide.chunk(lost),
            vec![MergedAction::Stop],
            "far away it still guides"
        );
    }

    #[test]
    fn a_noisy_expert_episode_gets_back_on_course_and_stops_at_the_goal() {
        let (pf, m, e) = (paths(), MotionConfig::default(), ExpertConfig::default());
        let t = teacher(&pf, &m, &e);
        let mut perturbed = 0;
        for seed in 0..20u64 {
            // As the actor drives `PolicyKind::NoisyExpert`: a third of the turns random moves.
            let mut d = DaggerDriver::new(RandomDriver::moves_only(seed, 3), t, 0.67, seed);
            let mut pose = Pose::new(Vec3::new(1.0, 0.0, 0.5), 0.0);
            let mut stopped = false;
            for _ in 0..200 {
                let got = d.next_turn(&[], &pose).unwrap();
                let label = t.chunk(pose);
                assert_eq!(
                    got.label,
                    Some(turn_tokens(&label)),
                    "labelled where it stands"
                );
                if got.chunk != label {
                    perturbed += 1;
                    assert!(!got.chunk.contains(&MergedAction::Stop), "{:?}", got.chunk);
                }
                pose = execute(&pf, pose, &got.chunk, &m);
                if got.chunk.last() == Some(&MergedAction::Stop) {
                    stopped = true;
                    break;
                }
            }
            assert!(stopped, "seed {seed} never stopped");
            assert!(pf.geodesic_distance(pose.position, GOAL) <= e.goal_radius + 1e-3);
        }
        assert!(
            perturbed >= 20,
            "only {perturbed} perturbed turns in 20 episodes"
        );
    }

    #[test]
    fn dagger_records_the_label_and_mixes_who_acts_by_beta() {
        let (pf, m, e) = (paths(), MotionConfig::default(), ExpertConfig::default());
        let t = teacher(&pf, &m, &e);
        let pose = Pose::new(Vec3::new(1.0, 0.0, 0.5), 0.0);
        let label = t.chunk(pose);
        for beta in [0.0f32, 1.0] {
            let mut d = DaggerDriver::new(RandomDriver::new(3, 3), t, beta, 11);
            let mut own = RandomDriver::new(3, 3);
            for _ in 0..50 {
                let got = d.next_turn(&[], &pose).unwrap();
                let mine = own.next_turn(&[], &pose).unwrap();
                assert_eq!(
                    got.label,
                    Some(turn_tokens(&label)),
                    "the label, whoever acts"
                );
                assert_eq!(got.disagreed, mine.chunk != label);
                let acting = if beta == 0.0 { &mine.chunk } else { &label };
                assert_eq!(&got.chunk, acting, "β {beta}");
                assert_eq!(
                    got.tokens,
                    turn_tokens(acting),
                    "the tokens are what was executed"
                );
                if mine.chunk.last() == Some(&MergedAction::Stop) {
                    // Executed (β 0) it ends the episode; overruled (β 1) the policy's decoding.
                    break;
                }
            }
        }
        // An overruled turn is replaced in the policy's history by the executed one (an
        // overruled STOP too: the policy decodes on); an agreeing one is left as it was.
        struct Stopper(Vec<Vec<u32>>);
        impl TurnPolicy for Stopper {
            fn next_turn(&mut self, _: &[u8], _: &Pose) -> Result<TurnDecision, String> {
                Ok(TurnDecision::from_chunk(vec![MergedAction::Stop], None))
            }
            fn overruled(&mut self, tokens: &[u32]) -> Result<(), String> {
                self.0.push(tokens.to_vec());
                Ok(())
            }
        }
        let mut d = DaggerDriver::new(Stopper(Vec::new()), t, 1.0, 1);
        for _ in 0..3 {
            let got = d.next_turn(&[], &pose).unwrap();
            assert_eq!(got.chunk, label);
        }
        assert_eq!(d.policy.0, vec![turn_tokens(&label); 3]);
        // β 0.5: about half the turns (where the two differ) are the expert's; a STOP of
        // the policy, executed or overruled, ends its episode and the next one starts.
        let (mut expert, mut differ) = (0, 0);
        for episode in 0..400u64 {
            let mut d = DaggerDriver::new(RandomDriver::new(episode, 3), t, 0.5, episode);
            let mut own = RandomDriver::new(episode, 3);
            loop {
                let (got, mine) = (
                    d.next_turn(&[], &pose).unwrap(),
                    own.next_turn(&[], &pose).unwrap(),
                );
                if mine.chunk != label {
                    differ += 1;
                    expert += usize::from(got.chunk == label);
                }
                if mine.chunk.last() == Some(&MergedAction::Stop) {
                    break;
                }
            }
        }
        let share = expert as f64 / differ as f64;
        assert!((0.4..0.6).contains(&share), "{expert} of {differ}");
    }
}
