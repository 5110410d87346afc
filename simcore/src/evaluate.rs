//! Scoring trajectories against a dataset split with the VLN-CE metrics: predictions in the
//! R2R-CE submission format (`{episode_id: [{position, heading, stop}, ...]}`, the first entry
//! being the state at reset, then one per action), as `simcore eval-predictions` does for any
//! agent; and the expert's own predictions, the upper reference.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use rayon::prelude::*;
use serde::Serialize;

use crate::dataset::{Episode, EpisodeDataset, GtEpisode, PredictionStep};
use crate::error::{Error, Result};
use crate::expert::{ExpertConfig, rollout};
use crate::metrics::{EpisodeMetrics, MetricsConfig, MetricsSummary, MetricsTracker};
use crate::motion::{Action, MotionConfig};
use crate::navmesh::NavMeshSettings;
use crate::source::SceneSource;
use crate::world::World;

/// Per-episode metrics and their means.
#[derive(Clone, Debug, Serialize)]
pub struct Evaluation {
    /// Means over all episodes.
    pub summary: MetricsSummary,
    /// Metrics per episode id.
    pub episodes: BTreeMap<String, EpisodeMetrics>,
}

/// Builds the worlds of every scene the episodes use, in parallel.
pub fn load_worlds(
    episodes: &[Episode],
    source: &SceneSource,
    nav: &NavMeshSettings,
) -> Result<BTreeMap<String, Arc<World>>> {
    let ids: std::collections::BTreeSet<&str> =
        episodes.iter().map(|e| e.scene_id.as_str()).collect();
    let ids: Vec<&str> = ids.into_iter().collect();
    let worlds: Vec<Result<(String, Arc<World>)>> = ids
        .par_iter()
        .map(|id| Ok((id.to_string(), Arc::new(source.world(id, nav)?))))
        .collect();
    worlds.into_iter().collect()
}

/// Scores one trajectory given as prediction steps.
pub fn score_episode(
    world: &World,
    episode: &Episode,
    gt: &GtEpisode,
    steps: &[PredictionStep],
    cfg: MetricsConfig,
) -> EpisodeMetrics {
    let goals: Vec<_> = episode.goals.iter().map(|g| g.position).collect();
    let d2g = |p| world.paths.geodesic_distance_multi(p, &goals);
    let start = episode.start_position;
    let mut tracker = MetricsTracker::new(start, gt.locations.clone(), d2g(start), cfg);
    if steps.first().is_some_and(|s| s.stop) {
        tracker.stop();
    }
    for s in steps.iter().skip(1) {
        if s.stop {
            tracker.stop();
            break;
        }
        tracker.step(s.position, d2g(s.position));
    }
    tracker.finish()
}

/// What scoring a split needs beside its episodes and the predictions.
#[derive(Clone, Copy)]
pub struct Scoring<'a> {
    /// The world of every scene the episodes use.
    pub worlds: &'a BTreeMap<String, Arc<World>>,
    /// Success distance and nDTW settings.
    pub metrics: MetricsConfig,
    /// The agent's motion: how far one step may move ([`check_trajectory`]).
    pub motion: &'a MotionConfig,
    /// The expert whose trajectory stands in for missing ground truth (nDTW's reference);
    /// `None`: an episode without ground truth is an error.
    pub fallback: Option<&'a ExpertConfig>,
}

/// Scores `predictions` against every episode of `dataset`. A missing or unknown episode, or a
/// trajectory that fails [`check_trajectory`], is an error naming it and the predictions file.
pub fn evaluate(
    dataset: &EpisodeDataset,
    gt: &BTreeMap<String, GtEpisode>,
    predictions: &BTreeMap<String, Vec<PredictionStep>>,
    predictions_path: &Path,
    scoring: &Scoring,
) -> Result<Evaluation> {
    let Scoring {
        worlds,
        metrics: cfg,
        motion,
        fallback,
    } = *scoring;
    let bad = |problem: String| Error::BadDataset {
        path: predictions_path.to_path_buf(),
        problem,
    };
    if let Some(extra) = predictions
        .keys()
        .find(|k| !dataset.episodes.iter().any(|e| &e.episode_id == *k))
    {
        return Err(bad(format!(
            "episode {extra:?} is not in the dataset split"
        )));
    }
    let mut episodes = BTreeMap::new();
    for e in &dataset.episodes {
        let steps = predictions
            .get(&e.episode_id)
            .ok_or_else(|| bad(format!("episode {:?} has no prediction", e.episode_id)))?;
        let world = &worlds[&e.scene_id];
        check_trajectory(e, steps, world, motion).map_err(bad)?;
        let expert;
        let g = match gt.get(&e.episode_id) {
            Some(g) => g,
            None => match fallback {
                Some(expert_cfg) => {
                    expert = expert_gt(world, e, motion, expert_cfg)?;
                    &expert
                }
                None => {
                    return Err(bad(format!(
                        "episode {:?} has no ground truth",
                        e.episode_id
                    )));
                }
            },
        };
        episodes.insert(e.episode_id.clone(), score_episode(world, e, g, steps, cfg));
    }
    let all: Vec<EpisodeMetrics> = episodes.values().copied().collect();
    Ok(Evaluation {
        summary: MetricsSummary::mean(&all),
        episodes,
    })
}

/// The expert's trajectory on `episode` as ground truth (what stands in where a dataset has no
/// `_gt` file): dense locations, actions and forward steps. An episode without goals is an
/// error naming it.
pub fn expert_gt(
    world: &World,
    episode: &Episode,
    motion: &MotionConfig,
    expert: &ExpertConfig,
) -> Result<GtEpisode> {
    let goal = first_goal(episode)?;
    let t = rollout(&world.paths, episode.start_pose(), goal, motion, expert);
    Ok(GtEpisode {
        locations: t.locations(),
        actions: t.actions.iter().map(|a| a.id() as u32).collect(),
        forward_steps: t.forward_steps() as u32,
    })
}

/// The episode's first goal position; an error naming the episode when it has none.
pub fn first_goal(episode: &Episode) -> Result<glam::Vec3> {
    episode
        .goals
        .first()
        .map(|g| g.position)
        .ok_or_else(|| Error::BadDataset {
            path: episode.scene_id.clone().into(),
            problem: format!("episode {:?} has no goals", episode.episode_id),
        })
}

/// Where an episode stands relative to simcore's navmesh of its scene.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Reachability {
    /// Episode id.
    pub episode_id: String,
    /// Horizontal distance from the start to the nearest navigable point (0 on the navmesh;
    /// `None`: nothing navigable within habitat's snap extents, 2 m across and 4 m up/down).
    pub start_offset: Option<f32>,
    /// The same for the (first) goal.
    pub goal_offset: Option<f32>,
    /// Geodesic start–goal distance (`+inf`: no path).
    pub geodesic: f32,
}

impl Reachability {
    /// Checks `episode` on `world`.
    pub fn of(world: &World, episode: &Episode) -> Self {
        let nav = world.navmesh();
        let offset = |p: glam::Vec3| {
            if nav.is_navigable(p) {
                return Some(0.0);
            }
            nav.snap_point(p)
                .map(|q| glam::Vec2::new(q.x - p.x, q.z - p.z).length())
        };
        let goals: Vec<_> = episode.goals.iter().map(|g| g.position).collect();
        Self {
            episode_id: episode.episode_id.clone(),
            start_offset: offset(episode.start_position),
            goal_offset: goals.first().and_then(|&g| offset(g)),
            geodesic: world
                .paths
                .geodesic_distance_multi(episode.start_position, &goals),
        }
    }

    /// What is wrong, in words, or `None` for an episode that starts and ends on the navmesh
    /// with a path between.
    pub fn problem(&self) -> Option<String> {
        let mut p = Vec::new();
        let where_ = |o: Option<f32>| match o {
            None => "off the navmesh (nothing navigable within 2 m)".to_string(),
            Some(d) => format!("off the navmesh ({d:.2} m from it)"),
        };
        if self.start_offset != Some(0.0) {
            p.push(format!("start {}", where_(self.start_offset)));
        }
        if self.goal_offset != Some(0.0) {
            p.push(format!("goal {}", where_(self.goal_offset)));
        }
        if !self.geodesic.is_finite() {
            p.push("goal unreachable from the start".into());
        }
        (!p.is_empty()).then(|| format!("episode {:?}: {}", self.episode_id, p.join(", ")))
    }
}

/// The reachability of every episode whose scene is in `worlds`, in dataset order.
pub fn reachability(
    episodes: &[Episode],
    worlds: &BTreeMap<String, Arc<World>>,
) -> Vec<Reachability> {
    episodes
        .par_iter()
        .filter_map(|e| Some(Reachability::of(worlds.get(&e.scene_id)?, e)))
        .collect()
}

/// The reachability of every episode whose start or goal is off the navmesh or whose goal is
/// unreachable, in dataset order.
pub fn unreachable_episodes(
    episodes: &[Episode],
    worlds: &BTreeMap<String, Arc<World>>,
) -> Vec<Reachability> {
    let mut all = reachability(episodes, worlds);
    all.retain(|r| r.problem().is_some());
    all
}

/// How far a prediction entry may sit from where it must be (the start, the previous entry for
/// a STOP, one forward step from the previous entry for any other) before it is refused: a
/// tenth of a forward step.
pub const PREDICTION_TOLERANCE: f32 = 0.025;

/// How far from simcore's navmesh, horizontally, a predicted position may stand: an agent on
/// another build of the scene's navmesh (habitat's) stands within a couple of voxel cells of
/// ours near walls.
pub const NAVMESH_TOLERANCE: f32 = 0.15;

/// Checks a trajectory the way VLN-CE writes one, entry by entry: the first is the state at
/// reset (the episode's start); each later one is at most one action's motion from the one
/// before (a forward step, horizontally; a turn does not move), on the navmesh; and STOP does
/// not move (its entry repeats the previous position). The first violation is named with its
/// episode and step: a trajectory that teleports or leaves the floor is no agent's.
pub fn check_trajectory(
    episode: &Episode,
    steps: &[PredictionStep],
    world: &World,
    motion: &MotionConfig,
) -> Result<(), String> {
    let id = &episode.episode_id;
    let first = steps.first().ok_or_else(|| {
        format!("episode {id:?}: empty trajectory (the first entry is the start state)")
    })?;
    // At most `limit` away; false for NaN, so a non-finite position is refused too.
    let within = |d: f32, limit: f32| d <= limit;
    let off = first.position.distance(episode.start_position);
    if !within(off, PREDICTION_TOLERANCE) {
        return Err(format!(
            "episode {id:?}: the first entry {:?} is {off:.3} m from the episode's start {:?}              (it must be the state at reset)",
            first.position.to_array(),
            episode.start_position.to_array()
        ));
    }
    let nav = world.navmesh();
    for (i, w) in steps.windows(2).enumerate() {
        let step = i + 1;
        let moved = w[1].position.distance(w[0].position);
        if w[1].stop && !within(moved, PREDICTION_TOLERANCE) {
            return Err(format!(
                "episode {id:?}, step {step}: a STOP entry {moved:.3} m from the previous position \
                 (VLN-CE's STOP does not move)"
            ));
        }
        let (a, b) = (w[0].position, w[1].position);
        let across = glam::Vec2::new(b.x - a.x, b.z - a.z).length();
        if !within(across, motion.forward_step + PREDICTION_TOLERANCE) {
            return Err(format!(
                "episode {id:?}, step {step}: {:?} is {across:.3} m from the previous entry {:?} \
                 (one action moves at most {} m)",
                b.to_array(),
                a.to_array(),
                motion.forward_step
            ));
        }
        let on_floor = nav.is_navigable(b)
            || nav.snap_point(b).is_some_and(|q| {
                glam::Vec2::new(q.x - b.x, q.z - b.z).length() <= NAVMESH_TOLERANCE
                    && (q.y - b.y).abs() <= 0.5
            });
        if !on_floor {
            return Err(format!(
                "episode {id:?}, step {step}: {:?} is off the scene's navmesh",
                b.to_array()
            ));
        }
    }
    Ok(())
}

/// The expert's trajectories on every episode, as predictions.
pub fn expert_predictions(
    dataset: &EpisodeDataset,
    worlds: &BTreeMap<String, Arc<World>>,
    motion: &MotionConfig,
    expert: &ExpertConfig,
) -> BTreeMap<String, Vec<PredictionStep>> {
    dataset
        .episodes
        .par_iter()
        .map(|e| {
            let world = &worlds[&e.scene_id];
            // An episode without goals stands still: the expert has nowhere to go.
            let goal = first_goal(e).unwrap_or(e.start_position);
            let t = rollout(&world.paths, e.start_pose(), goal, motion, expert);
            let mut steps = vec![PredictionStep {
                position: t.poses[0].position,
                heading: t.poses[0].yaw,
                stop: false,
            }];
            for (a, p) in t.actions.iter().zip(&t.poses[1..]) {
                steps.push(PredictionStep {
                    position: p.position,
                    heading: p.yaw,
                    stop: *a == Action::Stop,
                });
            }
            (e.episode_id.clone(), steps)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::datagen::{DatasetConfig, generate, split_files};

    #[test]
    fn expert_scores_near_perfect_and_bad_predictions_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = DatasetConfig::one_split(dir.path(), "val_unseen", 3, 3);
        generate(&cfg, false, &|_, _| {}).unwrap();
        let (ep, gtp) = split_files(dir.path(), "val_unseen");
        let ds = EpisodeDataset::read(&ep).unwrap();
        let gt = crate::dataset::read_gt(&gtp).unwrap();
        let worlds = load_worlds(&ds.episodes, &SceneSource::default(), &cfg.navmesh).unwrap();
        let preds = expert_predictions(&ds, &worlds, &cfg.motion, &cfg.expert);
        let path = dir.path().join("preds.json");
        let score = |gt: &BTreeMap<String, GtEpisode>,
                     preds: &BTreeMap<String, Vec<PredictionStep>>,
                     fallback: Option<&ExpertConfig>| {
            let scoring = Scoring {
                worlds: &worlds,
                metrics: MetricsConfig::default(),
                motion: &cfg.motion,
                fallback,
            };
            evaluate(&ds, gt, preds, &path, &scoring)
        };
        let ev = score(&gt, &preds, None).unwrap();
        assert!(
            ev.summary.success >= 0.99 && ev.summary.spl >= 0.95,
            "{:?}",
            ev.summary
        );
        assert!(
            ev.summary.ndtw > 0.95,
            "the expert replays its own ground truth: {:?}",
            ev.summary
        );
        // Stopping at the start fails; a missing episode is named.
        let mut lazy = preds.clone();
        for (id, steps) in lazy.iter_mut() {
            let first = steps[0];
            *steps = vec![
                first,
                PredictionStep {
                    stop: true,
                    ..first
                },
            ];
            let _ = id;
        }
        let ev = score(&gt, &lazy, None).unwrap();
        assert_eq!(ev.summary.success, 0.0);
        // A STOP that moves, or a first entry away from the start, is refused by name.
        let e0 = &ds.episodes[0];
        let mut moved = preds.clone();
        let steps = moved.get_mut(&e0.episode_id).unwrap();
        let n = steps.len();
        steps[n - 1].position += glam::Vec3::new(1.0, 0.0, 0.0);
        let e = score(&gt, &moved, None).unwrap_err().to_string();
        assert!(
            e.contains(&format!("{:?}", e0.episode_id)) && e.contains("STOP"),
            "{e}"
        );
        let mut teleport = preds.clone();
        teleport.get_mut(&e0.episode_id).unwrap()[0].position = e0.goals[0].position;
        let e = score(&gt, &teleport, None).unwrap_err().to_string();
        assert!(e.contains("first entry"), "{e}");
        // A jump to the goal in one step, then STOP there: refused at the jump, by name.
        let mut jump = preds.clone();
        let (start, goal) = (e0.start_position, e0.goals[0].position);
        let at = |position, stop| PredictionStep {
            position,
            heading: 0.0,
            stop,
        };
        jump.insert(
            e0.episode_id.clone(),
            vec![at(start, false), at(goal, false), at(goal, true)],
        );
        let e = score(&gt, &jump, None).unwrap_err().to_string();
        assert!(
            e.contains(&format!("{:?}, step 1", e0.episode_id)) && e.contains("at most 0.25 m"),
            "{e}"
        );
        // Small steps that walk off the floor (through a wall, out of the building) too.
        let mut away = preds.clone();
        let walk: Vec<PredictionStep> = (0..200)
            .map(|i| at(start + glam::Vec3::new(0.2 * i as f32, 0.0, 0.0), false))
            .collect();
        away.insert(e0.episode_id.clone(), walk);
        let e = score(&gt, &away, None).unwrap_err().to_string();
        assert!(e.contains("off the scene's navmesh"), "{e}");
        // A NaN anywhere is refused, not scored.
        let mut nan = preds.clone();
        nan.get_mut(&e0.episode_id).unwrap()[1].position.x = f32::NAN;
        assert!(score(&gt, &nan, None).is_err());
        // Without ground truth the expert stands in when asked to, and is required otherwise.
        let none = BTreeMap::new();
        let e = score(&none, &preds, None).unwrap_err().to_string();
        assert!(e.contains("no ground truth"), "{e}");
        let fb = score(&none, &preds, Some(&cfg.expert)).unwrap();
        assert_eq!(
            fb.summary.success,
            score(&gt, &preds, None).unwrap().summary.success
        );
        let mut missing = preds.clone();
        let gone = missing.keys().next().unwrap().clone();
        missing.remove(&gone);
        let e = score(&gt, &missing, None).unwrap_err().to_string();
        assert!(
            e.contains(&format!("{gone:?}")) && e.contains("preds.json"),
            "{e}"
        );
    }
}
