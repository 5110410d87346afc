//! VLN-CE episode metrics, computed exactly as habitat-lab v0.1.7 and VLN-CE code them.
//!
//! A [`MetricsTracker`] is fed like habitat's measures: once at reset (its constructor), then
//! once after every primitive action ([`MetricsTracker::step`] for moves and turns,
//! [`MetricsTracker::stop`] for STOP). [`MetricsTracker::finish`] gives the
//! [`EpisodeMetrics`]; [`MetricsSummary::mean`] aggregates episodes.
//!
//! Semantics (see `shared/reference/vlnce.md` §2):
//! - `distance_to_goal` (NE) is the last geodesic distance the caller supplied; `+inf` when the
//!   goal is unreachable, and reported as such (never NaN).
//! - `success` = STOP called and NE `<` `success_distance` (strict; 3.0 m by default).
//! - `oracle_success` = some visited position (the start included) had d2g `<` `success_distance`;
//!   `oracle_navigation_error` = the minimum d2g (the start included).
//! - `spl` = success · d0 / max(d0, L), d0 the d2g at reset and L the sum of **Euclidean** step
//!   displacements (= `path_length`).
//! - `ndtw` = exp(−DTW(locations, gt_locations) / (len(gt_locations) · success_distance)), where
//!   `locations` starts with the start position and gets a new point only when the position
//!   changed (turns and STOP add nothing), with 3-D Euclidean point cost. `sdtw` = success · ndtw.
//! - `steps_taken` counts every action, STOP included.
//!
//! DTW: [`DtwMode::Exact`] (the google-research r4r recurrence) is **the default** here.
//! VLN-CE's own default is `FDTW=True`, i.e. the approximate python `fastdtw` package with radius
//! 1; [`DtwMode::Fast`] is a port of that package's pure-python implementation
//! (`fastdtw/fastdtw.py`), checked against it on random cases. The package's optional Cython
//! extension (`_fastdtw.pyx`, used when it was compiled at install time) is not bit-identical to
//! it: it prefers the diagonal on cost ties and its row-bounds window omits the diagonal step
//! into a cell just past the previous row's end, so its distance can differ (never below exact
//! DTW). Reports must say which mode they used.
//!
//! Degenerate cases, chosen so that nothing is ever NaN:
//! - a NaN d2g is treated as `+inf` (unreachable);
//! - SPL is 0 when d0 is not finite; when d0 = L = 0 (started on the goal and stopped at once)
//!   SPL is `success` (habitat would divide by zero);
//! - nDTW is 0 when the reference is empty (habitat would divide by zero).

use glam::{DVec3, Vec3};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;

/// How DTW is computed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum DtwMode {
    /// Exact DTW (the r4r recurrence). The default of this crate.
    #[default]
    Exact,
    /// The approximate `fastdtw` algorithm (Salvador & Chan), ported from the python `fastdtw`
    /// package; VLN-CE's default, with `radius: 1`.
    Fast {
        /// Window expansion radius (VLN-CE uses 1).
        radius: usize,
    },
}

impl DtwMode {
    /// VLN-CE's default: `fastdtw` with radius 1.
    pub const VLNCE: DtwMode = DtwMode::Fast { radius: 1 };
}

/// Metric configuration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MetricsConfig {
    /// Success radius in metres, also nDTW's threshold (default 3.0, VLN-CE's SUCCESS_DISTANCE).
    pub success_distance: f64,
    /// DTW algorithm for nDTW (default [`DtwMode::Exact`]).
    pub dtw_mode: DtwMode,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self {
            success_distance: 3.0,
            dtw_mode: DtwMode::Exact,
        }
    }
}

/// The metrics of one finished episode. Distances in metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// Final geodesic distance to the goal (navigation error); `+inf` when unreachable.
    #[serde(with = "nonfinite")]
    pub distance_to_goal: f64,
    /// 1.0 if STOP was called with `distance_to_goal < success_distance`, else 0.0.
    pub success: f64,
    /// 1.0 if any visited position had d2g `< success_distance`, else 0.0.
    pub oracle_success: f64,
    /// Success weighted by (Euclidean) path length.
    pub spl: f64,
    /// Normalised dynamic time warping against the GT locations, in [0, 1].
    pub ndtw: f64,
    /// `success * ndtw`.
    pub sdtw: f64,
    /// Sum of Euclidean step displacements.
    pub path_length: f64,
    /// Minimum d2g over the episode (the start included); `+inf` when never reachable.
    #[serde(with = "nonfinite")]
    pub oracle_navigation_error: f64,
    /// Number of actions taken, STOP included.
    pub steps_taken: u32,
}

/// Incremental metric computation, fed like habitat's measures.
#[derive(Clone, Debug)]
pub struct MetricsTracker {
    cfg: MetricsConfig,
    gt_locations: Vec<Vec3>,
    d0: f64,
    d2g: f64,
    min_d2g: f64,
    oracle_success: bool,
    previous: Vec3,
    path_length: f64,
    locations: Vec<Vec3>,
    steps: u32,
    stop_called: bool,
}

/// NaN (no answer) counts as unreachable.
fn sanitize(d: f32) -> f64 {
    if d.is_nan() { f64::INFINITY } else { d as f64 }
}

fn euclid(a: Vec3, b: Vec3) -> f64 {
    a.as_dvec3().distance(b.as_dvec3())
}

impl MetricsTracker {
    /// Starts an episode at `start` with the dense GT `gt_locations` (from `{split}_gt.json.gz`)
    /// and the geodesic distance to the goal at reset, `d2g_at_start` (`+inf` if unreachable).
    pub fn new(
        start: Vec3,
        gt_locations: Vec<Vec3>,
        d2g_at_start: f32,
        cfg: MetricsConfig,
    ) -> Self {
        let d0 = sanitize(d2g_at_start);
        Self {
            cfg,
            gt_locations,
            d0,
            d2g: d0,
            min_d2g: d0,
            oracle_success: d0 < cfg.success_distance,
            previous: start,
            path_length: 0.0,
            locations: vec![start],
            steps: 0,
            stop_called: false,
        }
    }

    /// Records one non-STOP action that left the agent at `position`, `d2g` (geodesic, `+inf`
    /// when unreachable) from the goal. Ignored once STOP has been called (the episode is over).
    pub fn step(&mut self, position: Vec3, d2g: f32) {
        if self.stop_called {
            return;
        }
        self.steps += 1;
        self.update(position, sanitize(d2g));
    }

    /// Records the STOP action (the agent does not move; d2g is unchanged). Ignored if STOP was
    /// already called.
    pub fn stop(&mut self) {
        if self.stop_called {
            return;
        }
        self.steps += 1;
        self.stop_called = true;
        let (p, d) = (self.previous, self.d2g);
        self.update(p, d);
    }

    /// Whether STOP has been called.
    pub fn stop_called(&self) -> bool {
        self.stop_called
    }

    /// Actions recorded so far, STOP included.
    pub fn steps_taken(&self) -> u32 {
        self.steps
    }

    /// The current (last supplied) geodesic distance to the goal.
    pub fn distance_to_goal(&self) -> f64 {
        self.d2g
    }

    /// The nDTW trajectory so far: the start, then each position that differed from the last.
    pub fn locations(&self) -> &[Vec3] {
        &self.locations
    }

    fn update(&mut self, position: Vec3, d2g: f64) {
        self.d2g = d2g;
        self.min_d2g = self.min_d2g.min(d2g);
        self.oracle_success |= d2g < self.cfg.success_distance;
        self.path_length += euclid(position, self.previous);
        self.previous = position;
        // VLN-CE compares the positions exactly (`current_position == self.locations[-1]`).
        if self.locations.last() != Some(&position) {
            self.locations.push(position);
        }
    }

    /// The episode's metrics.
    pub fn finish(self) -> EpisodeMetrics {
        let success = self.stop_called && self.d2g < self.cfg.success_distance;
        let success = if success { 1.0 } else { 0.0 };
        let spl = spl(success, self.d0, self.path_length);
        let ndtw = ndtw(
            &self.locations,
            &self.gt_locations,
            self.cfg.success_distance,
            self.cfg.dtw_mode,
        );
        EpisodeMetrics {
            distance_to_goal: self.d2g,
            success,
            oracle_success: if self.oracle_success { 1.0 } else { 0.0 },
            spl,
            ndtw,
            sdtw: success * ndtw,
            path_length: self.path_length,
            oracle_navigation_error: self.min_d2g,
            steps_taken: self.steps,
        }
    }
}

/// SPL = `success * d0 / max(d0, length)`; 0 for a non-finite `d0`, `success` when both are 0.
pub fn spl(success: f64, d0: f64, length: f64) -> f64 {
    if success == 0.0 || !d0.is_finite() {
        return 0.0;
    }
    let denom = d0.max(length);
    if denom <= 0.0 {
        success
    } else {
        success * d0 / denom
    }
}

/// Aggregate (plain means over episodes, as VLN-CE reports them).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MetricsSummary {
    /// Number of episodes aggregated.
    pub episodes: usize,
    /// Mean `distance_to_goal` over the episodes where it is finite (NaN-free: 0 if none).
    pub distance_to_goal: f64,
    /// Episodes whose `distance_to_goal` is infinite (excluded from its mean).
    pub distance_to_goal_infinite: usize,
    /// Mean success rate.
    pub success: f64,
    /// Mean oracle success rate.
    pub oracle_success: f64,
    /// Mean SPL.
    pub spl: f64,
    /// Mean nDTW.
    pub ndtw: f64,
    /// Mean SDTW.
    pub sdtw: f64,
    /// Mean path length.
    pub path_length: f64,
    /// Mean `oracle_navigation_error` over the episodes where it is finite (0 if none).
    pub oracle_navigation_error: f64,
    /// Episodes whose `oracle_navigation_error` is infinite (excluded from its mean).
    pub oracle_navigation_error_infinite: usize,
    /// Mean steps taken.
    pub steps_taken: f64,
}

impl MetricsSummary {
    /// Means over `episodes`. Infinite distances are left out of the distance means and counted
    /// instead; an empty slice gives all zeros.
    pub fn mean(episodes: &[EpisodeMetrics]) -> Self {
        let n = episodes.len();
        if n == 0 {
            return Self::default();
        }
        let mean =
            |f: &dyn Fn(&EpisodeMetrics) -> f64| episodes.iter().map(f).sum::<f64>() / n as f64;
        let finite_mean = |f: &dyn Fn(&EpisodeMetrics) -> f64| {
            let vals: Vec<f64> = episodes.iter().map(f).filter(|v| v.is_finite()).collect();
            let mean = if vals.is_empty() {
                0.0
            } else {
                vals.iter().sum::<f64>() / vals.len() as f64
            };
            (mean, n - vals.len())
        };
        let (ne, ne_inf) = finite_mean(&|m| m.distance_to_goal);
        let (one, one_inf) = finite_mean(&|m| m.oracle_navigation_error);
        Self {
            episodes: n,
            distance_to_goal: ne,
            distance_to_goal_infinite: ne_inf,
            success: mean(&|m| m.success),
            oracle_success: mean(&|m| m.oracle_success),
            spl: mean(&|m| m.spl),
            ndtw: mean(&|m| m.ndtw),
            sdtw: mean(&|m| m.sdtw),
            path_length: mean(&|m| m.path_length),
            oracle_navigation_error: one,
            oracle_navigation_error_infinite: one_inf,
            steps_taken: mean(&|m| m.steps_taken as f64),
        }
    }
}

/// nDTW = exp(−DTW / (len(reference) · threshold)) with 3-D Euclidean point cost; 0 for an empty
/// reference or a non-positive threshold.
pub fn ndtw(path: &[Vec3], reference: &[Vec3], threshold: f64, mode: DtwMode) -> f64 {
    let denom = reference.len() as f64 * threshold;
    if reference.is_empty() || denom.is_nan() || denom <= 0.0 {
        return 0.0;
    }
    let d = dtw(path, reference, mode);
    let v = (-d / denom).exp();
    if v.is_nan() { 0.0 } else { v }
}

/// DTW between two point sequences with 3-D Euclidean point cost (computed in f64, as numpy
/// does). Empty against non-empty is `+inf`; empty against empty is 0.
pub fn dtw(path: &[Vec3], reference: &[Vec3], mode: DtwMode) -> f64 {
    let a: Vec<DVec3> = path.iter().map(|p| p.as_dvec3()).collect();
    let b: Vec<DVec3> = reference.iter().map(|p| p.as_dvec3()).collect();
    let cost = |x: &DVec3, y: &DVec3| x.distance(*y);
    match mode {
        DtwMode::Exact => dtw_with(&a, &b, cost),
        DtwMode::Fast { radius } => fastdtw_with(&a, &b, radius, cost),
    }
}

/// Exact DTW with any point cost (the r4r recurrence: `D[0][0] = 0`, every other border cell
/// `inf`, `D[i][j] = cost(a_i, b_j) + min(D[i−1][j], D[i][j−1], D[i−1][j−1])`), returning
/// `D[n][m]`. Plug in a graph distance to reproduce r4r's nav-graph DTW.
pub fn dtw_with<T, F>(a: &[T], b: &[T], mut cost: F) -> f64
where
    F: FnMut(&T, &T) -> f64,
{
    let m = b.len();
    // prev = row i-1, cur = row i; column 0 is the border.
    let mut prev = vec![f64::INFINITY; m + 1];
    prev[0] = 0.0;
    let mut cur = vec![f64::INFINITY; m + 1];
    for x in a {
        cur[0] = f64::INFINITY;
        for (j, y) in b.iter().enumerate() {
            let best = prev[j + 1].min(cur[j]).min(prev[j]);
            cur[j + 1] = cost(x, y) + best;
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[m]
}

/// A point type that `fastdtw` can coarsen: the average of two points.
pub trait Midpoint: Clone {
    /// `(self + other) / 2`.
    fn midpoint(&self, other: &Self) -> Self;
}

impl Midpoint for f64 {
    fn midpoint(&self, other: &Self) -> Self {
        (self + other) / 2.0
    }
}

impl Midpoint for DVec3 {
    fn midpoint(&self, other: &Self) -> Self {
        (*self + *other) / 2.0
    }
}

impl Midpoint for Vec3 {
    fn midpoint(&self, other: &Self) -> Self {
        (*self + *other) / 2.0
    }
}

/// Approximate DTW: a port of the python `fastdtw` package's `fastdtw(x, y, radius, dist)`
/// (pure-python `fastdtw/fastdtw.py`), returning its distance. Below `radius + 2` points it is
/// exact; otherwise both series are halved by averaging pairs (an odd last point dropped),
/// solved recursively, and the coarse path, grown by `radius` cells and projected to the fine
/// grid, bounds a windowed DTW. Always `>=` the exact DTW. Ties between predecessors are broken
/// as python's `min` does: `(i−1, j)`, then `(i, j−1)`, then `(i−1, j−1)`.
///
/// Where python fails (radius 0 with an odd length leaves the last row out of the window and
/// raises `IndexError`), that recursion level is solved exactly instead.
pub fn fastdtw_with<T, F>(a: &[T], b: &[T], radius: usize, mut cost: F) -> f64
where
    T: Midpoint,
    F: FnMut(&T, &T) -> f64,
{
    if a.is_empty() || b.is_empty() {
        return if a.len() == b.len() {
            0.0
        } else {
            f64::INFINITY
        };
    }
    fastdtw_rec(a, b, radius, &mut cost).0
}

/// One row of a DTW window: the columns `lo..=hi` (empty when `lo > hi`).
#[derive(Clone, Copy, Debug)]
struct Row {
    lo: usize,
    hi: usize,
}

type Path = Vec<(usize, usize)>;

fn fastdtw_rec<T, F>(x: &[T], y: &[T], radius: usize, cost: &mut F) -> (f64, Path)
where
    T: Midpoint,
    F: FnMut(&T, &T) -> f64,
{
    let min_time_size = radius + 2;
    if x.len() < min_time_size || y.len() < min_time_size {
        let full = vec![
            Row {
                lo: 0,
                hi: y.len() - 1,
            };
            x.len()
        ];
        return windowed_dtw(x, y, &full, cost);
    }
    let xs = reduce_by_half(x);
    let ys = reduce_by_half(y);
    let (_, path) = fastdtw_rec(&xs, &ys, radius, cost);
    let window = expand_window(&path, x.len(), y.len(), radius);
    let (total, path) = windowed_dtw(x, y, &window, cost);
    if total.is_finite() {
        return (total, path);
    }
    // The window does not reach the last cell: python fails here (with radius 0 and an odd
    // length, `D[n, m]` is the `(inf,)` default and backtracking raises IndexError). Solve this
    // level exactly instead.
    let full = vec![
        Row {
            lo: 0,
            hi: y.len() - 1,
        };
        x.len()
    ];
    windowed_dtw(x, y, &full, cost)
}

fn reduce_by_half<T: Midpoint>(x: &[T]) -> Vec<T> {
    x.chunks_exact(2).map(|p| p[0].midpoint(&p[1])).collect()
}

/// `__expand_window`: the coarse path grown by `radius` in all 8 directions, each cell split in
/// four, then scanned row by row keeping the first contiguous run at or after the previous
/// row's first column.
fn expand_window(path: &[(usize, usize)], len_x: usize, len_y: usize, radius: usize) -> Vec<Row> {
    let r = radius as i64;
    let mut grown: HashSet<(i64, i64)> = HashSet::new();
    for &(i, j) in path {
        let (i, j) = (i as i64, j as i64);
        for a in -r..=r {
            for b in -r..=r {
                grown.insert((i + a, j + b));
            }
        }
    }
    let mut fine: HashSet<(i64, i64)> = HashSet::with_capacity(grown.len() * 4);
    for &(i, j) in &grown {
        for (a, b) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
            fine.insert((i * 2 + a, j * 2 + b));
        }
    }
    let mut rows = Vec::with_capacity(len_x);
    let mut start_j = 0usize;
    for i in 0..len_x {
        let mut lo = None;
        let mut hi = 0;
        for j in start_j..len_y {
            if fine.contains(&(i as i64, j as i64)) {
                if lo.is_none() {
                    lo = Some(j);
                }
                hi = j;
            } else if lo.is_some() {
                break;
            }
        }
        match lo {
            Some(lo) => {
                rows.push(Row { lo, hi });
                start_j = lo;
            }
            // Python would fail here (`range(None, ...)`); it cannot happen for paths that
            // fastdtw produces. Keep an empty row.
            None => rows.push(Row { lo: 1, hi: 0 }),
        }
    }
    rows
}

/// `__dtw` on a row window: returns the distance and the warping path (0-based cells).
fn windowed_dtw<T, F>(x: &[T], y: &[T], window: &[Row], cost: &mut F) -> (f64, Path)
where
    F: FnMut(&T, &T) -> f64,
{
    // d[i] holds the cells of window row i: (accumulated cost, predecessor in D coordinates).
    let mut d: Vec<Vec<(f64, usize, usize)>> = Vec::with_capacity(window.len());
    // D coordinates are 1-based cells with the (0, 0) origin; anything outside is inf.
    let get = |d: &Vec<Vec<(f64, usize, usize)>>, di: usize, dj: usize| -> f64 {
        if di == 0 || dj == 0 {
            return if di == 0 && dj == 0 {
                0.0
            } else {
                f64::INFINITY
            };
        }
        let (row, j) = (di - 1, dj - 1);
        match (window.get(row), d.get(row)) {
            (Some(w), Some(cells)) if w.lo <= j && j <= w.hi => cells[j - w.lo].0,
            _ => f64::INFINITY,
        }
    };
    for (i, w) in window.iter().enumerate() {
        let mut cells: Vec<(f64, usize, usize)> =
            Vec::with_capacity((w.hi + 1).saturating_sub(w.lo));
        for (j, yj) in y.iter().enumerate().take(w.hi + 1).skip(w.lo) {
            let dt = cost(&x[i], yj);
            let (di, dj) = (i + 1, j + 1);
            let up = get(&d, di - 1, dj);
            // The left neighbour, if in the window, is the last cell of the row being built.
            let left = if j > w.lo {
                cells.last().map_or(f64::INFINITY, |c| c.0)
            } else {
                f64::INFINITY
            };
            let diag = get(&d, di - 1, dj - 1);
            let mut best = (up + dt, di - 1, dj);
            if left + dt < best.0 {
                best = (left + dt, di, dj - 1);
            }
            if diag + dt < best.0 {
                best = (diag + dt, di - 1, dj - 1);
            }
            cells.push(best);
        }
        d.push(cells);
    }
    let (len_x, len_y) = (x.len(), y.len());
    let total = get(&d, len_x, len_y);
    let mut path = Vec::new();
    let (mut i, mut j) = (len_x, len_y);
    while !(i == 0 && j == 0) {
        path.push((i - 1, j - 1));
        let (row, col) = (i - 1, j - 1);
        let next = match (window.get(row), d.get(row)) {
            (Some(w), Some(cells)) if w.lo <= col && col <= w.hi && col - w.lo < cells.len() => {
                let c = cells[col - w.lo];
                (c.1, c.2)
            }
            _ => break,
        };
        if (next.0 == 0) != (next.1 == 0) {
            // Walked onto the inf border; python would fail here. Stop.
            break;
        }
        (i, j) = next;
    }
    path.reverse();
    (total, path)
}

/// Serde for f64 fields that may be non-finite: JSON has no infinity, so non-finite values are
/// written as the strings `"Infinity"`, `"-Infinity"`, `"NaN"` (python's spellings); reading
/// accepts numbers, those strings, and `null` (as `+inf`, what serde_json writes for inf).
mod nonfinite {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else if v.is_nan() {
            s.serialize_str("NaN")
        } else if *v > 0.0 {
            s.serialize_str("Infinity")
        } else {
            s.serialize_str("-Infinity")
        }
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Repr {
        Num(f64),
        Str(String),
        Null(()),
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        match Option::<Repr>::deserialize(d)? {
            Some(Repr::Num(v)) => Ok(v),
            None | Some(Repr::Null(())) => Ok(f64::INFINITY),
            Some(Repr::Str(s)) => match s.as_str() {
                "Infinity" | "inf" | "+inf" => Ok(f64::INFINITY),
                "-Infinity" | "-inf" => Ok(f64::NEG_INFINITY),
                "NaN" | "nan" => Ok(f64::NAN),
                other => Err(serde::de::Error::custom(format!(
                    "expected a number or \"Infinity\", got {other:?}"
                ))),
            },
        }
    }
}

#[cfg(test)]
mod tests;
