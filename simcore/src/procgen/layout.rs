//! The floor plan: a rectangular footprint split into rooms by recursive BSP on the
//! [`GRID`](super::GRID) (exact integer arithmetic), the walls rooms share, the check that they
//! connect every room, and the room types.

use rand::Rng;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64Mcg;

use super::doors::make_doors;
use super::{CLEAR_EXTRA, CORE_TYPES, Door, EXTRA_TYPES, GRID, ProcgenConfig};

/// A rectangle in grid units (exact integer arithmetic for the layout).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct GRect {
    pub(super) x0: i32,
    pub(super) z0: i32,
    pub(super) x1: i32,
    pub(super) z1: i32,
}

impl GRect {
    fn w(&self) -> i32 {
        self.x1 - self.x0
    }
    fn d(&self) -> i32 {
        self.z1 - self.z0
    }
    fn area(&self) -> i32 {
        self.w() * self.d()
    }
    pub(super) fn to_m(self) -> Rect {
        Rect {
            x0: self.x0 as f32 * GRID,
            z0: self.z0 as f32 * GRID,
            x1: self.x1 as f32 * GRID,
            z1: self.z1 as f32 * GRID,
        }
    }
}

/// A rectangle in metres in the XZ plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Rect {
    pub(super) x0: f32,
    pub(super) z0: f32,
    pub(super) x1: f32,
    pub(super) z1: f32,
}

impl Rect {
    pub(super) fn expand(&self, m: f32) -> Rect {
        Rect {
            x0: self.x0 - m,
            z0: self.z0 - m,
            x1: self.x1 + m,
            z1: self.z1 + m,
        }
    }
    /// Overlap with positive area (touching edges do not count).
    pub(super) fn intersects(&self, o: &Rect) -> bool {
        self.x0 < o.x1 && o.x0 < self.x1 && self.z0 < o.z1 && o.z0 < self.z1
    }
    pub(super) fn contains(&self, o: &Rect) -> bool {
        self.x0 <= o.x0 && o.x1 <= self.x1 && self.z0 <= o.z0 && o.z1 <= self.z1
    }
    pub(super) fn is_empty(&self) -> bool {
        self.x0 > self.x1 || self.z0 > self.z1
    }
}

/// Where two rooms share a wall: on the line `coord` (x if `x_line`, else z), over `lo..hi`
/// (grid units); `neg` is the room on the lower-coordinate side.
#[derive(Clone, Copy, Debug)]
pub(super) struct Shared {
    pub(super) neg: usize,
    pub(super) pos: usize,
    pub(super) x_line: bool,
    pub(super) coord: i32,
    pub(super) lo: i32,
    pub(super) hi: i32,
}

fn shared_wall(rects: &[GRect], i: usize, j: usize) -> Option<Shared> {
    let (a, b) = (rects[i], rects[j]);
    let (neg, pos, x_line, coord) = if a.x1 == b.x0 {
        (i, j, true, a.x1)
    } else if b.x1 == a.x0 {
        (j, i, true, b.x1)
    } else if a.z1 == b.z0 {
        (i, j, false, a.z1)
    } else if b.z1 == a.z0 {
        (j, i, false, b.z1)
    } else {
        return None;
    };
    let (lo, hi) = if x_line {
        (a.z0.max(b.z0), a.z1.min(b.z1))
    } else {
        (a.x0.max(b.x0), a.x1.min(b.x1))
    };
    (hi > lo).then_some(Shared {
        neg,
        pos,
        x_line,
        coord,
        lo,
        hi,
    })
}

pub(super) struct Layout {
    pub(super) rects: Vec<GRect>,
    pub(super) types: Vec<&'static str>,
    pub(super) doors: Vec<Door>,
}

pub(super) fn make_layout(rng: &mut Pcg64Mcg, cfg: &ProcgenConfig) -> Layout {
    let n = rng.random_range(cfg.min_rooms..=cfg.max_rooms) as usize;
    let min_g = (cfg.min_room_side / GRID).ceil() as i32;
    let max_g = ((cfg.max_room_side / GRID).floor() as i32).max(2 * min_g);
    let need = ((cfg.door_width + CLEAR_EXTRA) / GRID - 1e-3).ceil() as i32;
    let mut rects = None;
    for _ in 0..200 {
        if let Some(r) = bsp(rng, n, min_g, max_g)
            && let Some(edges) = connected_adjacency(&r, need)
        {
            rects = Some((r, edges));
            break;
        }
    }
    // A row of minimal rooms is always valid; reaching it would take an absurd config.
    let (rects, edges) = rects.unwrap_or_else(|| {
        let r: Vec<GRect> = (0..n as i32)
            .map(|i| GRect {
                x0: i * min_g,
                z0: 0,
                x1: (i + 1) * min_g,
                z1: min_g,
            })
            .collect();
        let e = connected_adjacency(&r, need).unwrap_or_default();
        (r, e)
    });
    let types = assign_types(rng, &rects);
    let doors = make_doors(rng, &rects, &types, &edges, cfg);
    Layout {
        rects,
        types,
        doors,
    }
}

/// Splits a random footprint into `n` rooms by recursive BSP, or `None` if some room comes out
/// longer than `max_g`.
fn bsp(rng: &mut Pcg64Mcg, n: usize, min_g: i32, max_g: i32) -> Option<Vec<GRect>> {
    let per_room: f32 = rng.random_range(10.0..17.0);
    let area = per_room * n as f32;
    let aspect: f32 = rng.random_range(1.0..1.7);
    let w = (area * aspect).sqrt();
    let mut gw = ((w / GRID).round() as i32).max(min_g);
    let mut gd = ((area / w / GRID).round() as i32).max(min_g);
    if rng.random_bool(0.5) {
        std::mem::swap(&mut gw, &mut gd);
    }
    let mut leaves = vec![GRect {
        x0: 0,
        z0: 0,
        x1: gw,
        z1: gd,
    }];
    while leaves.len() < n {
        let mut best: Option<usize> = None;
        for (i, l) in leaves.iter().enumerate() {
            if l.w().max(l.d()) >= 2 * min_g && best.is_none_or(|b| l.area() > leaves[b].area()) {
                best = Some(i);
            }
        }
        let i = best?;
        let l = leaves[i];
        let (can_x, can_z) = (l.w() >= 2 * min_g, l.d() >= 2 * min_g);
        let split_x = match (can_x, can_z) {
            (true, true) if l.w() == l.d() => rng.random_bool(0.5),
            (true, true) => l.w() > l.d(),
            (x, _) => x,
        };
        let len = if split_x { l.w() } else { l.d() };
        let cut = rng.random_range(min_g..=len - min_g);
        let (a, b) = if split_x {
            (
                GRect {
                    x1: l.x0 + cut,
                    ..l
                },
                GRect {
                    x0: l.x0 + cut,
                    ..l
                },
            )
        } else {
            (
                GRect {
                    z1: l.z0 + cut,
                    ..l
                },
                GRect {
                    z0: l.z0 + cut,
                    ..l
                },
            )
        };
        leaves[i] = a;
        leaves.insert(i + 1, b);
    }
    leaves
        .iter()
        .all(|l| l.w() <= max_g && l.d() <= max_g)
        .then_some(leaves)
}

/// The walls long enough for a door (at least `need` grid units), if they connect all rooms.
fn connected_adjacency(rects: &[GRect], need: i32) -> Option<Vec<Shared>> {
    let mut edges = Vec::new();
    for i in 0..rects.len() {
        for j in i + 1..rects.len() {
            if let Some(s) = shared_wall(rects, i, j)
                && s.hi - s.lo >= need
            {
                edges.push(s);
            }
        }
    }
    let mut seen = vec![false; rects.len()];
    let mut stack = vec![0usize];
    seen[0] = true;
    while let Some(r) = stack.pop() {
        for e in &edges {
            for (a, b) in [(e.neg, e.pos), (e.pos, e.neg)] {
                if a == r && !seen[b] {
                    seen[b] = true;
                    stack.push(b);
                }
            }
        }
    }
    seen.iter().all(|&s| s).then_some(edges)
}

/// Distinct room types for the rooms: the living room, kitchen, bedroom and bathroom first, then
/// random extras; the hallway goes to the most elongated room, and big types to big rooms.
fn assign_types(rng: &mut Pcg64Mcg, rects: &[GRect]) -> Vec<&'static str> {
    let n = rects.len();
    let mut types: Vec<&'static str> = if n >= CORE_TYPES.len() {
        let mut extras = EXTRA_TYPES.to_vec();
        extras.shuffle(rng);
        let mut t = CORE_TYPES.to_vec();
        t.extend(extras.into_iter().take(n - CORE_TYPES.len()));
        t
    } else {
        let mut rest = CORE_TYPES[1..].to_vec();
        rest.shuffle(rng);
        let mut t = vec![CORE_TYPES[0]];
        t.extend(rest.into_iter().take(n.saturating_sub(1)));
        t
    };
    let mut out = vec![""; n];
    let mut free: Vec<usize> = (0..n).collect();
    if let Some(h) = types.iter().position(|t| *t == "hallway") {
        types.remove(h);
        // Most elongated: the largest long/short ratio (compared exactly by cross-multiplying).
        let key = |r: &GRect| (r.w().max(r.d()), r.w().min(r.d()));
        let mut best = 0;
        for k in 1..free.len() {
            let (l1, s1) = key(&rects[free[k]]);
            let (l0, s0) = key(&rects[free[best]]);
            if l1 * s0 > l0 * s1 {
                best = k;
            }
        }
        out[free.remove(best)] = "hallway";
    }
    let pref = |t: &str| match t {
        "living room" => 6.0,
        "bedroom" | "dining room" => 4.5,
        "kitchen" => 4.0,
        "guest bedroom" => 3.5,
        "office" => 3.0,
        "bathroom" | "laundry room" => 1.5,
        _ => 1.0,
    };
    let mut scored: Vec<(f32, &'static str)> = types
        .into_iter()
        .map(|t| (pref(t) + rng.random_range(0.0..2.0f32), t))
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    free.sort_by_key(|&i| std::cmp::Reverse(rects[i].area()));
    for ((_, t), i) in scored.into_iter().zip(free) {
        out[i] = t;
    }
    out
}
