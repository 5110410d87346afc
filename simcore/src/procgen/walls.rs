//! Walls: every wall line cut into elementary intervals, each side face given the material of
//! the room it faces (or the exterior), doorway gaps with lintels, and corner posts (see
//! "Geometry contract" in the module docs of [`super`]).

use glam::Vec3;

use super::layout::{GRect, Layout};
use super::mesh::Builder;
use super::{GRID, ProcgenConfig};

/// One elementary interval of a wall line: `a..b` along the line, the regions on the low and
/// high sides (`None` = outside) and the door it is part of, if any.
struct Elem {
    a: f32,
    b: f32,
    lo_side: Option<usize>,
    hi_side: Option<usize>,
    door: bool,
}

/// The region (room index or outside) at a point given in half-grid units, which never lies on
/// a room boundary when one coordinate is odd.
fn region2(rects: &[GRect], x2: i32, z2: i32) -> Option<usize> {
    rects
        .iter()
        .position(|r| 2 * r.x0 < x2 && x2 < 2 * r.x1 && 2 * r.z0 < z2 && z2 < 2 * r.z1)
}

/// How wall pieces are sized and coloured: half the wall thickness, the wall and door heights,
/// the material facing each region and the trim of door reveals and lintel undersides.
struct WallStyle<'a> {
    t2: f32,
    h: f32,
    dh: f32,
    region_mat: &'a dyn Fn(Option<usize>) -> u32,
    trim: u32,
}

/// Emits every wall: the pieces and lintels of each wall line across x, then across z, then the
/// corner posts.
pub(super) fn build_walls(
    b: &mut Builder,
    layout: &Layout,
    cfg: &ProcgenConfig,
    region_mat: &dyn Fn(Option<usize>) -> u32,
    trim: u32,
) {
    let (t2, h, dh) = (cfg.wall_thickness * 0.5, cfg.wall_height, cfg.door_height);
    let style = WallStyle {
        t2,
        h,
        dh,
        region_mat,
        trim,
    };
    for x_line in [true, false] {
        for k in line_coords(&layout.rects, x_line) {
            let wall = WallLine::new(layout, Line { x_line, k });
            for e in &wall.elems {
                wall.emit(b, &style, e);
            }
        }
    }
    // Corner posts: every room corner, with the faces no wall piece covers.
    for (gx, gz) in room_corners(&layout.rects) {
        corner_post(b, &layout.rects, &style, gx, gz);
    }
}

/// The grid coordinates of every room edge across x (`x_line`) or z, sorted and unique.
fn line_coords(rects: &[GRect], x_line: bool) -> Vec<i32> {
    let mut coords: Vec<i32> = rects
        .iter()
        .flat_map(|r| if x_line { [r.x0, r.x1] } else { [r.z0, r.z1] })
        .collect();
    coords.sort_unstable();
    coords.dedup();
    coords
}

/// A grid line walls may stand on: `x = k` (`x_line`) or `z = k`, in grid units.
#[derive(Clone, Copy)]
struct Line {
    x_line: bool,
    k: i32,
}

impl Line {
    /// A room's extent along the line, `(lo, hi)` in grid units.
    fn edge(self, r: &GRect) -> (i32, i32) {
        if self.x_line {
            (r.z0, r.z1)
        } else {
            (r.x0, r.x1)
        }
    }

    /// Whether the room ends on the line, lying on its low side.
    fn on_low_side(self, r: &GRect) -> bool {
        (if self.x_line { r.x1 } else { r.z1 }) == self.k
    }

    /// Whether the room starts on the line, lying on its high side.
    fn on_high_side(self, r: &GRect) -> bool {
        (if self.x_line { r.x0 } else { r.z0 }) == self.k
    }

    /// The point from (along, across, y).
    fn pt(self, al: f32, ac: f32, y: f32) -> Vec3 {
        if self.x_line {
            Vec3::new(ac, y, al)
        } else {
            Vec3::new(al, y, ac)
        }
    }

    /// The normals across the line (towards the high side) and along it.
    fn normals(self) -> (Vec3, Vec3) {
        if self.x_line {
            (Vec3::X, Vec3::Z)
        } else {
            (Vec3::Z, Vec3::X)
        }
    }
}

/// One wall line: where it lies (metres), its doors `(lo, hi)` along it and its elementary
/// intervals.
struct WallLine {
    line: Line,
    km: f32,
    doors: Vec<(f32, f32)>,
    elems: Vec<Elem>,
}

impl WallLine {
    /// Cuts the line at every room edge and door jamb on it into the elementary intervals that
    /// have a room on at least one side.
    fn new(layout: &Layout, line: Line) -> Self {
        let rects = &layout.rects;
        let mut breaks: Vec<f32> = rects
            .iter()
            .filter(|r| line.on_low_side(r) || line.on_high_side(r))
            .flat_map(|r| {
                let (a, b) = line.edge(r);
                [a as f32 * GRID, b as f32 * GRID]
            })
            .collect();
        let km = line.k as f32 * GRID;
        let doors: Vec<(f32, f32)> = layout
            .doors
            .iter()
            .filter(|d| d.on_x_line() == line.x_line && d.span().0 == km)
            .map(|d| (d.span().1, d.span().2))
            .collect();
        breaks.extend(doors.iter().flat_map(|&(a, b)| [a, b]));
        breaks.sort_by(f32::total_cmp);
        breaks.dedup();
        let elems: Vec<Elem> = breaks
            .windows(2)
            .map(|w| {
                let m = (w[0] + w[1]) * 0.5;
                Elem {
                    a: w[0],
                    b: w[1],
                    lo_side: side_room(rects, line, m, true),
                    hi_side: side_room(rects, line, m, false),
                    door: doors.iter().any(|&(a, b)| a < m && m < b),
                }
            })
            .filter(|e| e.lo_side.is_some() || e.hi_side.is_some())
            .collect();
        WallLine {
            line,
            km,
            doors,
            elems,
        }
    }

    /// Whether `v` along the line is a door jamb.
    fn is_door_edge(&self, v: f32) -> bool {
        self.doors.iter().any(|&(a, b)| a == v || b == v)
    }

    /// Emits one interval: a lintel over a door, else a wall piece.
    fn emit(&self, b: &mut Builder, style: &WallStyle, e: &Elem) {
        let mats = ((style.region_mat)(e.lo_side), (style.region_mat)(e.hi_side));
        if e.door {
            self.lintel(b, style, e, mats);
        } else {
            self.wall_piece(b, style, e, mats);
        }
    }

    /// A lintel over a door: its two sides (low- and high-side materials `mats`) and the
    /// underside in trim.
    fn lintel(&self, b: &mut Builder, style: &WallStyle, e: &Elem, (ml, mh): (u32, u32)) {
        let (km, t2, h, dh) = (self.km, style.t2, style.h, style.dh);
        let pt = |al, ac, y| self.line.pt(al, ac, y);
        let (n_ac, _) = self.line.normals();
        for (ac, n, m) in [(km - t2, -n_ac, ml), (km + t2, n_ac, mh)] {
            b.quad(
                [
                    pt(e.a, ac, dh),
                    pt(e.b, ac, dh),
                    pt(e.b, ac, h),
                    pt(e.a, ac, h),
                ],
                n,
                m,
                1.0,
            );
        }
        b.quad(
            [
                pt(e.a, km - t2, dh),
                pt(e.b, km - t2, dh),
                pt(e.b, km + t2, dh),
                pt(e.a, km + t2, dh),
            ],
            Vec3::NEG_Y,
            style.trim,
            1.0,
        );
    }

    /// A full-height wall piece: its two sides (low- and high-side materials `mats`), pulled
    /// back by half the thickness at corners, and trim reveals at door jambs.
    fn wall_piece(&self, b: &mut Builder, style: &WallStyle, e: &Elem, (ml, mh): (u32, u32)) {
        let (km, t2, h, dh) = (self.km, style.t2, style.h, style.dh);
        let pt = |al, ac, y| self.line.pt(al, ac, y);
        let (n_ac, n_al) = self.line.normals();
        let (door_a, door_b) = (self.is_door_edge(e.a), self.is_door_edge(e.b));
        let s = if door_a { e.a } else { e.a + t2 };
        let f = if door_b { e.b } else { e.b - t2 };
        for (ac, n, m) in [(km - t2, -n_ac, ml), (km + t2, n_ac, mh)] {
            b.quad(
                [pt(s, ac, 0.0), pt(f, ac, 0.0), pt(f, ac, h), pt(s, ac, h)],
                n,
                m,
                1.0,
            );
        }
        for (al, n, open) in [(s, -n_al, door_a), (f, n_al, door_b)] {
            if open {
                b.quad(
                    [
                        pt(al, km - t2, 0.0),
                        pt(al, km + t2, 0.0),
                        pt(al, km + t2, dh),
                        pt(al, km - t2, dh),
                    ],
                    n,
                    style.trim,
                    1.0,
                );
            }
        }
    }
}

/// The room on the low (`on_low`) or high side of the line at `m` metres along it, if any.
fn side_room(rects: &[GRect], line: Line, m: f32, on_low: bool) -> Option<usize> {
    rects.iter().position(|r| {
        let (a, b) = line.edge(r);
        let on = if on_low {
            line.on_low_side(r)
        } else {
            line.on_high_side(r)
        };
        on && (a as f32 * GRID) < m && m < (b as f32 * GRID)
    })
}

/// Every room corner, in grid units, sorted and unique.
fn room_corners(rects: &[GRect]) -> Vec<(i32, i32)> {
    let mut corners: Vec<(i32, i32)> = rects
        .iter()
        .flat_map(|r| [(r.x0, r.z0), (r.x1, r.z0), (r.x0, r.z1), (r.x1, r.z1)])
        .collect();
    corners.sort_unstable();
    corners.dedup();
    corners
}

/// The post at corner `(gx, gz)`: a face each way no wall leaves the corner, in the material of
/// the region it faces.
fn corner_post(b: &mut Builder, rects: &[GRect], style: &WallStyle, gx: i32, gz: i32) {
    let (t2, h) = (style.t2, style.h);
    let (x2, z2) = (2 * gx, 2 * gz);
    let (x, z) = (gx as f32 * GRID, gz as f32 * GRID);
    // (direction, the two sample points either side of the would-be wall there).
    let dirs = [
        (Vec3::X, (x2 + 1, z2 - 1), (x2 + 1, z2 + 1)),
        (Vec3::NEG_X, (x2 - 1, z2 - 1), (x2 - 1, z2 + 1)),
        (Vec3::Z, (x2 - 1, z2 + 1), (x2 + 1, z2 + 1)),
        (Vec3::NEG_Z, (x2 - 1, z2 - 1), (x2 + 1, z2 - 1)),
    ];
    for (n, p, q) in dirs {
        let (rp, rq) = (region2(rects, p.0, p.1), region2(rects, q.0, q.1));
        if rp != rq {
            continue; // a wall leaves the corner this way and covers the face
        }
        let c = Vec3::new(x, 0.0, z) + n * t2;
        let side = Vec3::new(n.z, 0.0, n.x) * t2;
        let up = Vec3::Y * h;
        b.quad(
            [c - side, c + side, c + side + up, c - side + up],
            n,
            (style.region_mat)(rp),
            1.0,
        );
    }
}
