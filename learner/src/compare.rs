//! Paired comparison of two evaluations on the same episodes (e.g. IL against IL+RL): the
//! difference of each VLN-CE metric with its paired bootstrap standard error and 95% interval.
//!
//! Why paired: both policies ran the same episodes, so resampling episodes (not the two runs
//! independently) measures how much a difference depends on which episodes were drawn. The
//! resampling RNG is seeded, so the same files give the same figures.

use std::collections::BTreeMap;
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::error::{Error, Result};

/// The metrics compared, in print order: (name, field in an episode record).
pub const METRICS: [(&str, &str); 5] = [
    ("SR", "success"),
    ("OSR", "oracle_success"),
    ("SPL", "spl"),
    ("nDTW", "ndtw"),
    ("NE", "distance_to_goal"),
];

/// One metric of a [`compare`]: the means over the paired episodes and the bootstrap figures
/// of `b − a`.
#[derive(Clone, Debug, PartialEq)]
pub struct MetricDiff {
    /// Metric name (`SR`, `OSR`, `SPL`, `nDTW`, `NE`).
    pub name: &'static str,
    /// Mean over the episodes in the first file.
    pub a: f64,
    /// Mean over the same episodes in the second file.
    pub b: f64,
    /// `b − a`.
    pub diff: f64,
    /// Standard deviation of the resampled differences.
    pub se: f64,
    /// 2.5th and 97.5th percentiles of the resampled differences.
    pub ci95: (f64, f64),
}

/// Per-episode metric values of one evaluation, keyed by episode id.
pub type Episodes = BTreeMap<String, [f64; METRICS.len()]>;

/// Reads an episode-record JSONL file (`val_*.jsonl`, `episodes.jsonl`, …). Episodes that
/// ended in an error are refused: they have no metrics to compare.
pub fn read_episodes(path: &Path) -> Result<Episodes> {
    let text = std::fs::read_to_string(path).map_err(|error| Error::Io {
        path: path.to_path_buf(),
        error,
    })?;
    let mut out = Episodes::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let bad = |what: String| Error::EpisodeRecord {
            file: path.display().to_string(),
            line: i + 1,
            what,
        };
        let v: serde_json::Value =
            serde_json::from_str(line).map_err(|e| bad(format!("not JSON: {e}")))?;
        let id = v["episode_id"]
            .as_str()
            .ok_or_else(|| bad("no episode_id".into()))?
            .to_owned();
        if v["status"] == "error" {
            return Err(bad(format!("episode {id} ended in an error")));
        }
        let mut vals = [0f64; METRICS.len()];
        for (slot, (_, field)) in vals.iter_mut().zip(METRICS) {
            *slot = match &v[field] {
                serde_json::Value::Bool(b) => f64::from(u8::from(*b)),
                x => x
                    .as_f64()
                    .ok_or_else(|| bad(format!("field {field} is not a number")))?,
            };
        }
        if out.insert(id.clone(), vals).is_some() {
            return Err(bad(format!("episode {id} appears twice")));
        }
    }
    if out.is_empty() {
        return Err(Error::EpisodeRecord {
            file: path.display().to_string(),
            line: 0,
            what: "no episodes".into(),
        });
    }
    Ok(out)
}

/// Compares `b` against `a` over their common episodes, which must be all of each
/// (`names` label them in the error). `resamples` bootstrap draws of the episodes from `seed`.
pub fn compare(
    a: &Episodes,
    b: &Episodes,
    names: (&str, &str),
    resamples: usize,
    seed: u64,
) -> Result<Vec<MetricDiff>> {
    let only = |x: &Episodes, y: &Episodes| x.keys().filter(|k| !y.contains_key(*k)).count();
    let (only_a, only_b) = (only(a, b), only(b, a));
    if only_a + only_b > 0 {
        return Err(Error::EpisodeSets {
            a: names.0.to_owned(),
            b: names.1.to_owned(),
            only_a,
            only_b,
        });
    }
    let diffs: Vec<[f64; METRICS.len()]> = a
        .iter()
        .map(|(id, va)| {
            let vb = &b[id];
            std::array::from_fn(|m| vb[m] - va[m])
        })
        .collect();
    let n = diffs.len();
    if n == 0 {
        return Err(Error::EpisodeSets {
            a: names.0.to_owned(),
            b: names.1.to_owned(),
            only_a: 0,
            only_b: 0,
        });
    }
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut draws: Vec<[f64; METRICS.len()]> = Vec::with_capacity(resamples);
    for _ in 0..resamples {
        let mut sum = [0f64; METRICS.len()];
        for _ in 0..n {
            let d = &diffs[rng.random_range(0..n)];
            for m in 0..METRICS.len() {
                sum[m] += d[m];
            }
        }
        draws.push(sum.map(|s| s / n as f64));
    }
    Ok(METRICS
        .iter()
        .enumerate()
        .map(|(m, &(name, _))| {
            let mut xs: Vec<f64> = draws.iter().map(|d| d[m]).collect();
            xs.sort_by(f64::total_cmp);
            let k = xs.len();
            let mu = xs.iter().sum::<f64>() / k.max(1) as f64;
            let se = if k > 1 {
                (xs.iter().map(|x| (x - mu).powi(2)).sum::<f64>() / (k - 1) as f64).sqrt()
            } else {
                0.0
            };
            let pct = |q: f64| {
                if k == 0 {
                    f64::NAN
                } else {
                    xs[((q * (k - 1) as f64).round() as usize).min(k - 1)]
                }
            };
            let avg = |e: &Episodes| e.values().map(|v| v[m]).sum::<f64>() / n as f64;
            MetricDiff {
                name,
                a: avg(a),
                b: avg(b),
                diff: diffs.iter().map(|d| d[m]).sum::<f64>() / n as f64,
                se,
                ci95: (pct(0.025), pct(0.975)),
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episodes(success: &[bool]) -> Episodes {
        success
            .iter()
            .enumerate()
            .map(|(i, &s)| {
                let s = f64::from(u8::from(s));
                (format!("{i}"), [s, s, 0.5 * s, 0.6, 3.0 - s])
            })
            .collect()
    }

    #[test]
    fn differences_are_paired_means_with_a_seeded_bootstrap() {
        // 10 episodes: a succeeds on 2, b on 5 (the same 2 and 3 more).
        let a = episodes(&[
            true, true, false, false, false, false, false, false, false, false,
        ]);
        let b = episodes(&[
            true, true, true, true, true, false, false, false, false, false,
        ]);
        let r = compare(&a, &b, ("a", "b"), 2000, 7).unwrap();
        let sr = &r[0];
        assert_eq!(sr.name, "SR");
        assert!((sr.a - 0.2).abs() < 1e-12 && (sr.b - 0.5).abs() < 1e-12);
        assert!((sr.diff - 0.3).abs() < 1e-12);
        // Per-episode differences are 0 or 1 with p = 0.3: the bootstrap SE of their mean is
        // near sqrt(0.3 * 0.7 / 10) = 0.145.
        assert!((sr.se - 0.145).abs() < 0.015, "{}", sr.se);
        assert!(
            sr.ci95.0 <= 0.1 + 1e-12 && sr.ci95.1 >= 0.5 - 1e-12,
            "{:?}",
            sr.ci95
        );
        // NE falls as success rises; nDTW is equal in both, so no spread at all.
        assert!((r[4].diff + 0.3).abs() < 1e-12);
        assert_eq!((r[3].diff, r[3].se, r[3].ci95), (0.0, 0.0, (0.0, 0.0)));
        // Same seed, same figures; swapping the files flips the sign.
        assert_eq!(compare(&a, &b, ("a", "b"), 2000, 7).unwrap(), r);
        let back = compare(&b, &a, ("b", "a"), 2000, 7).unwrap();
        assert!((back[0].diff + 0.3).abs() < 1e-12);
    }

    #[test]
    fn different_episode_sets_and_bad_records_are_refused() {
        let a = episodes(&[true, false, true]);
        let b = episodes(&[true, false]);
        let e = compare(&a, &b, ("il.jsonl", "rl.jsonl"), 10, 0)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("il.jsonl") && e.contains("rl.jsonl") && e.contains('1'),
            "{e}"
        );

        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("v.jsonl");
        std::fs::write(&f, "{\"episode_id\":\"1\",\"success\":true}\n").unwrap();
        let e = read_episodes(&f).unwrap_err().to_string();
        assert!(
            e.contains("v.jsonl") && e.contains("line 1") && e.contains("oracle_success"),
            "{e}"
        );
        std::fs::write(&f, "{\"episode_id\":\"1\",\"status\":\"error\"}\n").unwrap();
        let e = read_episodes(&f).unwrap_err().to_string();
        assert!(e.contains("ended in an error"), "{e}");
    }
}
