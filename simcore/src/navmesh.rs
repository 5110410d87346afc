//! Navigable space computed from a scene's geometry, with habitat's navmesh defaults.
//!
//! The representation is Recast's first stages without the polygon mesh: triangles are
//! rasterised into a heightfield of solid vertical spans per 5 cm column (so real multi-storey
//! scans work as well as our apartments), a span top is walkable when its triangle's slope is at
//! most 45° and the clearance above it is at least the agent's height, neighbouring walkable
//! surfaces connect when their height difference is at most the max climb, and the result is
//! eroded by the agent radius. Each surviving span is a navigable cell; cells keep links to
//! their 8 neighbours. Geodesics (`geodesic.rs`) and motion (`motion.rs`) work on these cells.
//!
//! Like Recast, we trust triangle winding for "upward facing" and rely on closed geometry:
//! a box without a top face is hollow to this code.
//!
//! **Floors.** A real mesh has walkable surfaces no agent should start on: the top of a closed
//! ceiling (modelled rooms and some scans are closed boxes, so the roof is walkable and often
//! the largest island), furniture tops, shelves. Islands (connected components) are therefore
//! classified, and random points, episode sampling and top-down maps use the floors only:
//! 1. an island is a floor candidate when its radius (largest horizontal distance of a cell
//!    from the island's centroid) is at least [`ISLAND_RADIUS_LIMIT`] = 1.5 m — habitat-lab's
//!    limit for episode starts (`island_radius`), which drops furniture tops and ledges;
//! 2. an island is *covered* when at least half its cells have solid geometry somewhere above
//!    them. If any candidate is covered the mesh is closed, and only covered candidates are
//!    floors (roofs and ceiling tops have nothing above); on an open mesh (no ceilings) every
//!    candidate is a floor;
//! 3. if no island passes 1, the largest island is the only floor.
//!
//! [`NavMesh::main_island`] is the largest floor (where episodes are sampled: start and goal
//! must be connected); [`NavMesh::floor_islands`] lists them all (multi-storey maps).
//! Measured on the closed and open fixtures in `navmesh/tests`; an outdoor patio that is its
//! own island in a closed scan is, by rule 2, not a floor.

use glam::{IVec2, Vec2, Vec3};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::scene::Scene;

/// Navmesh parameters; defaults are habitat-sim's `NavMeshSettings::setDefaults`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NavMeshSettings {
    /// Horizontal cell size in metres (default 0.05).
    pub cell_size: f32,
    /// Agent height: the clearance a walkable cell needs (default 1.5).
    pub agent_height: f32,
    /// Agent radius: how far the agent's centre stays from obstacles (default 0.1).
    pub agent_radius: f32,
    /// Highest step between neighbouring cells (default 0.2).
    pub max_climb: f32,
    /// Steepest walkable slope in degrees (default 45).
    pub max_slope_deg: f32,
}

impl Default for NavMeshSettings {
    fn default() -> Self {
        Self {
            cell_size: 0.05,
            agent_height: 1.5,
            agent_radius: 0.1,
            max_climb: 0.2,
            max_slope_deg: 45.0,
        }
    }
}

impl NavMeshSettings {
    /// Lists every out-of-range field.
    pub fn validate(&self) -> std::result::Result<(), Vec<String>> {
        let mut p = Vec::new();
        if !(0.005..=0.5).contains(&self.cell_size) {
            p.push(format!(
                "cell_size {} is outside [0.005, 0.5]",
                self.cell_size
            ));
        }
        if self.agent_height.is_nan() || self.agent_height <= 0.0 {
            p.push(format!(
                "agent_height {} must be positive",
                self.agent_height
            ));
        }
        if self.agent_radius.is_nan() || self.agent_radius < 0.0 {
            p.push(format!(
                "agent_radius {} must be non-negative",
                self.agent_radius
            ));
        }
        if self.max_climb.is_nan() || self.max_climb < 0.0 {
            p.push(format!("max_climb {} must be non-negative", self.max_climb));
        }
        if !(0.0..90.0).contains(&self.max_slope_deg) {
            p.push(format!(
                "max_slope_deg {} is outside [0, 90)",
                self.max_slope_deg
            ));
        }
        if p.is_empty() { Ok(()) } else { Err(p) }
    }
}

/// No neighbour in that direction.
pub const NONE: u32 = u32::MAX;

/// Smallest island radius that counts as a floor (habitat-lab's `ISLAND_RADIUS_LIMIT`, m).
pub const ISLAND_RADIUS_LIMIT: f32 = 1.5;

/// What is known of one island (connected component of cells).
#[derive(Clone, Debug, PartialEq)]
pub struct IslandInfo {
    /// Number of cells.
    pub cells: u32,
    /// Largest horizontal distance of a cell centre from the island's centroid (m).
    pub radius: f32,
    /// Share of its cells with solid geometry above them.
    pub covered: f32,
    /// Mean surface height (m).
    pub mean_y: f32,
    /// Whether it is a floor by the rules in the module docs.
    pub floor: bool,
}

/// Column offsets of the 8 neighbour directions, counter-clockwise from +X: E, NE, N, NW, W, SW,
/// S, SE (with "north" = +Z). Even directions are axis-aligned, odd ones diagonal.
pub const DIRS: [IVec2; 8] = [
    IVec2::new(1, 0),
    IVec2::new(1, 1),
    IVec2::new(0, 1),
    IVec2::new(-1, 1),
    IVec2::new(-1, 0),
    IVec2::new(-1, -1),
    IVec2::new(0, -1),
    IVec2::new(1, -1),
];

/// A solid interval of one column during rasterisation.
#[derive(Clone, Copy, Debug)]
struct RawSpan {
    bottom: f32,
    top: f32,
    walkable: bool,
}

/// The navigable cells of a scene.
#[derive(Clone, Debug)]
pub struct NavMesh {
    settings: NavMeshSettings,
    origin: Vec2,
    nx: i32,
    nz: i32,
    /// Spans of column `c` are `col_start[c]..col_start[c + 1]`, ordered by height.
    col_start: Vec<u32>,
    span_y: Vec<f32>,
    span_col: Vec<u32>,
    links: Vec<[u32; 8]>,
    /// Whether solid geometry lies above each cell (for the floor rule).
    covered: Vec<bool>,
    island: Vec<u32>,
    island_size: Vec<u32>,
    largest_island: u32,
    islands: Vec<IslandInfo>,
    main_island: u32,
}

impl NavMesh {
    /// Computes the navigable cells of `scene`. Fails when no cell is navigable.
    pub fn build(scene: &Scene, settings: &NavMeshSettings) -> Result<Self> {
        settings.validate().map_err(|problems| Error::BadConfig {
            origin: "navmesh settings".into(),
            problems,
        })?;
        let (lo, hi) = scene.mesh.bounds().ok_or_else(|| Error::Unnavigable {
            scene: scene.id.clone(),
            problem: "empty mesh".into(),
        })?;
        let cs = settings.cell_size;
        let origin = Vec2::new(lo.x - cs, lo.z - cs);
        let nx = ((hi.x - origin.x) / cs).ceil() as i32 + 2;
        let nz = ((hi.z - origin.y) / cs).ceil() as i32 + 2;
        if (nx as i64) * (nz as i64) > 64_000_000 {
            return Err(Error::Unnavigable {
                scene: scene.id.clone(),
                problem: format!(
                    "{nx}×{nz} navmesh columns at cell size {cs} m is too large (is the mesh in metres?)"
                ),
            });
        }
        let columns = rasterize(scene, settings, origin, nx, nz);
        let mut nav = Self::from_surfaces(settings.clone(), origin, nx, nz, &columns);
        nav.erode();
        if nav.span_y.is_empty() {
            return Err(Error::Unnavigable {
                scene: scene.id.clone(),
                problem: "no walkable surface with enough clearance for the agent".into(),
            });
        }
        Ok(nav)
    }

    /// Builds cells from the walkable tops of each column's solid spans.
    fn from_surfaces(
        settings: NavMeshSettings,
        origin: Vec2,
        nx: i32,
        nz: i32,
        columns: &[Vec<RawSpan>],
    ) -> Self {
        let mut col_start = Vec::with_capacity(columns.len() + 1);
        let mut span_y = Vec::new();
        let mut span_col = Vec::new();
        let mut covered = Vec::new();
        for (c, spans) in columns.iter().enumerate() {
            col_start.push(span_y.len() as u32);
            for (i, s) in spans.iter().enumerate() {
                let ceiling = spans.get(i + 1).map_or(f32::INFINITY, |n| n.bottom);
                if s.walkable && ceiling - s.top >= settings.agent_height {
                    span_y.push(s.top);
                    span_col.push(c as u32);
                    covered.push(ceiling.is_finite());
                }
            }
        }
        col_start.push(span_y.len() as u32);
        let mut nav = Self {
            settings,
            origin,
            nx,
            nz,
            col_start,
            span_y,
            span_col,
            links: Vec::new(),
            covered,
            island: Vec::new(),
            island_size: Vec::new(),
            largest_island: 0,
            islands: Vec::new(),
            main_island: 0,
        };
        nav.link();
        nav
    }

    /// Connects each cell to its neighbours: axis neighbours within the climb height, diagonal
    /// ones only when both paths around the corner agree (no corner cutting).
    fn link(&mut self) {
        let n = self.span_y.len();
        let mut links = vec![[NONE; 8]; n];
        for (s, l) in links.iter_mut().enumerate() {
            for d in (0..8).step_by(2) {
                l[d] = self.find_neighbor(s as u32, DIRS[d]);
            }
        }
        for s in 0..n {
            for d in (1..8).step_by(2) {
                let (a, b) = (links[s][d - 1], links[s][(d + 1) % 8]);
                if a == NONE || b == NONE {
                    continue;
                }
                let via_a = links[a as usize][(d + 1) % 8];
                let via_b = links[b as usize][d - 1];
                if via_a != NONE && via_a == via_b {
                    links[s][d] = via_a;
                }
            }
        }
        self.links = links;
        self.label_islands();
    }

    /// The cell in the column at `offset` whose height is closest to `s`'s, within the climb.
    fn find_neighbor(&self, s: u32, offset: IVec2) -> u32 {
        let c = self.col_xz(self.span_col[s as usize]) + offset;
        let Some(col) = self.col_index(c) else {
            return NONE;
        };
        let y = self.span_y[s as usize];
        let mut best = (NONE, f32::INFINITY);
        for t in self.col_start[col]..self.col_start[col + 1] {
            let dy = (self.span_y[t as usize] - y).abs();
            if dy <= self.settings.max_climb + 1e-4 && dy < best.1 {
                best = (t, dy);
            }
        }
        best.0
    }

    /// Removes cells closer than the agent radius to the edge of the walkable area.
    fn erode(&mut self) {
        let cs = self.settings.cell_size;
        let n = self.span_y.len();
        // Distance from each cell centre to the nearest edge; an edge cell's is half a cell.
        let mut dist = vec![f32::INFINITY; n];
        let mut heap = std::collections::BinaryHeap::new();
        for (s, d) in dist.iter_mut().enumerate() {
            if (0..8).step_by(2).any(|k| self.links[s][k] == NONE) {
                *d = 0.5 * cs;
                heap.push(std::cmp::Reverse((d.to_bits(), s as u32)));
            }
        }
        while let Some(std::cmp::Reverse((bits, s))) = heap.pop() {
            let d0 = f32::from_bits(bits);
            if d0 > dist[s as usize] {
                continue;
            }
            for d in 0..8 {
                let t = self.links[s as usize][d];
                if t == NONE {
                    continue;
                }
                let nd = d0
                    + if d % 2 == 0 {
                        cs
                    } else {
                        cs * std::f32::consts::SQRT_2
                    };
                if nd < dist[t as usize] {
                    dist[t as usize] = nd;
                    heap.push(std::cmp::Reverse((nd.to_bits(), t)));
                }
            }
        }
        let keep: Vec<bool> = dist
            .iter()
            .map(|&d| d >= self.settings.agent_radius - 1e-4)
            .collect();
        let mut col_start = Vec::with_capacity(self.col_start.len());
        let (mut span_y, mut span_col, mut covered) = (Vec::new(), Vec::new(), Vec::new());
        for c in 0..self.col_start.len() - 1 {
            col_start.push(span_y.len() as u32);
            for s in self.col_start[c]..self.col_start[c + 1] {
                if keep[s as usize] {
                    span_y.push(self.span_y[s as usize]);
                    span_col.push(c as u32);
                    covered.push(self.covered[s as usize]);
                }
            }
        }
        col_start.push(span_y.len() as u32);
        self.col_start = col_start;
        self.span_y = span_y;
        self.span_col = span_col;
        self.covered = covered;
        self.link();
    }

    fn label_islands(&mut self) {
        let n = self.span_y.len();
        let mut island = vec![NONE; n];
        let mut sizes = Vec::new();
        let mut stack = Vec::new();
        for seed in 0..n {
            if island[seed] != NONE {
                continue;
            }
            let id = sizes.len() as u32;
            let mut size = 0u32;
            island[seed] = id;
            stack.push(seed as u32);
            while let Some(s) = stack.pop() {
                size += 1;
                for &t in &self.links[s as usize] {
                    if t != NONE && island[t as usize] == NONE {
                        island[t as usize] = id;
                        stack.push(t);
                    }
                }
            }
            sizes.push(size);
        }
        // Ties go to the lowest id, so the choice is deterministic.
        self.largest_island = sizes
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
            .map_or(0, |(i, _)| i as u32);
        self.island = island;
        self.island_size = sizes;
        self.classify_islands();
    }

    /// Island radius, coverage and height, then the floor rule of the module docs.
    fn classify_islands(&mut self) {
        let k = self.island_size.len();
        let mut sum = vec![(0.0f64, 0.0f64, 0.0f64, 0u32); k];
        for s in 0..self.span_y.len() as u32 {
            let c = self.cell_center(s);
            let e = &mut sum[self.island[s as usize] as usize];
            e.0 += c.x as f64;
            e.1 += c.z as f64;
            e.2 += c.y as f64;
            e.3 += self.covered[s as usize] as u32;
        }
        let mut radius = vec![0.0f32; k];
        for s in 0..self.span_y.len() as u32 {
            let i = self.island[s as usize] as usize;
            let n = self.island_size[i] as f64;
            let c = self.cell_center(s);
            let d = glam::Vec2::new(c.x - (sum[i].0 / n) as f32, c.z - (sum[i].1 / n) as f32);
            radius[i] = radius[i].max(d.length());
        }
        let mut islands: Vec<IslandInfo> = (0..k)
            .map(|i| {
                let n = self.island_size[i];
                IslandInfo {
                    cells: n,
                    radius: radius[i],
                    covered: sum[i].3 as f32 / n as f32,
                    mean_y: (sum[i].2 / n as f64) as f32,
                    floor: false,
                }
            })
            .collect();
        let candidate = |i: &IslandInfo| i.radius >= ISLAND_RADIUS_LIMIT;
        let closed = islands.iter().any(|i| candidate(i) && i.covered >= 0.5);
        for i in &mut islands {
            i.floor = candidate(i) && (!closed || i.covered >= 0.5);
        }
        if !islands.iter().any(|i| i.floor)
            && let Some(i) = islands.get_mut(self.largest_island as usize)
        {
            i.floor = true;
        }
        // The largest floor; ties to the lowest id.
        self.main_island = islands
            .iter()
            .enumerate()
            .filter(|(_, i)| i.floor)
            .max_by(|a, b| a.1.cells.cmp(&b.1.cells).then(b.0.cmp(&a.0)))
            .map_or(0, |(i, _)| i as u32);
        self.islands = islands;
    }

    /// The settings it was built with.
    pub fn settings(&self) -> &NavMeshSettings {
        &self.settings
    }

    /// Number of navigable cells.
    pub fn num_cells(&self) -> usize {
        self.span_y.len()
    }

    /// Navigable area in square metres.
    pub fn area(&self) -> f32 {
        self.num_cells() as f32 * self.settings.cell_size * self.settings.cell_size
    }

    /// Column grid size `(nx, nz)`.
    pub fn grid_size(&self) -> (i32, i32) {
        (self.nx, self.nz)
    }

    /// World XZ of the grid's minimum corner.
    pub fn origin(&self) -> Vec2 {
        self.origin
    }

    #[inline]
    fn col_xz(&self, col: u32) -> IVec2 {
        IVec2::new(col as i32 % self.nx, col as i32 / self.nx)
    }

    #[inline]
    fn col_index(&self, c: IVec2) -> Option<usize> {
        (c.x >= 0 && c.y >= 0 && c.x < self.nx && c.y < self.nz)
            .then(|| (c.y * self.nx + c.x) as usize)
    }

    /// The column containing world point `p`.
    #[inline]
    pub fn column_of(&self, p: Vec3) -> IVec2 {
        let cs = self.settings.cell_size;
        IVec2::new(
            ((p.x - self.origin.x) / cs).floor() as i32,
            ((p.z - self.origin.y) / cs).floor() as i32,
        )
    }

    /// The cells of column `c` (empty outside the grid).
    pub fn cells_in_column(&self, c: IVec2) -> std::ops::Range<u32> {
        match self.col_index(c) {
            Some(i) => self.col_start[i]..self.col_start[i + 1],
            None => 0..0,
        }
    }

    /// Centre of cell `s` on its walkable surface.
    #[inline]
    pub fn cell_center(&self, s: u32) -> Vec3 {
        let c = self.col_xz(self.span_col[s as usize]);
        let cs = self.settings.cell_size;
        Vec3::new(
            self.origin.x + (c.x as f32 + 0.5) * cs,
            self.span_y[s as usize],
            self.origin.y + (c.y as f32 + 0.5) * cs,
        )
    }

    /// Column of cell `s`.
    #[inline]
    pub fn cell_column(&self, s: u32) -> IVec2 {
        self.col_xz(self.span_col[s as usize])
    }

    /// Surface height of cell `s`.
    #[inline]
    pub fn cell_y(&self, s: u32) -> f32 {
        self.span_y[s as usize]
    }

    /// Neighbour of cell `s` in direction `d` (index into [`DIRS`]), or [`NONE`].
    #[inline]
    pub fn neighbor(&self, s: u32, d: usize) -> u32 {
        self.links[s as usize][d]
    }

    /// Connected-component id of cell `s`.
    #[inline]
    pub fn island_of(&self, s: u32) -> u32 {
        self.island[s as usize]
    }

    /// The largest connected component, floor or not.
    pub fn largest_island(&self) -> u32 {
        self.largest_island
    }

    /// The largest floor island (module docs): where random points and episodes are drawn.
    pub fn main_island(&self) -> u32 {
        self.main_island
    }

    /// Every island's radius, coverage, height and floor verdict, by island id.
    pub fn islands(&self) -> &[IslandInfo] {
        &self.islands
    }

    /// The ids of the floor islands, largest first.
    pub fn floor_islands(&self) -> Vec<u32> {
        let mut f: Vec<u32> = (0..self.islands.len() as u32)
            .filter(|&i| self.islands[i as usize].floor)
            .collect();
        f.sort_by(|a, b| {
            let (x, y) = (&self.islands[*a as usize], &self.islands[*b as usize]);
            y.cells.cmp(&x.cells).then(a.cmp(b))
        });
        f
    }

    /// The storeys: heights where floor cells concentrate (10 cm bins holding at least a tenth
    /// of the fullest bin's cells, merged when less than the agent height apart, each merged
    /// group at its fullest bin), lowest first. One entry for a single-storey scene.
    pub fn floor_levels(&self) -> Vec<f32> {
        let mut bins: std::collections::BTreeMap<i32, u32> = Default::default();
        for s in 0..self.span_y.len() as u32 {
            if self.on_floor(s) {
                *bins
                    .entry((self.span_y[s as usize] / 0.1).floor() as i32)
                    .or_default() += 1;
            }
        }
        let max = bins.values().copied().max().unwrap_or(0);
        let mut levels: Vec<(f32, u32)> = Vec::new();
        for (&b, &n) in &bins {
            if n * 10 < max {
                continue;
            }
            let y = (b as f32 + 0.5) * 0.1;
            match levels.last_mut() {
                Some(last) if y - last.0 < self.settings.agent_height => {
                    if n > last.1 {
                        *last = (y, n);
                    }
                }
                _ => levels.push((y, n)),
            }
        }
        levels.into_iter().map(|(y, _)| y).collect()
    }

    /// Whether cell `s` lies on a floor island.
    pub fn on_floor(&self, s: u32) -> bool {
        self.islands[self.island[s as usize] as usize].floor
    }

    /// Cell count of island `i`.
    pub fn island_cells(&self, i: u32) -> u32 {
        self.island_size[i as usize]
    }

    /// The navigable cell under `p` whose surface is within `max_dy` of `p.y` (closest wins).
    pub fn locate(&self, p: Vec3, max_dy: f32) -> Option<u32> {
        let mut best = (None, f32::INFINITY);
        for s in self.cells_in_column(self.column_of(p)) {
            let dy = (self.span_y[s as usize] - p.y).abs();
            if dy <= max_dy && dy < best.1 {
                best = (Some(s), dy);
            }
        }
        best.0
    }

    /// Whether `p` stands on navigable space (within 0.5 m vertically, habitat's default).
    pub fn is_navigable(&self, p: Vec3) -> bool {
        self.locate(p, 0.5).is_some()
    }

    /// The nearest navigable point to `p`, searching 2 m horizontally and 4 m vertically like
    /// habitat's `snap_point` (Detour's findNearestPoly half-extents). `p` itself (moved onto the
    /// surface) when it is above a navigable cell.
    pub fn snap_point(&self, p: Vec3) -> Option<Vec3> {
        self.snap_cell(p).map(|s| {
            if self.cell_column(s) == self.column_of(p) {
                Vec3::new(p.x, self.span_y[s as usize], p.z)
            } else {
                self.cell_center(s)
            }
        })
    }

    /// The navigable cell nearest to `p` within habitat's search extents.
    pub fn snap_cell(&self, p: Vec3) -> Option<u32> {
        if let Some(s) = self.locate(p, 0.5) {
            return Some(s);
        }
        let cs = self.settings.cell_size;
        let c0 = self.column_of(p);
        let rings = (2.0 / cs).ceil() as i32;
        let mut best: Option<(f32, u32)> = None;
        for r in 0..=rings {
            // Once a hit is closer than this ring can be, stop.
            if let Some((d, _)) = best
                && d < ((r - 1).max(0) as f32 * cs).powi(2)
            {
                break;
            }
            for dz in -r..=r {
                for dx in -r..=r {
                    if dx.abs() != r && dz.abs() != r {
                        continue;
                    }
                    for s in self.cells_in_column(c0 + IVec2::new(dx, dz)) {
                        let q = self.cell_center(s);
                        if (q.y - p.y).abs() > 4.0 {
                            continue;
                        }
                        let d = q.distance_squared(p);
                        if best.is_none_or(|(bd, bs)| d < bd || (d == bd && s < bs)) {
                            best = Some((d, s));
                        }
                    }
                }
            }
        }
        best.map(|(_, s)| s)
    }

    /// A uniformly random navigable point of the [main island](Self::main_island).
    pub fn random_navigable_point(&self, rng: &mut impl Rng) -> Vec3 {
        let island = self.main_island;
        let target = rng.random_range(0..self.island_size[island as usize]);
        let s = (0..self.island.len() as u32)
            .filter(|&s| self.island[s as usize] == island)
            .nth(target as usize)
            .expect("island sizes count their cells");
        let cs = self.settings.cell_size;
        let jitter = Vec3::new(
            rng.random_range(-0.49..0.49) * cs,
            0.0,
            rng.random_range(-0.49..0.49) * cs,
        );
        self.cell_center(s) + jitter
    }

    /// Whether a straight walk from `a` to `b` stays on connected navigable cells (a supercover
    /// walk over the columns the segment crosses).
    pub fn line_of_sight(&self, a: Vec3, b: Vec3) -> bool {
        let (Some(sa), Some(sb)) = (self.locate(a, 0.5), self.locate(b, 0.5)) else {
            return false;
        };
        self.walk_line(sa, a, b).is_some_and(|s| s == sb)
    }

    /// Walks cell to cell along the segment `a → b` starting in cell `sa`; the cell reached at `b`,
    /// or `None` when the segment leaves navigable space. A segment through a column corner must
    /// be clear both ways around it.
    pub fn walk_line(&self, sa: u32, a: Vec3, b: Vec3) -> Option<u32> {
        let cs = self.settings.cell_size;
        let ca = self.cell_column(sa);
        let cb = self.column_of(b);
        let (dx, dz) = (b.x - a.x, b.z - a.z);
        let (stx, stz) = (dx.signum() as i32, dz.signum() as i32);
        let fx = (a.x - self.origin.x) / cs;
        let fz = (a.z - self.origin.y) / cs;
        let t_dx = if dx != 0.0 {
            cs / dx.abs()
        } else {
            f32::INFINITY
        };
        let t_dz = if dz != 0.0 {
            cs / dz.abs()
        } else {
            f32::INFINITY
        };
        let next_x = if stx > 0 {
            (ca.x + 1) as f32 - fx
        } else {
            fx - ca.x as f32
        };
        let next_z = if stz > 0 {
            (ca.y + 1) as f32 - fz
        } else {
            fz - ca.y as f32
        };
        let mut t_x = if dx != 0.0 {
            next_x * cs / dx.abs()
        } else {
            f32::INFINITY
        };
        let mut t_z = if dz != 0.0 {
            next_z * cs / dz.abs()
        } else {
            f32::INFINITY
        };
        let dir_x = if stx > 0 { 0 } else { 4 };
        let dir_z = if stz > 0 { 2 } else { 6 };
        let (mut s, mut c) = (sa, ca);
        let max_steps = (ca - cb).abs().element_sum() + 2;
        for _ in 0..max_steps {
            if c == cb {
                return Some(s);
            }
            let near_tie = (t_x - t_z).abs() < 1e-6;
            if near_tie {
                let via_x = self.neighbor(s, dir_x);
                let via_z = self.neighbor(s, dir_z);
                if via_x == NONE || via_z == NONE {
                    return None;
                }
                let (d1, d2) = (self.neighbor(via_x, dir_z), self.neighbor(via_z, dir_x));
                if d1 == NONE || d1 != d2 {
                    return None;
                }
                s = d1;
                c += IVec2::new(stx, stz);
                t_x += t_dx;
                t_z += t_dz;
            } else if t_x < t_z {
                s = self.neighbor(s, dir_x);
                c.x += stx;
                t_x += t_dx;
            } else {
                s = self.neighbor(s, dir_z);
                c.y += stz;
                t_z += t_dz;
            }
            if s == NONE {
                return None;
            }
        }
        (c == cb).then_some(s)
    }

    /// Moves from `start` towards `end` across navigable cells, sliding along the boundary when
    /// blocked (habitat's `try_step`), or stopping at it without sliding. Returns the position
    /// reached, on the walkable surface. `start` off the navmesh is snapped first.
    pub fn try_step(&self, start: Vec3, end: Vec3, allow_sliding: bool) -> Vec3 {
        let Some(mut s) = self.locate(start, 0.5).or_else(|| self.snap_cell(start)) else {
            return start;
        };
        let cs = self.settings.cell_size;
        let mut pos = Vec2::new(start.x, start.z);
        if self.cell_column(s) != self.column_of(start) {
            let c = self.cell_center(s);
            pos = Vec2::new(c.x, c.z);
        }
        let mut rem = Vec2::new(end.x - start.x, end.z - start.z);
        let max_sub = 0.25 * cs;
        // Enough sub-steps for the whole displacement plus some sliding.
        let budget = (rem.length() / max_sub).ceil() as usize * 2 + 8;
        let col = |p: Vec2| {
            IVec2::new(
                ((p.x - self.origin.x) / cs).floor() as i32,
                ((p.y - self.origin.y) / cs).floor() as i32,
            )
        };
        for _ in 0..budget {
            let len = rem.length();
            if len < 1e-7 {
                break;
            }
            let step = if len > max_sub {
                rem * (max_sub / len)
            } else {
                rem
            };
            let (c0, c1) = (col(pos), col(pos + step));
            let delta = c1 - c0;
            if delta == IVec2::ZERO {
                pos += step;
                rem -= step;
                continue;
            }
            let dir = DIRS.iter().position(|&d| d == delta);
            let next = dir.map_or(NONE, |d| self.neighbor(s, d));
            if next != NONE {
                s = next;
                pos += step;
                rem -= step;
                continue;
            }
            if !allow_sliding {
                break;
            }
            // Blocked: drop the displacement component that crosses into the blocked column(s).
            let x_ok = delta.x == 0 || self.neighbor(s, if delta.x > 0 { 0 } else { 4 }) != NONE;
            let z_ok = delta.y == 0 || self.neighbor(s, if delta.y > 0 { 2 } else { 6 }) != NONE;
            match (x_ok, z_ok) {
                (true, true) => {
                    // Only the diagonal is blocked: keep the larger component.
                    if rem.x.abs() >= rem.y.abs() {
                        rem.y = 0.0
                    } else {
                        rem.x = 0.0
                    }
                }
                (false, true) => rem.x = 0.0,
                (true, false) => rem.y = 0.0,
                (false, false) => break,
            }
        }
        Vec3::new(pos.x, self.span_y[s as usize], pos.y)
    }

    /// Heap bytes held, for the scene cache's budget.
    pub fn byte_size(&self) -> usize {
        self.col_start.len() * 4
            + self.span_y.len() * (4 + 4 + 32 + 4 + 1)
            + self.island_size.len() * (4 + std::mem::size_of::<IslandInfo>())
    }
}

/// Rasterises every triangle into the solid spans of the columns it overlaps (Recast's
/// `rasterizeTriangles` with float heights).
fn rasterize(
    scene: &Scene,
    settings: &NavMeshSettings,
    origin: Vec2,
    nx: i32,
    nz: i32,
) -> Vec<Vec<RawSpan>> {
    let cs = settings.cell_size;
    let cos_slope = settings.max_slope_deg.to_radians().cos();
    let mut columns: Vec<Vec<RawSpan>> = vec![Vec::new(); (nx * nz) as usize];
    let m = &scene.mesh;
    for t in 0..m.triangles.len() {
        let tri = m.corners(t);
        let n = (tri[1] - tri[0]).cross(tri[2] - tri[0]);
        let len = n.length();
        if len.is_nan() || len <= 1e-12 {
            continue;
        }
        let walkable = n.y / len >= cos_slope;
        let lo = tri[0].min(tri[1]).min(tri[2]);
        let hi = tri[0].max(tri[1]).max(tri[2]);
        // One column of slack each side: the clipping below decides, so a face lying exactly on a
        // column boundary lands in exactly one column whatever the rounding here.
        let x0 = (((lo.x - origin.x) / cs).floor() as i32 - 1).clamp(0, nx - 1);
        let x1 = (((hi.x - origin.x) / cs).floor() as i32 + 1).clamp(0, nx - 1);
        let z0 = (((lo.z - origin.y) / cs).floor() as i32 - 1).clamp(0, nz - 1);
        let z1 = (((hi.z - origin.y) / cs).floor() as i32 + 1).clamp(0, nz - 1);
        for iz in z0..=z1 {
            let (za, zb) = (origin.y + iz as f32 * cs, origin.y + (iz + 1) as f32 * cs);
            let mut row = Poly::from_tri(&tri);
            row.clip(2, za, false);
            row.clip(2, zb, true);
            if row.n == 0 {
                continue;
            }
            for ix in x0..=x1 {
                let (xa, xb) = (origin.x + ix as f32 * cs, origin.x + (ix + 1) as f32 * cs);
                let mut cell = row;
                cell.clip(0, xa, false);
                cell.clip(0, xb, true);
                if cell.n == 0 {
                    continue;
                }
                let (ymin, ymax) = cell.y_range();
                add_span(
                    &mut columns[(iz * nx + ix) as usize],
                    RawSpan {
                        bottom: ymin,
                        top: ymax,
                        walkable,
                    },
                    settings.max_climb,
                );
            }
        }
    }
    columns
}

/// Inserts a solid span into a column, merging overlapping (or nearly touching) spans; the merged
/// top is walkable when the higher top is, or when both tops are within the climb and either is.
fn add_span(col: &mut Vec<RawSpan>, mut s: RawSpan, climb: f32) {
    const GAP: f32 = 0.02;
    let mut i = 0;
    while i < col.len() {
        let c = col[i];
        if c.bottom > s.top + GAP {
            break;
        }
        if c.top + GAP < s.bottom {
            i += 1;
            continue;
        }
        let walkable = if (c.top - s.top).abs() <= climb {
            c.walkable || s.walkable
        } else if c.top > s.top {
            c.walkable
        } else {
            s.walkable
        };
        s = RawSpan {
            bottom: c.bottom.min(s.bottom),
            top: c.top.max(s.top),
            walkable,
        };
        col.remove(i);
    }
    col.insert(i, s);
}

/// A convex polygon of at most 7 vertices (a triangle clipped by four half-planes).
#[derive(Clone, Copy)]
struct Poly {
    v: [Vec3; 8],
    n: usize,
}

impl Poly {
    fn from_tri(t: &[Vec3; 3]) -> Self {
        let mut v = [Vec3::ZERO; 8];
        v[..3].copy_from_slice(t);
        Self { v, n: 3 }
    }

    /// Keeps the part with `p[axis] >= k`, or `p[axis] < k` when `below`: cells are half-open,
    /// so geometry on a shared boundary belongs to one cell only.
    fn clip(&mut self, axis: usize, k: f32, below: bool) {
        let side = |p: Vec3| if below { k - p[axis] } else { p[axis] - k };
        let inside = |d: f32| if below { d > 0.0 } else { d >= 0.0 };
        let mut out = [Vec3::ZERO; 8];
        let mut m = 0;
        for i in 0..self.n {
            let (a, b) = (self.v[i], self.v[(i + 1) % self.n]);
            let (da, db) = (side(a), side(b));
            if inside(da) && m < 8 {
                out[m] = a;
                m += 1;
            }
            if inside(da) != inside(db) && m < 8 {
                out[m] = a + (b - a) * (da / (da - db));
                m += 1;
            }
        }
        self.v = out;
        self.n = m;
    }

    fn y_range(&self) -> (f32, f32) {
        self.v[..self.n]
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.y), hi.max(p.y))
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::two_rooms;

    fn nav() -> NavMesh {
        NavMesh::build(&two_rooms(), &NavMeshSettings::default()).unwrap()
    }

    #[test]
    fn rooms_are_navigable_and_walls_eroded() {
        let n = nav();
        assert!(n.is_navigable(Vec3::new(1.0, 0.0, 1.0)));
        assert!(n.is_navigable(Vec3::new(4.0, 0.0, 2.0)), "doorway");
        assert!(
            !n.is_navigable(Vec3::new(4.0, 0.0, 0.5)),
            "inside the dividing wall"
        );
        assert!(
            !n.is_navigable(Vec3::new(0.12, 0.0, 2.0)),
            "within the radius of a wall"
        );
        assert!(n.is_navigable(Vec3::new(0.16, 0.0, 2.0)));
        assert!(!n.is_navigable(Vec3::new(6.3, 0.0, 1.3)), "under the box");
        assert!(!n.is_navigable(Vec3::new(9.0, 0.0, 2.0)), "outside");
        // One island of about 2 * 3.7^2 m^2, less the box and its margin, plus the doorway.
        let s = n.locate(Vec3::new(1.0, 0.0, 1.0), 0.5).unwrap();
        let island = n.island_of(s);
        assert_eq!(island, n.largest_island());
        let t = n.locate(Vec3::new(7.0, 0.0, 3.0), 0.5).unwrap();
        assert_eq!(n.island_of(t), island);
        let area = n.island_cells(island) as f32 * 0.0025;
        assert!((25.5..28.5).contains(&area), "area {area}");
    }

    #[test]
    fn box_top_is_a_separate_island() {
        let n = nav();
        let top = n
            .locate(Vec3::new(6.3, 0.8, 1.3), 0.1)
            .expect("0.6 m box top is walkable");
        assert_ne!(n.island_of(top), n.largest_island());
    }

    #[test]
    fn snap_finds_the_nearest_cell() {
        let n = nav();
        let p = n.snap_point(Vec3::new(4.0, 0.0, 0.5)).unwrap();
        assert!(n.is_navigable(p));
        assert!(p.distance(Vec3::new(4.0, 0.0, 0.5)) < 0.9, "{p}");
        assert_eq!(
            n.snap_point(Vec3::new(1.0, 0.3, 1.0)).unwrap(),
            Vec3::new(1.0, 0.0, 1.0)
        );
        assert!(n.snap_point(Vec3::new(30.0, 0.0, 30.0)).is_none());
    }

    #[test]
    fn line_of_sight_through_door_only() {
        let n = nav();
        assert!(n.line_of_sight(Vec3::new(1.0, 0.0, 2.0), Vec3::new(7.0, 0.0, 2.0)));
        assert!(!n.line_of_sight(Vec3::new(1.0, 0.0, 0.5), Vec3::new(7.0, 0.0, 0.5)));
    }

    #[test]
    fn try_step_slides_along_walls() {
        let n = nav();
        // Walking diagonally into the west wall slides along it.
        let start = Vec3::new(0.3, 0.0, 2.0);
        let end = n.try_step(start, Vec3::new(-0.3, 0.0, 2.5), true);
        assert!(n.is_navigable(end));
        assert!(
            (end.z - 2.5).abs() < 1e-4 && end.x > 0.14 && end.x < 0.2,
            "{end}"
        );
        let stuck = n.try_step(start, Vec3::new(-0.3, 0.0, 2.5), false);
        assert!(stuck.z < 2.2, "no sliding: {stuck}");
    }

    #[test]
    fn settings_validation_lists_all_problems() {
        let s = NavMeshSettings {
            cell_size: 0.0,
            agent_height: -1.0,
            ..Default::default()
        };
        assert_eq!(s.validate().unwrap_err().len(), 2);
    }
}
