//! Running one episode: render, ask the policy for a turn, execute its primitives, report the
//! turn; stop on STOP, or once the step budget is spent (an evaluation's budget is the step
//! limit, VLN-CE's 500; a training rollout's is dynamic early stopping's min(α·|τ*|, cap)).
//! Metrics are scored exactly as `simcore eval-predictions` scores them.

use policy::actions::turn_to_primitives;
use simcore::Pose;
use simcore::dataset::{Episode, GtEpisode, PredictionStep};
use simcore::metrics::{EpisodeMetrics, MetricsConfig};
use simcore::motion::{Action, MotionConfig, step};
use simcore::render::{CameraConfig, Frame, RenderTarget};
use simcore::world::World;

use crate::drivers::{TurnDecision, TurnPolicy};

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EndReason {
    /// The policy called STOP.
    Stopped,
    /// The step budget ran out first (early stop: a failure).
    EarlyStopped,
    /// The policy's context was full before STOP or the budget (a training rollout's
    /// multi-turn decoder; evaluations slide theirs): a failure, scored where the agent stands.
    ContextFull,
}

/// The result of one episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeRun {
    /// The state after reset, then after every primitive action (R2R-CE prediction format).
    pub steps: Vec<PredictionStep>,
    /// VLN-CE metrics.
    pub metrics: EpisodeMetrics,
    /// Why it ended.
    pub end: EndReason,
    /// Primitive actions executed (STOP included).
    pub primitive_steps: u32,
    /// Turns taken.
    pub turns: u32,
    /// Forward moves that collided.
    pub collisions: u32,
}

/// One turn as it happened, for streaming.
pub struct TurnEvent<'a> {
    /// Turn index from 0.
    pub index: u32,
    /// Primitive steps taken in the episode before this turn.
    pub steps_before: u32,
    /// The pose the frame was taken from.
    pub pose: Pose,
    /// Geodesic distance from `pose` to the nearest goal (metres; infinite when unreachable).
    pub distance_to_goal: f32,
    /// The frame rendered.
    pub frame: &'a Frame,
    /// What the policy observed of it: RGB, or RGB-D when the camera renders depth
    /// ([`Frame::observation`]).
    pub observation: &'a [u8],
    /// What it decided.
    pub decision: &'a TurnDecision,
}

/// The rules an episode runs under.
#[derive(Clone, Copy, Debug)]
pub struct EpisodeRules<'a> {
    /// Primitive steps allowed (the step limit, or a training rollout's early-stop budget).
    pub budget: u32,
    /// The agent's camera.
    pub camera: &'a CameraConfig,
    /// Step length, turn angle, sliding.
    pub motion: &'a MotionConfig,
    /// Success radius and nDTW settings.
    pub metrics: MetricsConfig,
}

/// Runs `episode` in `world` with `policy` under `rules` (the budget caps primitive steps);
/// `on_turn` sees every turn before its actions run. Fails only when the policy fails.
pub fn run_episode(
    world: &World,
    episode: &Episode,
    gt: &GtEpisode,
    policy: &mut dyn TurnPolicy,
    rules: &EpisodeRules,
    mut on_turn: impl FnMut(TurnEvent<'_>),
) -> Result<EpisodeRun, String> {
    let EpisodeRules {
        budget,
        camera,
        motion,
        metrics,
    } = *rules;
    let mut pose = episode.start_pose();
    let mut steps = vec![PredictionStep {
        position: pose.position,
        heading: pose.yaw,
        stop: false,
    }];
    let (mut prims, mut turns, mut collisions) = (0u32, 0u32, 0u32);
    let mut target = RenderTarget::default();
    let goals: Vec<_> = episode.goals.iter().map(|g| g.position).collect();
    let end = 'episode: loop {
        // A policy out of context has no further turn: a failure scored where the agent
        // stands, never an error that would drop the episode from the metrics.
        if prims >= budget {
            break EndReason::EarlyStopped;
        }
        if policy.exhausted() {
            break EndReason::ContextFull;
        }
        let frame = world.renderer.render_with(&pose, camera, &mut target);
        let observation = frame
            .observation(camera.depth)
            .expect("a camera with depth renders it");
        let decision = policy.next_turn(&observation, &pose)?;
        on_turn(TurnEvent {
            index: turns,
            steps_before: prims,
            pose,
            distance_to_goal: world.paths.geodesic_distance_multi(pose.position, &goals),
            frame: &frame,
            observation: &observation,
            decision: &decision,
        });
        turns += 1;
        let actions = turn_to_primitives(&decision.chunk);
        // A turn without actions still costs a step, so a policy cannot stall forever.
        if actions.is_empty() {
            prims += 1;
        }
        for a in actions {
            if a == Action::Stop {
                prims += 1;
                steps.push(PredictionStep {
                    position: pose.position,
                    heading: pose.yaw,
                    stop: true,
                });
                break 'episode EndReason::Stopped;
            }
            if prims >= budget {
                break 'episode EndReason::EarlyStopped;
            }
            let o = step(world.navmesh(), pose, a, motion);
            collisions += o.collided as u32;
            pose = o.pose;
            prims += 1;
            steps.push(PredictionStep {
                position: pose.position,
                heading: pose.yaw,
                stop: false,
            });
        }
    };
    let metrics = simcore::evaluate::score_episode(world, episode, gt, &steps, metrics);
    Ok(EpisodeRun {
        steps,
        metrics,
        end,
        primitive_steps: prims,
        turns,
        collisions,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::{ExpertDriver, RandomDriver};
    use simcore::datagen::{DatasetConfig, generate, split_files};
    use simcore::dataset::EpisodeDataset;
    use simcore::source::SceneSource;

    #[test]
    fn expert_in_turns_matches_the_in_process_expert_and_budget_stops_early() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().to_path_buf();
        let cfg = DatasetConfig::one_split(&dir, "val_unseen", 2, 2);
        generate(&cfg, true, &|_, _| {}).unwrap();
        let (ep, gtp) = split_files(&dir, "val_unseen");
        let ds = EpisodeDataset::read(&ep).unwrap();
        let gt = simcore::dataset::read_gt(&gtp).unwrap();
        let worlds =
            simcore::evaluate::load_worlds(&ds.episodes, &SceneSource::default(), &cfg.navmesh)
                .unwrap();
        let preds = simcore::evaluate::expert_predictions(&ds, &worlds, &cfg.motion, &cfg.expert);
        let cam = CameraConfig::default();
        for e in &ds.episodes {
            let w = &worlds[&e.scene_id];
            let g = &gt[&e.episode_id];
            let prims: Vec<Action> = g
                .actions
                .iter()
                .map(|&a| Action::from_id(a as u8).unwrap())
                .collect();
            let (mut distances, mut steps_before) = (Vec::new(), Vec::new());
            let run = run_episode(
                w,
                e,
                g,
                &mut ExpertDriver::new(&prims, 3),
                &EpisodeRules {
                    budget: 1000,
                    camera: &cam,
                    motion: &cfg.motion,
                    metrics: MetricsConfig::default(),
                },
                |t| {
                    distances.push(t.distance_to_goal);
                    steps_before.push(t.steps_before);
                },
            )
            .unwrap();
            let turns = distances.len() as u32;
            // Each turn knows the primitive steps before it: 0 first, then growing by the
            // turn's actions, and fewer than the episode's in all.
            assert_eq!(steps_before[0], 0);
            assert!(
                steps_before.windows(2).all(|s| s[1] > s[0]),
                "{steps_before:?}"
            );
            // Each turn reports its geodesic distance to the goal: the episode's own at the
            // start, and (the expert walking a shortest path) never more than a step's slack
            // above the previous turn's.
            assert!(
                (f64::from(distances[0]) - e.info.geodesic_distance).abs() < 0.05,
                "{} vs {}",
                distances[0],
                e.info.geodesic_distance
            );
            assert!(
                distances.windows(2).all(|d| d[1] <= d[0] + 0.05),
                "{distances:?}"
            );
            assert!(*distances.last().unwrap() < distances[0]);
            assert_eq!(run.end, EndReason::Stopped);
            assert_eq!(
                run.steps, preds[&e.episode_id],
                "same trajectory as the in-process expert"
            );
            assert_eq!(run.metrics.success, 1.0);
            assert_eq!(run.turns, turns);
            assert!(*steps_before.last().unwrap() < run.primitive_steps);
            assert!(
                (run.turns as usize) < prims.len(),
                "chunks merge primitives"
            );
            // Half the expert's length: early-stopped, a failure.
            let short = run_episode(
                w,
                e,
                g,
                &mut ExpertDriver::new(&prims, 3),
                &EpisodeRules {
                    budget: (prims.len() / 2) as u32,
                    camera: &cam,
                    motion: &cfg.motion,
                    metrics: MetricsConfig::default(),
                },
                |_| {},
            )
            .unwrap();
            assert_eq!(short.end, EndReason::EarlyStopped);
            assert_eq!(short.primitive_steps, (prims.len() / 2) as u32);
            assert_eq!(short.metrics.success, 0.0);
            let rnd = run_episode(
                w,
                e,
                g,
                &mut RandomDriver::new(1, 3),
                &EpisodeRules {
                    budget: 120,
                    camera: &cam,
                    motion: &cfg.motion,
                    metrics: MetricsConfig::default(),
                },
                |_| {},
            )
            .unwrap();
            assert!(rnd.primitive_steps <= 120);
        }
        // A policy whose context fills up after two turns ends the episode, scored where it
        // stands, not as an error.
        struct TwoTurns(u32);
        impl TurnPolicy for TwoTurns {
            fn next_turn(&mut self, _: &[u8], _: &Pose) -> Result<TurnDecision, String> {
                self.0 += 1;
                assert!(self.0 <= 2, "asked for a turn after its context was full");
                Ok(TurnDecision {
                    tokens: vec![policy::actions::FORWARD_25, policy::actions::END_OF_TURN],
                    log_probs: vec![0.0; 2],
                    chunk: vec![policy::actions::MergedAction::Forward25],
                    forced: vec![false; 2],
                    label: None,
                    disagreed: false,
                })
            }
            fn exhausted(&self) -> bool {
                self.0 >= 2
            }
        }
        let (e, g) = (&ds.episodes[0], &gt[&ds.episodes[0].episode_id]);
        let full = run_episode(
            &worlds[&e.scene_id],
            e,
            g,
            &mut TwoTurns(0),
            &EpisodeRules {
                budget: 100,
                camera: &cam,
                motion: &cfg.motion,
                metrics: MetricsConfig::default(),
            },
            |_| {},
        )
        .unwrap();
        assert_eq!(
            (full.end, full.turns, full.primitive_steps),
            (EndReason::ContextFull, 2, 2)
        );
        assert_eq!(full.metrics.success, 0.0);
    }
}
