//! Geodesic distances and shortest paths on the navmesh, habitat's `PathFinder` in spirit.
//!
//! Per goal, a distance field over all navigable cells is computed once with Dijkstra on a
//! 16-neighbour stencil (axis, diagonal and knight moves; 8 neighbours overestimate by ~4%) and
//! cached. A query then follows the field's parent links from the start cell to the goal and
//! pulls the cell path taut with line-of-sight checks, so the reported distance is the length of
//! the returned any-angle path (matching Detour's `findStraightPath` length semantics). The raw
//! field value stays available as a cheap O(1) estimate (`DistanceField::approx`).

use std::collections::BinaryHeap;
use std::sync::{Arc, Mutex};

use glam::Vec3;

use crate::navmesh::{NONE, NavMesh};

/// Knight moves as (axis direction, diagonal direction) pairs whose sum is the offset; a move is
/// allowed only when both orders of the two steps reach the same cell.
const KNIGHTS: [(usize, usize); 8] = [
    (0, 1),
    (2, 1),
    (2, 3),
    (4, 3),
    (4, 5),
    (6, 5),
    (6, 7),
    (0, 7),
];

/// Which moves Dijkstra may take between cells.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stencil {
    /// Axis and diagonal neighbours only (overestimates any-angle distances by ~4%; kept to
    /// measure that).
    Eight,
    /// Axis, diagonal and knight moves (the default).
    Sixteen,
}

/// Shortest distances from every navigable cell to one goal.
#[derive(Debug)]
pub struct DistanceField {
    goal: Vec3,
    goal_cell: u32,
    dist: Vec<f32>,
    parent: Vec<u32>,
}

impl DistanceField {
    /// Dijkstra from `goal` (already snapped onto cell `goal_cell`) over the 16-neighbour stencil.
    pub fn compute(nav: &NavMesh, goal: Vec3, goal_cell: u32) -> Self {
        Self::compute_with(nav, goal, goal_cell, Stencil::Sixteen)
    }

    /// Dijkstra from `goal` over the given stencil.
    pub fn compute_with(nav: &NavMesh, goal: Vec3, goal_cell: u32, stencil: Stencil) -> Self {
        let n = nav.num_cells();
        let mut dist = vec![f32::INFINITY; n];
        let mut parent = vec![NONE; n];
        let mut heap = BinaryHeap::new();
        dist[goal_cell as usize] = goal.distance(nav.cell_center(goal_cell));
        heap.push(std::cmp::Reverse((
            dist[goal_cell as usize].to_bits(),
            goal_cell,
        )));
        while let Some(std::cmp::Reverse((bits, s))) = heap.pop() {
            let d0 = f32::from_bits(bits);
            if d0 > dist[s as usize] {
                continue;
            }
            let ps = nav.cell_center(s);
            let mut relax = |t: u32| {
                if t == NONE {
                    return;
                }
                let nd = d0 + ps.distance(nav.cell_center(t));
                if nd < dist[t as usize] {
                    dist[t as usize] = nd;
                    parent[t as usize] = s;
                    heap.push(std::cmp::Reverse((nd.to_bits(), t)));
                }
            };
            for d in 0..8 {
                relax(nav.neighbor(s, d));
            }
            if stencil == Stencil::Sixteen {
                for (a, d) in KNIGHTS {
                    relax(knight(nav, s, a, d));
                }
            }
        }
        Self {
            goal,
            goal_cell,
            dist,
            parent,
        }
    }

    /// The (snapped) goal point.
    pub fn goal(&self) -> Vec3 {
        self.goal
    }

    /// The 16-neighbour grid distance from cell `s` to the goal (infinite when unreachable).
    #[inline]
    pub fn cell_distance(&self, s: u32) -> f32 {
        self.dist[s as usize]
    }

    /// O(1) estimate of the geodesic distance from `p`: the best of its cell and the cell's
    /// neighbours, each as grid distance plus the straight offset to its centre; infinite off
    /// the navmesh or when unreachable.
    pub fn approx(&self, nav: &NavMesh, p: Vec3) -> f32 {
        let Some(s) = nav.locate(p, 0.5) else {
            return f32::INFINITY;
        };
        (0..8)
            .map(|d| nav.neighbor(s, d))
            .chain(std::iter::once(s))
            .filter(|&t| t != NONE)
            .map(|t| self.dist[t as usize] + p.distance(nav.cell_center(t)))
            .fold(f32::INFINITY, f32::min)
    }

    /// Heap bytes held.
    pub fn byte_size(&self) -> usize {
        self.dist.len() * 8
    }
}

/// The cell a knight move `a + d` reaches from `s`, or [`NONE`].
#[inline]
fn knight(nav: &NavMesh, s: u32, a: usize, d: usize) -> u32 {
    let (sa, sd) = (nav.neighbor(s, a), nav.neighbor(s, d));
    if sa == NONE || sd == NONE {
        return NONE;
    }
    let (x, y) = (nav.neighbor(sa, d), nav.neighbor(sd, a));
    if x != NONE && x == y { x } else { NONE }
}

/// A shortest path: its corner points (start and goal included) and their summed length.
#[derive(Clone, Debug, PartialEq)]
pub struct ShortestPath {
    /// Corners of the taut path, from the start to the goal, on the walkable surface.
    pub points: Vec<Vec3>,
    /// Sum of the 3-D segment lengths.
    pub length: f32,
}

/// Geodesic queries over a navmesh with a cache of per-goal distance fields.
pub struct PathFinder {
    nav: NavMesh,
    /// Per cell, bit `k` set when corner `k` of [`CORNERS`] is a reflex corner of the navigable
    /// area (where taut paths turn).
    reflex: Vec<u8>,
    cache: Mutex<FieldCache>,
}

/// Least-recently-used distance fields keyed by the exact goal position.
struct FieldCache {
    capacity: usize,
    entries: Vec<([u32; 3], Arc<DistanceField>)>,
    hits: u64,
    misses: u64,
}

/// Hit and miss counts of the distance-field cache.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FieldCacheStats {
    /// Queries answered from a cached field.
    pub hits: u64,
    /// Fields computed.
    pub misses: u64,
}

impl PathFinder {
    /// Wraps a navmesh, caching up to `cached_fields` distance fields.
    pub fn new(nav: NavMesh, cached_fields: usize) -> Self {
        let cache = FieldCache {
            capacity: cached_fields.max(1),
            entries: Vec::new(),
            hits: 0,
            misses: 0,
        };
        let reflex = (0..nav.num_cells() as u32)
            .map(|t| {
                (0..4).fold(0u8, |bits, k| {
                    bits | (u8::from(reflex_into(&nav, t, k).is_some()) << k)
                })
            })
            .collect();
        Self {
            nav,
            reflex,
            cache: Mutex::new(cache),
        }
    }

    /// The navmesh.
    pub fn navmesh(&self) -> &NavMesh {
        &self.nav
    }

    /// Cache counters.
    pub fn cache_stats(&self) -> FieldCacheStats {
        let c = self.cache.lock().expect("field cache poisoned");
        FieldCacheStats {
            hits: c.hits,
            misses: c.misses,
        }
    }

    /// The distance field to `goal` (snapped onto the navmesh), computed or from the cache;
    /// `None` when no navigable point lies within habitat's snapping extents.
    pub fn field(&self, goal: Vec3) -> Option<Arc<DistanceField>> {
        let key = [goal.x.to_bits(), goal.y.to_bits(), goal.z.to_bits()];
        {
            let mut c = self.cache.lock().expect("field cache poisoned");
            if let Some(i) = c.entries.iter().position(|(k, _)| *k == key) {
                let e = c.entries.remove(i);
                let f = e.1.clone();
                c.entries.push(e);
                c.hits += 1;
                return Some(f);
            }
        }
        let cell = self.nav.snap_cell(goal)?;
        let snapped = self.snap_in_cell(goal, cell);
        let field = Arc::new(DistanceField::compute(&self.nav, snapped, cell));
        let mut c = self.cache.lock().expect("field cache poisoned");
        c.misses += 1;
        if c.entries.len() >= c.capacity {
            c.entries.remove(0);
        }
        c.entries.push((key, field.clone()));
        Some(field)
    }

    /// `p` moved onto cell `s`'s surface when it lies above it, else the cell centre.
    fn snap_in_cell(&self, p: Vec3, s: u32) -> Vec3 {
        if self.nav.cell_column(s) == self.nav.column_of(p) {
            Vec3::new(p.x, self.nav.cell_y(s), p.z)
        } else {
            self.nav.cell_center(s)
        }
    }

    /// Geodesic distance from `a` to `b`; infinite when either is off the navmesh or no path
    /// joins them.
    pub fn geodesic_distance(&self, a: Vec3, b: Vec3) -> f32 {
        self.shortest_path(a, b).map_or(f32::INFINITY, |p| p.length)
    }

    /// Distance from `a` to the nearest of `goals` (habitat's `MultiGoalShortestPath`).
    pub fn geodesic_distance_multi(&self, a: Vec3, goals: &[Vec3]) -> f32 {
        goals
            .iter()
            .map(|&g| self.geodesic_distance(a, g))
            .fold(f32::INFINITY, f32::min)
    }

    /// The taut shortest path from `a` to `b`, or `None` when there is none.
    pub fn shortest_path(&self, a: Vec3, b: Vec3) -> Option<ShortestPath> {
        let field = self.field(b)?;
        self.path_on_field(&field, a)
    }

    /// The taut shortest path from `a` to the goal of `field`.
    pub fn path_on_field(&self, field: &DistanceField, a: Vec3) -> Option<ShortestPath> {
        let nav = &self.nav;
        let sa = nav.locate(a, 0.5).or_else(|| nav.snap_cell(a))?;
        if !field.cell_distance(sa).is_finite() {
            return None;
        }
        let start = self.snap_in_cell(a, sa);
        // The cell chain to the goal, as (cell, point) pairs; the goal ends it.
        let mut chain = vec![(sa, start)];
        let mut s = sa;
        while s != field.goal_cell {
            s = field.parent[s as usize];
            if s == NONE {
                return None;
            }
            chain.push((s, nav.cell_center(s)));
        }
        chain.push((field.goal_cell, field.goal));
        let mut corners = string_pull(nav, &chain);
        if corners.len() > 2 {
            let turns = self.reflex_along(&chain);
            tighten(nav, &mut corners, &turns);
        }
        let points: Vec<Vec3> = corners.into_iter().map(|c| c.p).collect();
        let length = points.windows(2).map(|w| w[0].distance(w[1])).sum();
        Some(ShortestPath { points, length })
    }
}

/// A corner of a path: where it lies on the cell chain, its cell and point; for a reflex
/// corner of the navigable area, also the diagonal `(x, z)` pointing into the missing cell.
#[derive(Clone, Copy, Debug)]
struct Corner {
    at: usize,
    cell: u32,
    p: Vec3,
    into: (f32, f32),
}

/// Greedy funnel-free string pulling: from each corner, skip ahead along the chain while the
/// straight segment stays on the navmesh; the last visible point becomes the next corner.
fn string_pull(nav: &NavMesh, chain: &[(u32, Vec3)]) -> Vec<Corner> {
    let corner = |at: usize| Corner {
        at,
        cell: chain[at].0,
        p: chain[at].1,
        into: (0.0, 0.0),
    };
    let mut out = vec![corner(0)];
    let mut anchor = 0;
    let mut i = 1;
    while i + 1 < chain.len() {
        let (cell, p) = chain[anchor];
        let (target_cell, q) = chain[i + 1];
        if nav.walk_line(cell, p, q) == Some(target_cell) {
            i += 1;
        } else {
            out.push(corner(i));
            anchor = i;
            i += 1;
        }
    }
    let last = chain.len() - 1;
    if out.last().map(|c| c.p) != Some(chain[last].1) || out.len() == 1 {
        out.push(corner(last));
    }
    out
}

/// A cell's corners as (x sign, z sign, x direction, z direction), directions indexing `DIRS`.
const CORNERS: [(f32, f32, usize, usize); 4] = [
    (1.0, 1.0, 0, 2),
    (-1.0, 1.0, 4, 2),
    (-1.0, -1.0, 4, 6),
    (1.0, -1.0, 0, 6),
];

/// How far inside its cell a tightened corner stays (in cells): the navmesh's own line of
/// sight then decides, with no segment ending exactly on a cell boundary.
const CORNER_INSET: f32 = 0.01;

/// Passes of [`tighten`] at most; a path settles in two or three.
const TIGHTEN_PASSES: usize = 6;

/// Two reflex corners replace one path corner only when this close (in cells): the two ends
/// of an eroded (chamfered) obstacle corner.
const PAIR_SPAN: f32 = 4.0;

/// Whether corner `k` of cell `t` is a reflex corner of the navigable area: exactly one of the
/// three other cells round it is missing (or not linked). Its diagonal into that cell if so.
fn reflex_into(nav: &NavMesh, t: u32, k: usize) -> Option<(f32, f32)> {
    let (sx, sz, dx, dz) = CORNERS[k];
    let (x, z) = (nav.neighbor(t, dx), nav.neighbor(t, dz));
    let diagonal =
        (x != NONE && nav.neighbor(x, dz) != NONE) || (z != NONE && nav.neighbor(z, dx) != NONE);
    match (x == NONE, z == NONE, !diagonal) {
        (true, false, false) => Some((sx, -sz)),
        (false, true, false) => Some((-sx, sz)),
        (false, false, true) => Some((sx, sz)),
        _ => None,
    }
}

/// Whether a path `a → v → b` turns round the missing cell at reflex corner `v` (inside the
/// angle it makes): only such turns are ever taut.
fn wraps(a: Vec3, v: &Corner, b: Vec3) -> bool {
    let cross = |u: (f32, f32), w: (f32, f32)| u.0 * w.1 - u.1 * w.0;
    let (va, vb) = ((a.x - v.p.x, a.z - v.p.z), (b.x - v.p.x, b.z - v.p.z));
    let turn = cross(va, vb);
    turn != 0.0
        && cross(va, v.into).signum() == turn.signum()
        && cross(v.into, vb).signum() == turn.signum()
}

impl PathFinder {
    /// The reflex corners of the chain's cells and their neighbours, as candidate turning
    /// points `(chain index, cell, point)` in chain order, each once.
    fn reflex_along(&self, chain: &[(u32, Vec3)]) -> Vec<Corner> {
        let nav = &self.nav;
        let h = (0.5 - CORNER_INSET) * nav.settings().cell_size;
        // (cell, corner, chain index), first sighting kept.
        let mut found: Vec<(u32, usize, usize)> = Vec::new();
        for (at, &(s, _)) in chain.iter().enumerate() {
            for t in std::iter::once(s).chain((0..8).map(|d| nav.neighbor(s, d))) {
                if t == NONE {
                    continue;
                }
                let bits = self.reflex[t as usize];
                for k in (0..4).filter(|k| bits & (1 << k) != 0) {
                    found.push((t, k, at));
                }
            }
        }
        found.sort_unstable();
        found.dedup_by_key(|f| (f.0, f.1));
        found.sort_unstable_by_key(|f| (f.2, f.0, f.1));
        found
            .into_iter()
            .map(|(t, k, at)| {
                let (sx, sz, _, _) = CORNERS[k];
                let c = nav.cell_center(t);
                Corner {
                    at,
                    cell: t,
                    p: Vec3::new(c.x + sx * h, c.y, c.z + sz * h),
                    into: reflex_into(nav, t, k).expect("flagged reflex"),
                }
            })
            .collect()
    }
}

/// The second taut pass. String pulling turns at cell centres, half a cell inside the corners
/// of the navigable area that the path really wraps, and sometimes at a chain cell well past
/// the corner that blocks; that made paths 0.56% long on average on our apartments, 2.2% at the
/// 99th percentile (BENCHMARKS.md, "Geodesic fidelity"). Here each interior corner is replaced
/// by the shortest visible one or two of the reflex corners `turns` found along the chain
/// between its neighbours, and corners whose neighbours see each other are dropped, until
/// nothing changes. Start and goal stay, and every segment still passes `walk_line`, so the
/// path stays on the navmesh and its length an upper bound.
fn tighten(nav: &NavMesh, pts: &mut Vec<Corner>, turns: &[Corner]) {
    let span = PAIR_SPAN * nav.settings().cell_size;
    let sees = |a: &Corner, b: &Corner| nav.walk_line(a.cell, a.p, b.p) == Some(b.cell);
    // Candidate replacements: cost, then one or two corners.
    let mut cands: Vec<(f32, Corner, Option<Corner>)> = Vec::new();
    // Corners to (re)consider: all at first, then those next to a change. Visiting them in
    // passes keeps the result independent of how a change ripples.
    let mut dirty = vec![true; pts.len()];
    for _ in 0..TIGHTEN_PASSES {
        if !dirty.contains(&true) {
            break;
        }
        let mut i = 1;
        while i + 1 < pts.len() {
            if !dirty[i] {
                i += 1;
                continue;
            }
            dirty[i] = false;
            let (a, b) = (pts[i - 1], pts[i + 1]);
            if sees(&a, &b) {
                pts.remove(i);
                dirty.remove(i);
                dirty[i - 1] = true;
                dirty[i] = true;
                continue;
            }
            let current = a.p.distance(pts[i].p) + pts[i].p.distance(b.p);
            let lo = turns.partition_point(|t| t.at < a.at);
            let hi = turns.partition_point(|t| t.at <= b.at);
            let near = &turns[lo..hi];
            cands.clear();
            for (j, q) in near.iter().enumerate() {
                let to_q = a.p.distance(q.p);
                let cost = to_q + q.p.distance(b.p);
                if cost < current - 1e-6 && wraps(a.p, q, b.p) {
                    cands.push((cost, *q, None));
                }
                for r in &near[j + 1..] {
                    let qr = q.p.distance(r.p);
                    if qr > span {
                        continue;
                    }
                    let cost = to_q + qr + r.p.distance(b.p);
                    if cost < current - 1e-6 && wraps(a.p, q, r.p) && wraps(q.p, r, b.p) {
                        cands.push((cost, *q, Some(*r)));
                    }
                }
            }
            cands.sort_by(|x, y| x.0.total_cmp(&y.0));
            let found = cands.iter().find(|(_, q, r)| match r {
                None => sees(&a, q) && sees(q, &b),
                Some(r) => sees(q, r) && sees(&a, q) && sees(r, &b),
            });
            if let Some(&(_, q, r)) = found {
                pts[i] = q;
                dirty[i - 1] = true;
                dirty[i + 1] = true;
                if let Some(r) = r {
                    pts.insert(i + 1, r);
                    dirty.insert(i + 1, true);
                }
            }
            i += 1;
        }
    }
}

/// The column offset of a knight move (tests check the decomposition covers all eight).
#[cfg(test)]
fn knight_offset(a: usize, d: usize) -> glam::IVec2 {
    crate::navmesh::DIRS[a] + crate::navmesh::DIRS[d]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::two_rooms;
    use crate::navmesh::NavMeshSettings;

    fn finder() -> PathFinder {
        PathFinder::new(
            NavMesh::build(&two_rooms(), &NavMeshSettings::default()).unwrap(),
            8,
        )
    }

    #[test]
    fn knights_are_the_eight_distinct_offsets() {
        let mut offs: Vec<_> = KNIGHTS.iter().map(|&(a, d)| knight_offset(a, d)).collect();
        offs.sort_by_key(|o| (o.x, o.y));
        offs.dedup();
        assert_eq!(offs.len(), 8);
        assert!(offs.iter().all(|o| o.x.abs() + o.y.abs() == 3));
    }

    #[test]
    fn straight_line_distance_is_euclidean() {
        let pf = finder();
        let (a, b) = (Vec3::new(1.0, 0.0, 2.0), Vec3::new(7.0, 0.0, 2.0));
        let d = pf.geodesic_distance(a, b);
        assert!((d - 6.0).abs() < 1e-4, "{d}");
    }

    #[test]
    fn path_around_the_wall_goes_through_the_door() {
        let pf = finder();
        let (a, b) = (Vec3::new(2.0, 0.0, 0.5), Vec3::new(6.0, 0.0, 0.5));
        let p = pf.shortest_path(a, b).unwrap();
        // A lower bound: through the door corner (4, 1.5) widened by the agent radius; the
        // wall's thickness and the cell size add a little.
        let via = Vec3::new(4.0, 0.0, 1.6);
        let bound = a.distance(via) + via.distance(b);
        assert!(
            p.length >= bound && p.length < bound * 1.04,
            "{} vs {bound}",
            p.length
        );
        assert!(p.points.iter().all(|q| pf.navmesh().is_navigable(*q)));
        // The field's grid estimate is close to, and not below, the taut length.
        let f = pf.field(b).unwrap();
        let approx = f.approx(pf.navmesh(), a);
        assert!(
            approx >= p.length - 1e-3 && approx < p.length * 1.03,
            "{approx} vs {}",
            p.length
        );
    }

    #[test]
    fn unreachable_is_infinite_and_cache_counts() {
        let pf = finder();
        let box_top = Vec3::new(6.3, 0.8, 1.3);
        assert_eq!(
            pf.geodesic_distance(Vec3::new(1.0, 0.0, 1.0), box_top),
            f32::INFINITY
        );
        assert_eq!(
            pf.geodesic_distance(Vec3::new(1.0, 0.0, 1.0), Vec3::new(50.0, 0.0, 0.0)),
            f32::INFINITY
        );
        let g = Vec3::new(7.0, 0.0, 3.0);
        pf.geodesic_distance(Vec3::new(1.0, 0.0, 1.0), g);
        pf.geodesic_distance(Vec3::new(2.0, 0.0, 1.0), g);
        let st = pf.cache_stats();
        assert!(st.hits >= 1, "{st:?}");
        let multi =
            pf.geodesic_distance_multi(Vec3::new(1.0, 0.0, 2.0), &[g, Vec3::new(2.0, 0.0, 2.0)]);
        assert!((multi - 1.0).abs() < 1e-4);
    }
}
