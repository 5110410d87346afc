//! What each actor did in a stretch of a run (an RL iteration): where it runs (the host a
//! remote actor joined from, `local` for the launch's own), its episodes and environment steps,
//! and its steps per second of that stretch. `rl_log.jsonl` carries it per iteration (and so
//! TensorBoard, as `rl/actors/<id>/…`), the learner's log one line per iteration.

use std::collections::BTreeMap;

use serde::Serialize;
use transport::LearnerEndpoint;

use crate::collect::EpisodeRecord;

/// One actor's share of a stretch of the run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ActorThroughput {
    /// The host it runs on: a remote actor's own, `local` otherwise.
    pub host: String,
    /// Episodes it ended.
    pub episodes: usize,
    /// Environment steps of those episodes.
    pub env_steps: u64,
    /// `env_steps` per second of the stretch.
    pub env_steps_per_s: f64,
}

/// Per actor id (as a string, so the map is a JSON object): the episodes of `records` it ended
/// over `seconds`, its host from `endpoint`.
pub fn per_actor<'a>(
    records: impl IntoIterator<Item = &'a EpisodeRecord>,
    seconds: f64,
    endpoint: &dyn LearnerEndpoint,
) -> BTreeMap<String, ActorThroughput> {
    tally(records, seconds, |id| endpoint.actor_host(id))
}

fn tally<'a>(
    records: impl IntoIterator<Item = &'a EpisodeRecord>,
    seconds: f64,
    host_of: impl Fn(u32) -> Option<String>,
) -> BTreeMap<String, ActorThroughput> {
    let mut by_id: BTreeMap<u32, (usize, u64)> = BTreeMap::new();
    for r in records {
        let e = by_id.entry(r.actor_id).or_default();
        e.0 += 1;
        e.1 += u64::from(r.steps);
    }
    by_id
        .into_iter()
        .map(|(id, (episodes, env_steps))| {
            let host = host_of(id).unwrap_or_else(|| "local".into());
            let per_s = if seconds > 0.0 {
                env_steps as f64 / seconds
            } else {
                0.0
            };
            let t = ActorThroughput {
                host,
                episodes,
                env_steps,
                env_steps_per_s: per_s,
            };
            (id.to_string(), t)
        })
        .collect()
}

/// `0@local 14 ep 5230 steps/s, 2@gpu-host-3 12 ep 4410 steps/s`.
pub fn summary(actors: &BTreeMap<String, ActorThroughput>) -> String {
    actors
        .iter()
        .map(|(id, a)| {
            format!(
                "{id}@{} {} ep {:.0} steps/s",
                a.host, a.episodes, a.env_steps_per_s
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(actor_id: u32, steps: u32) -> EpisodeRecord {
        let end = shm_schema::EpisodeEnd {
            actor_id,
            metrics: shm_schema::EpisodeMetrics {
                steps,
                ..Default::default()
            },
            ..Default::default()
        };
        EpisodeRecord::new(&end, "ep")
    }

    #[test]
    fn episodes_and_steps_are_counted_per_actor_with_its_host() {
        let recs = [rec(0, 10), rec(2, 30), rec(0, 20)];
        let got = tally(&recs, 2.0, |id| (id >= 2).then(|| "far".to_string()));
        assert_eq!(got.len(), 2);
        assert_eq!(
            (
                got["0"].host.as_str(),
                got["0"].episodes,
                got["0"].env_steps
            ),
            ("local", 2, 30)
        );
        assert_eq!(got["0"].env_steps_per_s, 15.0);
        assert_eq!((got["2"].host.as_str(), got["2"].episodes), ("far", 1));
        assert_eq!(
            summary(&got),
            "0@local 2 ep 15 steps/s, 2@far 1 ep 15 steps/s"
        );
    }
}
