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

/// Scores `predictions` against every episode of `dataset`. A missing or unknown episode is an
/// error naming it and the predictions file.
pub fn evaluate(
    dataset: &EpisodeDataset,
    gt: &BTreeMap<String, GtEpisode>,
    predictions: &BTreeMap<String, Vec<PredictionStep>>,
    predictions_path: &Path,
    worlds: &BTreeMap<String, Arc<World>>,
    cfg: MetricsConfig,
) -> Result<Evaluation> {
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
        if steps.is_empty() {
            return Err(bad(format!(
                "episode {:?}: empty trajectory (the first entry is the start state)",
                e.episode_id
            )));
        }
        let g = gt.get(&e.episode_id).ok_or_else(|| Error::BadDataset {
            path: predictions_path.to_path_buf(),
            problem: format!("episode {:?} has no ground truth", e.episode_id),
        })?;
        let world = &worlds[&e.scene_id];
        episodes.insert(e.episode_id.clone(), score_episode(world, e, g, steps, cfg));
    }
    let all: Vec<EpisodeMetrics> = episodes.values().copied().collect();
    Ok(Evaluation {
        summary: MetricsSummary::mean(&all),
        episodes,
    })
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
            let t = rollout(
                &world.paths,
                e.start_pose(),
                e.goals[0].position,
                motion,
                expert,
            );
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
    use crate::datagen::{DatasetConfig, SplitSpec, generate, split_files};

    #[test]
    fn expert_scores_near_perfect_and_bad_predictions_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = DatasetConfig {
            out_dir: dir.path().to_path_buf(),
            splits: vec![SplitSpec {
                split: "val_unseen".into(),
                scenes: 3,
                paths_per_scene: 3,
            }],
            ..Default::default()
        };
        generate(&cfg, false, &|_, _| {}).unwrap();
        let (ep, gtp) = split_files(dir.path(), "val_unseen");
        let ds = EpisodeDataset::read(&ep).unwrap();
        let gt = crate::dataset::read_gt(&gtp).unwrap();
        let worlds = load_worlds(&ds.episodes, &SceneSource::default(), &cfg.navmesh).unwrap();
        let preds = expert_predictions(&ds, &worlds, &cfg.motion, &cfg.expert);
        let path = dir.path().join("preds.json");
        let ev = evaluate(&ds, &gt, &preds, &path, &worlds, MetricsConfig::default()).unwrap();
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
        let ev = evaluate(&ds, &gt, &lazy, &path, &worlds, MetricsConfig::default()).unwrap();
        assert_eq!(ev.summary.success, 0.0);
        let mut missing = preds.clone();
        let gone = missing.keys().next().unwrap().clone();
        missing.remove(&gone);
        let e = evaluate(&ds, &gt, &missing, &path, &worlds, MetricsConfig::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!("{gone:?}")) && e.contains("preds.json"),
            "{e}"
        );
    }
}
