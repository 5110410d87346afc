//! Exact shortest paths on the union of an island's navigable cells: the reference that
//! `simcore bench-geodesic` measures [`PathFinder`](crate::geodesic::PathFinder)'s geodesic
//! distances against.
//!
//! Every cell of the island becomes one square polygon of a [`polyanya`] mesh (Polyanya: optimal
//! any-angle search over a polygon mesh, Cui, Harabor & Grastien 2017), so the path found is the
//! true shortest path in plan view through the closed union of the cell squares: it may touch the
//! boundary and turn exactly at the union's corners, which our cell-centre string pulling cannot.
//! Two squares share an edge exactly where the navmesh links them; squares that meet only at a
//! corner get separate vertices there, so no path squeezes through a zero-width pinch (the
//! navmesh does not link such cells either).
//!
//! Scope: single-layer islands only, i.e. one cell of the island per column and every pair of
//! side-by-side cells linked (no step higher than the climb inside the island). A multi-storey
//! island would need polyanya layers stitched at the stairs; building one is refused with
//! [`ExactError`] instead. Lengths are 3-D like ours: the corners are lifted onto the surface
//! and the segments summed, which is exact on flat islands (the generated apartments) and the
//! plan-view optimum lifted elsewhere.

use std::collections::{BTreeMap, HashMap};

use glam::{IVec2, Vec2, Vec3};
use polyanya::{Mesh, Polygon, Vertex};

use crate::geodesic::ShortestPath;
use crate::navmesh::{DIRS, NavMesh};

/// Why no exact reference could be built for an island.
#[derive(Debug, thiserror::Error)]
pub enum ExactError {
    /// The island id has no cells.
    #[error("island {island} has no cells")]
    EmptyIsland {
        /// The island asked for.
        island: u32,
    },
    /// Two cells of the island are stacked in one column.
    #[error(
        "island {island} has two cells in column ({}, {}): multi-layer islands are not supported",
        column.x,
        column.y
    )]
    MultiLayer {
        /// The island asked for.
        island: u32,
        /// A column holding two of its cells.
        column: IVec2,
    },
    /// Two side-by-side cells of the island are not linked (a step above the climb).
    #[error(
        "island {island} has unlinked side-by-side cells at column ({}, {}): not a single layer",
        column.x,
        column.y
    )]
    Unlinked {
        /// The island asked for.
        island: u32,
        /// The column of one of the two cells.
        column: IVec2,
    },
    /// polyanya rejected the mesh.
    #[error("polyanya rejected the mesh of island {island}: {source}")]
    Mesh {
        /// The island asked for.
        island: u32,
        /// polyanya's error.
        #[source]
        source: polyanya::MeshError,
    },
}

/// The exact-path reference of one single-layer island.
pub struct ExactGeodesic {
    island: u32,
    mesh: Mesh,
    /// Column → the island's cell in it.
    cells: HashMap<IVec2, u32>,
    origin: Vec2,
    cell_size: f32,
    /// The surface height when every cell of the island has the same one.
    flat_y: Option<f32>,
}

/// The cells around grid vertex `v`, counter-clockwise from +X: the cell whose minimum corner
/// `v` is (NE), then NW, SW, SE.
const QUADRANTS: [IVec2; 4] = [
    IVec2::new(0, 0),
    IVec2::new(-1, 0),
    IVec2::new(-1, -1),
    IVec2::new(0, -1),
];

impl ExactGeodesic {
    /// Builds the polygon mesh of `island` of `nav`.
    pub fn new(nav: &NavMesh, island: u32) -> Result<Self, ExactError> {
        // Cells in index order, which is column order: the mesh is deterministic.
        let mut order = Vec::new();
        let mut cells = HashMap::new();
        for s in 0..nav.num_cells() as u32 {
            if nav.island_of(s) != island {
                continue;
            }
            let c = nav.cell_column(s);
            if cells.insert(c, s).is_some() {
                return Err(ExactError::MultiLayer { island, column: c });
            }
            order.push(c);
        }
        if order.is_empty() {
            return Err(ExactError::EmptyIsland { island });
        }
        for &c in &order {
            let s = cells[&c];
            // East and north cover every side-by-side pair once.
            for d in [0, 2] {
                if let Some(&t) = cells.get(&(c + DIRS[d]))
                    && nav.neighbor(s, d) != t
                {
                    return Err(ExactError::Unlinked { island, column: c });
                }
            }
        }
        let poly_of: HashMap<IVec2, u32> = order
            .iter()
            .enumerate()
            .map(|(i, &c)| (c, i as u32))
            .collect();
        let cs = nav.settings().cell_size;
        // Grid vertex → for each quadrant cell present, the id of the mesh vertex it uses there.
        // Present quadrants that follow each other round the vertex share an edge (linked, as
        // checked above) and one mesh vertex; a vertex whose cells form two runs (a pinch)
        // becomes two mesh vertices at the same point.
        let mut corners: BTreeMap<(i32, i32), [u32; 4]> = BTreeMap::new();
        for &c in &order {
            for q in QUADRANTS {
                corners
                    .entry(((c - q).x, (c - q).y))
                    .or_insert([u32::MAX; 4]);
            }
        }
        let mut vertices = Vec::new();
        for (&(x, z), ids) in corners.iter_mut() {
            let v = IVec2::new(x, z);
            let present: [Option<u32>; 4] = QUADRANTS.map(|q| poly_of.get(&(v + q)).copied());
            let coords = Vec2::new(x as f32 * cs, z as f32 * cs);
            let Some(gap) = present.iter().position(Option::is_none) else {
                ids.fill(vertices.len() as u32);
                vertices.push(Vertex::new(
                    coords,
                    present.map(|p| p.unwrap_or(0)).to_vec(),
                ));
                continue;
            };
            // Walk counter-clockwise from the first gap: each run of present cells is a vertex
            // with the obstacle after it.
            let mut run: Vec<u32> = Vec::new();
            for k in 1..=4 {
                let q = (gap + k) % 4;
                match present[q] {
                    Some(p) => {
                        ids[q] = vertices.len() as u32;
                        run.push(p);
                    }
                    None if !run.is_empty() => {
                        run.push(u32::MAX);
                        vertices.push(Vertex::new(coords, std::mem::take(&mut run)));
                    }
                    None => {}
                }
            }
        }
        // Each square's corners counter-clockwise: (0,0), (1,0), (1,1), (0,1); the square is the
        // NE, NW, SW and SE quadrant of them in turn.
        let polygons: Vec<Polygon> = order
            .iter()
            .map(|&c| {
                let at = |dx: i32, dz: i32, q: usize| corners[&(c.x + dx, c.y + dz)][q];
                Polygon::new(
                    vec![at(0, 0, 0), at(1, 0, 1), at(1, 1, 2), at(0, 1, 3)],
                    false,
                )
            })
            .collect();
        let mesh =
            Mesh::new(vertices, polygons).map_err(|source| ExactError::Mesh { island, source })?;
        let (lo, hi) = order
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), c| {
                let y = nav.cell_y(cells[c]);
                (lo.min(y), hi.max(y))
            });
        Ok(Self {
            island,
            mesh,
            cells,
            origin: nav.origin(),
            cell_size: cs,
            flat_y: (hi - lo <= 1e-5).then_some(lo),
        })
    }

    /// The island this reference covers.
    pub fn island(&self) -> u32 {
        self.island
    }

    /// Whether every cell of the island has the same surface height (lengths are then exact).
    pub fn is_flat(&self) -> bool {
        self.flat_y.is_some()
    }

    /// Number of polygons of the mesh (one per cell).
    pub fn num_polygons(&self) -> usize {
        self.cells.len()
    }

    /// Exact geodesic distance from `a` to `b`, both snapped as
    /// [`PathFinder::geodesic_distance`](crate::geodesic::PathFinder::geodesic_distance) snaps
    /// them; infinite when either lands outside the island.
    pub fn distance(&self, nav: &NavMesh, a: Vec3, b: Vec3) -> f32 {
        self.shortest_path(nav, a, b)
            .map_or(f32::INFINITY, |p| p.length)
    }

    /// The exact shortest path from `a` to `b` (snapped like ours), corners on the surface.
    pub fn shortest_path(&self, nav: &NavMesh, a: Vec3, b: Vec3) -> Option<ShortestPath> {
        let start = self.snap(nav, a)?;
        let goal = self.snap(nav, b)?;
        let path = self.mesh.path(self.local(start), self.local(goal))?;
        let mut points = vec![start];
        let corners = path.path.len().saturating_sub(1);
        points.extend(path.path[..corners].iter().map(|&p| self.lift(nav, p)));
        points.push(goal);
        let length = points.windows(2).map(|w| w[0].distance(w[1])).sum();
        Some(ShortestPath { points, length })
    }

    /// `p` on the navmesh as the path finder puts it (its cell's surface, or the nearest cell's
    /// centre), if that cell is on this island.
    fn snap(&self, nav: &NavMesh, p: Vec3) -> Option<Vec3> {
        let s = nav.locate(p, 0.5).or_else(|| nav.snap_cell(p))?;
        if nav.island_of(s) != self.island {
            return None;
        }
        Some(if nav.cell_column(s) == nav.column_of(p) {
            Vec3::new(p.x, nav.cell_y(s), p.z)
        } else {
            nav.cell_center(s)
        })
    }

    fn local(&self, p: Vec3) -> Vec2 {
        Vec2::new(p.x - self.origin.x, p.z - self.origin.y)
    }

    /// A plan-view point of the mesh back in world space, at the mean height of the island's
    /// cells whose closed squares hold it (corners lie on up to four).
    fn lift(&self, nav: &NavMesh, p: Vec2) -> Vec3 {
        let world = |y| Vec3::new(p.x + self.origin.x, y, p.y + self.origin.y);
        if let Some(y) = self.flat_y {
            return world(y);
        }
        let f = p / self.cell_size;
        let eps = 1e-3;
        let (mut sum, mut n) = (0.0, 0);
        for x in [(f.x - eps).floor() as i32, (f.x + eps).floor() as i32] {
            for z in [(f.y - eps).floor() as i32, (f.y + eps).floor() as i32] {
                if let Some(&s) = self.cells.get(&IVec2::new(x, z)) {
                    sum += nav.cell_y(s);
                    n += 1;
                }
            }
        }
        // Duplicates (away from the grid lines) weigh the same cell equally, so the mean holds.
        world(if n > 0 { sum / n as f32 } else { 0.0 })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{push_box, push_quad, two_rooms};
    use crate::geodesic::PathFinder;
    use crate::navmesh::NavMeshSettings;
    use crate::scene::{Mesh as SceneMesh, Scene};
    use proptest::prelude::*;

    /// A scene of horizontal floor rectangles `[x0, x1] × [z0, z1]` at y = 0 and box obstacles.
    fn floors(rects: &[[f32; 4]], boxes: &[(Vec3, Vec3)]) -> Scene {
        let mut mesh = SceneMesh::default();
        for &[x0, x1, z0, z1] in rects {
            push_quad(
                &mut mesh,
                [
                    Vec3::new(x0, 0.0, z1),
                    Vec3::new(x1, 0.0, z1),
                    Vec3::new(x1, 0.0, z0),
                    Vec3::new(x0, 0.0, z0),
                ],
                0,
            );
        }
        for &(lo, hi) in boxes {
            push_box(&mut mesh, lo, hi, 0);
        }
        // The fixture's materials and metadata; only the geometry matters to the navmesh.
        let mut scene = two_rooms();
        scene.mesh = mesh;
        scene.segments.clear();
        scene.rooms.clear();
        scene.objects.clear();
        scene
    }

    fn nav_of(scene: &Scene) -> NavMesh {
        NavMesh::build(scene, &NavMeshSettings::default()).unwrap()
    }

    #[test]
    fn l_corridor_bends_at_the_inner_corner() {
        // Arms 1 m wide: x ∈ [0, 4] × z ∈ [0, 1] and x ∈ [0, 1] × z ∈ [0, 4].
        let scene = floors(
            &[
                [0.0, 1.0, 0.0, 1.0],
                [1.0, 4.0, 0.0, 1.0],
                [0.0, 1.0, 1.0, 4.0],
            ],
            &[],
        );
        // No erosion: the agent radius would round the inner corner (erosion is a chamfer
        // distance), and the closed form wants the L's square corner.
        let settings = NavMeshSettings {
            agent_radius: 0.0,
            ..Default::default()
        };
        let nav = NavMesh::build(&scene, &settings).unwrap();
        let island = nav.largest_island();
        let exact = ExactGeodesic::new(&nav, island).unwrap();
        assert!(exact.is_flat());
        // The inner corner of the L, read off the cells: the east edge of the north arm and the
        // north edge of the east arm.
        let cs = nav.settings().cell_size;
        let (mut east, mut north) = (f32::NEG_INFINITY, f32::NEG_INFINITY);
        for s in 0..nav.num_cells() as u32 {
            let c = nav.cell_center(s);
            if c.z > 2.0 {
                east = east.max(c.x + 0.5 * cs);
            }
            if c.x > 2.0 {
                north = north.max(c.z + 0.5 * cs);
            }
        }
        let corner = Vec3::new(east, 0.0, north);
        assert!(corner.distance(Vec3::new(1.0, 0.0, 1.0)) < 0.08, "{corner}");
        let (a, b) = (Vec3::new(3.5, 0.0, 0.3), Vec3::new(0.3, 0.0, 3.5));
        let closed_form = a.distance(corner) + corner.distance(b);
        let p = exact.shortest_path(&nav, a, b).unwrap();
        assert!(
            (p.length - closed_form).abs() < 1e-4,
            "{} vs {closed_form}",
            p.length
        );
        assert_eq!(p.points.len(), 3, "{:?}", p.points);
        assert!(p.points[1].distance(corner) < 1e-4);
        // Ours goes round the same corner through cell centres: never shorter.
        let ours = PathFinder::new(nav.clone(), 4).geodesic_distance(a, b);
        assert!(ours >= closed_form - 1e-4, "{ours} vs {closed_form}");
    }

    #[test]
    fn straight_where_visible_and_infinite_off_the_island() {
        let nav = nav_of(&two_rooms());
        let exact = ExactGeodesic::new(&nav, nav.largest_island()).unwrap();
        let (a, b) = (Vec3::new(1.0, 0.0, 2.0), Vec3::new(7.0, 0.0, 2.0));
        assert!((exact.distance(&nav, a, b) - 6.0).abs() < 1e-4);
        // The box top is another island.
        let top = Vec3::new(6.3, 0.8, 1.3);
        assert_eq!(exact.distance(&nav, a, top), f32::INFINITY);
        let top_island = nav.island_of(nav.locate(top, 0.1).unwrap());
        assert!(ExactGeodesic::new(&nav, top_island).unwrap().num_polygons() > 0);
        assert!(matches!(
            ExactGeodesic::new(&nav, u32::MAX - 1),
            Err(ExactError::EmptyIsland { .. })
        ));
    }

    #[test]
    fn cells_meeting_at_a_corner_are_kept_apart() {
        // Floors A and B touch at one grid vertex only (a 1/16 m grid is exact in binary, so
        // the edges fall on column boundaries); a strip round the west and north joins them.
        let cs = 0.0625;
        let scene = floors(
            &[
                [0.0, 1.0, 0.0, 1.0],
                [1.0 + cs, 2.0, 1.0 + cs, 2.0],
                [-1.0, 0.0, 0.0, 3.0],
                [-1.0, 2.0, 2.0, 3.0],
            ],
            &[],
        );
        let settings = NavMeshSettings {
            cell_size: cs,
            agent_radius: 0.0,
            ..Default::default()
        };
        let nav = NavMesh::build(&scene, &settings).unwrap();
        let (a, b) = (Vec3::new(0.9, 0.0, 0.9), Vec3::new(1.2, 0.0, 1.2));
        // The pinch is there: the cells either side of the vertex, not the two beside it.
        let v = nav.column_of(Vec3::new(1.0 + 0.5 * cs, 0.0, 1.0 + 0.5 * cs));
        let has = |dx: i32, dz: i32| !nav.cells_in_column(v + IVec2::new(dx, dz)).is_empty();
        assert!(has(0, 0) && has(1, 1) && !has(1, 0) && !has(0, 1));
        let island = nav.island_of(nav.locate(a, 0.1).unwrap());
        assert_eq!(island, nav.island_of(nav.locate(b, 0.1).unwrap()));
        let exact = ExactGeodesic::new(&nav, island).unwrap();
        let e = exact.distance(&nav, a, b);
        let ours = PathFinder::new(nav.clone(), 4).geodesic_distance(a, b);
        // Round by the strip (about 3.6 m), not through the vertex (0.42 m).
        assert!(e > 3.0 && e <= ours + 1e-4, "{e} vs {ours}");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        /// On a room with random box obstacles, the exact distance is at least the straight
        /// line and at most ours.
        #[test]
        fn exact_is_between_straight_line_and_ours(
            boxes in prop::collection::vec((0.3f32..4.5, 0.3f32..4.5, 0.2f32..1.2, 0.2f32..1.2), 1..5),
            seed in 0u64..1000,
        ) {
            use rand::SeedableRng;
            let boxes: Vec<(Vec3, Vec3)> = boxes
                .iter()
                .map(|&(x, z, w, d)| (Vec3::new(x, 0.0, z), Vec3::new(x + w, 1.0, z + d)))
                .collect();
            let scene = floors(&[[0.0, 5.0, 0.0, 5.0]], &boxes);
            let nav = nav_of(&scene);
            let exact = ExactGeodesic::new(&nav, nav.largest_island()).unwrap();
            let pf = PathFinder::new(nav.clone(), 4);
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
            for _ in 0..8 {
                let a = nav.random_navigable_point(&mut rng);
                let b = nav.random_navigable_point(&mut rng);
                let e = exact.distance(&nav, a, b);
                let ours = pf.geodesic_distance(a, b);
                prop_assert!(e.is_finite() && ours.is_finite(), "{a} {b}: {e} {ours}");
                prop_assert!(e >= a.distance(b) - 1e-4, "{a} {b}: exact {e} below straight line");
                prop_assert!(e <= ours + 1e-4 * (1.0 + ours), "{a} {b}: exact {e} above ours {ours}");
            }
        }
    }
}
