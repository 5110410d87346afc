//! Doorways: the [`Door`] type, the door tree over the room adjacency graph (plus maybe one
//! extra door), and the zones around each door that furniture keeps out of.

use rand::Rng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use super::layout::{GRect, Rect, Shared};
use super::{
    CLEAR_DEPTH, CLEAR_EXTRA, CORNER_GAP, DOOR_LINE_KEEPOUT, DOOR_MARGIN, GRID, PRIVATE_TYPES,
    ProcgenConfig,
};

/// A doorway between two rooms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Door {
    /// The two rooms: `rooms[0]` on the lower-coordinate side of the wall.
    pub rooms: [u32; 2],
    /// One end of the opening on the wall centre line, `[x, z]`.
    pub start: [f32; 2],
    /// The other end (greater along the wall).
    pub end: [f32; 2],
}

impl Door {
    /// Centre of the opening, `[x, z]`.
    pub fn center(&self) -> [f32; 2] {
        [
            (self.start[0] + self.end[0]) * 0.5,
            (self.start[1] + self.end[1]) * 0.5,
        ]
    }

    /// Whether the wall is a line of constant x (so one walks through along x).
    pub fn on_x_line(&self) -> bool {
        self.start[0] == self.end[0]
    }

    /// `(constant coordinate, lo, hi)` along the wall.
    pub(super) fn span(&self) -> (f32, f32, f32) {
        if self.on_x_line() {
            (self.start[0], self.start[1], self.end[1])
        } else {
            (self.start[1], self.start[0], self.end[0])
        }
    }
}

/// Doors along a random spanning tree of the adjacency graph, plus maybe one extra. Kruskal
/// over randomly weighted edges, with edges into private rooms weighed last so those rooms
/// become leaves when the graph allows it.
pub(super) fn make_doors(
    rng: &mut Pcg64Mcg,
    rects: &[GRect],
    types: &[&str],
    edges: &[Shared],
    cfg: &ProcgenConfig,
) -> Vec<Door> {
    let private = |r: usize| types.get(r).is_some_and(|t| PRIVATE_TYPES.contains(t));
    let mut keyed: Vec<(f32, usize)> = edges
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let penalty = (private(e.neg) as u8 + private(e.pos) as u8) as f32;
            (rng.random_range(0.0..1.0f32) + 2.0 * penalty, i)
        })
        .collect();
    keyed.sort_by(|a, b| a.0.total_cmp(&b.0));
    let order: Vec<usize> = keyed.into_iter().map(|(_, i)| i).collect();
    let mut parent: Vec<usize> = (0..rects.len()).collect();
    fn find(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    let mut chosen = Vec::new();
    let mut spare = Vec::new();
    for &e in &order {
        let (a, b) = (
            find(&mut parent, edges[e].neg),
            find(&mut parent, edges[e].pos),
        );
        if a != b {
            parent[a] = b;
            chosen.push(e);
        } else if !private(edges[e].neg) && !private(edges[e].pos) {
            spare.push(e);
        }
    }
    if let Some(&e) = spare.get(rng.random_range(0..spare.len().max(1)))
        && rng.random_bool(cfg.extra_door_prob as f64)
    {
        chosen.push(e);
    }
    chosen.sort_unstable();
    chosen
        .into_iter()
        .map(|e| {
            let s = edges[e];
            let (lo, hi) = (s.lo as f32 * GRID, s.hi as f32 * GRID);
            let w = cfg.door_width;
            let free = (hi - lo - 2.0 * DOOR_MARGIN - w).max(0.0);
            let c = if rng.random_bool(0.5) {
                (lo + hi) * 0.5
            } else {
                lo + DOOR_MARGIN + w * 0.5 + rng.random_range(0.0..=free)
            };
            let (a, b) = (c - w * 0.5, c + w * 0.5);
            let k = s.coord as f32 * GRID;
            let (start, end) = if s.x_line {
                ([k, a], [k, b])
            } else {
                ([a, k], [b, k])
            };
            Door {
                rooms: [s.neg as u32, s.pos as u32],
                start,
                end,
            }
        })
        .collect()
}

/// Builds a rect from coordinates along and across a wall line.
fn line_rect(x_line: bool, along: (f32, f32), across: (f32, f32)) -> Rect {
    if x_line {
        Rect {
            x0: across.0,
            x1: across.1,
            z0: along.0,
            z1: along.1,
        }
    } else {
        Rect {
            x0: along.0,
            x1: along.1,
            z0: across.0,
            z1: across.1,
        }
    }
}

/// The keep-out zones of a door: the clearance zone on both sides (extended to a room corner
/// when it ends closer than [`CORNER_GAP`] to it) and a band around the door line.
pub(super) fn door_zones(d: &Door, rooms: &[Rect], cfg: &ProcgenConfig) -> Vec<Rect> {
    let (k, lo, hi) = d.span();
    let x_line = d.on_x_line();
    let c = (lo + hi) * 0.5;
    let hw = (cfg.door_width + CLEAR_EXTRA) * 0.5;
    let mut out = Vec::with_capacity(3);
    for (side, &r) in d.rooms.iter().enumerate() {
        let Some(room) = rooms.get(r as usize) else {
            continue;
        };
        let (r_lo, r_hi) = if x_line {
            (room.z0, room.z1)
        } else {
            (room.x0, room.x1)
        };
        let (mut a, mut b) = (c - hw, c + hw);
        if a - r_lo < CORNER_GAP {
            a = r_lo;
        }
        if r_hi - b < CORNER_GAP {
            b = r_hi;
        }
        let across = if side == 0 {
            (k - CLEAR_DEPTH, k)
        } else {
            (k, k + CLEAR_DEPTH)
        };
        out.push(line_rect(x_line, (a, b), across));
    }
    out.push(line_rect(
        x_line,
        (lo - DOOR_LINE_KEEPOUT, hi + DOOR_LINE_KEEPOUT),
        (k - DOOR_LINE_KEEPOUT, k + DOOR_LINE_KEEPOUT),
    ));
    out
}

/// The strip just inside `room` in front of door `d`, where the walkability check starts.
pub(super) fn threshold(d: &Door, room: &Rect) -> Rect {
    let (k, lo, hi) = d.span();
    let x_line = d.on_x_line();
    let inside = if x_line {
        (room.x0 + room.x1) * 0.5 > k
    } else {
        (room.z0 + room.z1) * 0.5 > k
    };
    let across = if inside {
        (k + 0.3, k + 0.6)
    } else {
        (k - 0.6, k - 0.3)
    };
    line_rect(x_line, (lo, hi), across)
}
