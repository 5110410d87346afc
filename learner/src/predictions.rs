//! Submission files: every evaluation's trajectories as the leaderboards take them. Each actor
//! appends the trajectory of every evaluation episode it runs to
//! `<run>/trajectories/actor-<id>.jsonl` (`{task_id, episode_id, steps}`); after an evaluation
//! the learner reads what is new in those files and writes `<log>_predictions.json` (R2R-CE:
//! episode id → `[{position, heading, stop}, …]`) or, for an RxR-CE dataset,
//! `<log>_predictions.jsonl` (`{instruction_id, path}` per line) beside the episode records,
//! keeping for each episode the trajectory of the task whose end was counted.

use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use simcore::benchmark::Benchmark;
use simcore::dataset::PredictionStep;

use crate::collect::EpisodeRecord;
use run_contract::process::TRAJECTORIES_DIR;

/// One trajectory line of an actor.
#[derive(serde::Deserialize)]
struct Line {
    task_id: u64,
    episode_id: String,
    steps: Vec<PredictionStep>,
}

/// Reads the actors' trajectory files incrementally and holds each task's trajectory until an
/// evaluation takes it.
#[derive(Default)]
pub struct Trajectories {
    /// Bytes of each file already read (complete lines only).
    offsets: BTreeMap<PathBuf, u64>,
    pending: BTreeMap<u64, (String, Vec<PredictionStep>)>,
}

impl Trajectories {
    /// Reads the complete lines appended since the last call.
    fn read_new(&mut self, run_dir: &Path) -> Result<()> {
        let dir = run_dir.join(TRAJECTORIES_DIR);
        let Ok(entries) = std::fs::read_dir(&dir) else {
            return Ok(());
        };
        for entry in entries {
            let path = entry?.path();
            if path.extension().is_none_or(|e| e != "jsonl") {
                continue;
            }
            let offset = self.offsets.get(&path).copied().unwrap_or(0);
            let mut f = std::fs::File::open(&path)
                .with_context(|| format!("opening {}", path.display()))?;
            f.seek(SeekFrom::Start(offset))?;
            let mut bytes = Vec::new();
            f.read_to_end(&mut bytes)?;
            // A line still being written is left for the next read.
            let complete = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
            for line in bytes[..complete].split(|&b| b == b'\n') {
                if line.iter().all(u8::is_ascii_whitespace) {
                    continue;
                }
                let l: Line = serde_json::from_slice(line)
                    .with_context(|| format!("a trajectory line of {}", path.display()))?;
                self.pending.insert(l.task_id, (l.episode_id, l.steps));
            }
            self.offsets.insert(path, offset + complete as u64);
        }
        Ok(())
    }

    /// The trajectories of `records` (errors have none), by episode id, removed from the
    /// pending set.
    pub fn take(
        &mut self,
        run_dir: &Path,
        records: &[EpisodeRecord],
    ) -> Result<BTreeMap<String, Vec<PredictionStep>>> {
        self.read_new(run_dir)?;
        let mut out = BTreeMap::new();
        for r in records {
            if let Some((id, steps)) = self.pending.remove(&r.task_id) {
                out.insert(id, steps);
            }
        }
        Ok(out)
    }
}

/// Writes the submission file of the evaluation logged as `log_name` (`val_0004.jsonl` →
/// `val_0004_predictions.json`, or `…_predictions.jsonl` for RxR-CE); nothing when no
/// trajectory arrived. How many of the `expected` episodes lack one is logged.
pub fn write_submission(
    run_dir: &Path,
    log_name: &str,
    dataset: &Benchmark,
    split: &str,
    trajectories: BTreeMap<String, Vec<PredictionStep>>,
    expected: usize,
) -> Result<()> {
    if trajectories.is_empty() {
        return Ok(());
    }
    if trajectories.len() < expected {
        tracing::warn!(
            "{log_name}: {} of {expected} episodes have no trajectory in the submission file",
            expected - trajectories.len()
        );
    }
    let stem = log_name.trim_end_matches(".jsonl");
    let path = run_dir.join(dataset.submission_name(stem));
    dataset.write_submission(split, &path, &trajectories)?;
    Ok(())
}
