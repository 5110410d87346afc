//! Furniture: placing each room's items from the [`catalog`] against walls or freestanding,
//! away from doors and each other, with a flood fill that keeps every doorway of the room
//! reachable; then emitting each item's boxes into the mesh.

use glam::Vec3;
use rand::Rng;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64Mcg;

use super::layout::Rect;
use super::mesh::Builder;
use super::{
    AGENT_RADIUS, FREE_AROUND, FURNITURE_UV_SCALE, OBJECT_GAP, ProcgenConfig, WALK_CELL, WALL_GAP,
};
use crate::catalog::{self, Category, Dims, Placement, Shape, Tint};

/// A placed object: category, colour, size, centre and quarter turns.
pub(super) struct Placed {
    pub(super) cat: &'static Category,
    pub(super) color: &'static str,
    dims: Dims,
    center: [f32; 2],
    rot: u8,
    foot: Rect,
    margin: f32,
}

/// Rotates a local `(x, z)` by `k` quarter turns counter-clockwise seen from above (exact).
fn rot(k: u8, x: f32, z: f32) -> (f32, f32) {
    match k % 4 {
        0 => (x, z),
        1 => (z, -x),
        2 => (-x, -z),
        _ => (-z, x),
    }
}

pub(super) fn emit_object(b: &mut Builder, p: &Placed) {
    for part in p.cat.build(p.dims) {
        let color = match part.tint {
            Tint::Primary => p.color,
            Tint::Fixed(c) => c,
        };
        let mat = b.color_material(color);
        match part.shape {
            Shape::Box { min, max, open_top } => {
                let (ax, az) = rot(p.rot, min.x, min.z);
                let (bx, bz) = rot(p.rot, max.x, max.z);
                let lo = Vec3::new(p.center[0] + ax.min(bx), min.y, p.center[1] + az.min(bz));
                let hi = Vec3::new(p.center[0] + ax.max(bx), max.y, p.center[1] + az.max(bz));
                b.aabox(lo, hi, open_top, mat, FURNITURE_UV_SCALE);
            }
            Shape::Prism {
                center,
                radius,
                y0,
                y1,
                sides,
            } => {
                let (cx, cz) = rot(p.rot, center[0], center[1]);
                let table: &[[f32; 2]] = if sides == 6 {
                    &catalog::HEXAGON
                } else {
                    &catalog::OCTAGON
                };
                let c = [p.center[0] + cx, p.center[1] + cz];
                b.prism(c, radius, y0, y1, table, mat);
            }
        }
    }
}

/// Places the furniture of one room (see the module docs for the rules).
pub(super) fn furnish(
    room: &Rect,
    ty: &str,
    zones: &[Rect],
    thresholds: &[Rect],
    cfg: &ProcgenConfig,
    rng: &mut Pcg64Mcg,
) -> Vec<Placed> {
    let Some(f) = catalog::furnishing(ty) else {
        return Vec::new();
    };
    let inner = room.expand(-(cfg.wall_thickness * 0.5 + WALL_GAP));
    let area = (room.x1 - room.x0) * (room.z1 - room.z0);
    let hallway = ty == "hallway";
    let mut target = ((area / 5.0).round() as i32 + rng.random_range(-1..=1))
        .clamp(cfg.min_furniture as i32, cfg.max_furniture as i32) as usize;
    if hallway {
        target = target.min(2);
    } else if ty == "storage room" {
        target = target.min(3);
    }
    let mut optional = f.optional.to_vec();
    optional.shuffle(rng);
    let mut placed: Vec<Placed> = Vec::new();
    // Required groups first: the first alternative that fits.
    for group in f.required {
        for name in *group {
            let Some(cat) = catalog::category(name) else {
                continue;
            };
            if let Some(p) = try_place(cat, true, &inner, zones, thresholds, &placed, rng) {
                placed.push(p);
                break;
            }
        }
    }
    for name in &optional {
        if placed.len() >= target {
            break;
        }
        let Some(cat) = catalog::category(name) else {
            continue;
        };
        if hallway && !cat.small {
            continue;
        }
        if let Some(p) = try_place(cat, false, &inner, zones, thresholds, &placed, rng) {
            placed.push(p);
        }
    }
    placed
}

/// Footprint, centre and turns of an against-wall item of `dims` on `wall` (0: the low-z wall,
/// then counter-clockwise: low-x, high-z, high-x) at fraction `u` of the free run along it.
fn on_wall(inner: &Rect, dims: Dims, wall: u8, u: f32) -> Option<([f32; 2], Rect)> {
    let (lo, hi, room_depth) = if wall.is_multiple_of(2) {
        (inner.x0, inner.x1, inner.z1 - inner.z0)
    } else {
        (inner.z0, inner.z1, inner.x1 - inner.x0)
    };
    if dims.w > hi - lo || dims.d > room_depth {
        return None;
    }
    let p = lo + dims.w * 0.5 + (hi - lo - dims.w) * u;
    let (cx, cz) = match wall {
        0 => (p, inner.z0 + dims.d * 0.5),
        1 => (inner.x0 + dims.d * 0.5, p),
        2 => (p, inner.z1 - dims.d * 0.5),
        _ => (inner.x1 - dims.d * 0.5, p),
    };
    let (hx, hz) = if wall.is_multiple_of(2) {
        (dims.w * 0.5, dims.d * 0.5)
    } else {
        (dims.d * 0.5, dims.w * 0.5)
    };
    let foot = Rect {
        x0: cx - hx,
        x1: cx + hx,
        z0: cz - hz,
        z1: cz + hz,
    };
    Some(([cx, cz], foot))
}

/// Footprint and centre of a freestanding item of `dims` turned `r` quarter turns, at
/// fractions `(u, v)` of the region that keeps [`FREE_AROUND`] to the walls.
fn free_standing(inner: &Rect, dims: Dims, r: u8, u: f32, v: f32) -> Option<([f32; 2], Rect)> {
    let (fw, fd) = if r.is_multiple_of(2) {
        (dims.w, dims.d)
    } else {
        (dims.d, dims.w)
    };
    let region = Rect {
        x0: inner.x0 + FREE_AROUND + fw * 0.5,
        x1: inner.x1 - FREE_AROUND - fw * 0.5,
        z0: inner.z0 + FREE_AROUND + fd * 0.5,
        z1: inner.z1 - FREE_AROUND - fd * 0.5,
    };
    if region.is_empty() {
        return None;
    }
    let cx = region.x0 + (region.x1 - region.x0) * u;
    let cz = region.z0 + (region.z1 - region.z0) * v;
    let foot = Rect {
        x0: cx - fw * 0.5,
        x1: cx + fw * 0.5,
        z0: cz - fd * 0.5,
        z1: cz + fd * 0.5,
    };
    Some(([cx, cz], foot))
}

/// Places one item of `cat`: random tries first (shrinking towards the smallest size), then,
/// for `required` items, an exhaustive scan of every wall at the smallest size (freestanding
/// categories may then stand against a wall) before giving up.
fn try_place(
    cat: &'static Category,
    required: bool,
    inner: &Rect,
    zones: &[Rect],
    thresholds: &[Rect],
    placed: &[Placed],
    rng: &mut Pcg64Mcg,
) -> Option<Placed> {
    const ATTEMPTS: u32 = 40;
    let fits = |foot: &Rect, margin: f32| {
        inner.expand(1e-4).contains(foot)
            && !zones.iter().any(|z| z.intersects(foot))
            && !placed
                .iter()
                .any(|o| o.foot.expand(o.margin.max(margin)).intersects(foot))
            && walkable(inner, thresholds, placed, foot)
    };
    let mut found: Option<(Dims, [f32; 2], u8, Rect, f32)> = None;
    for attempt in 0..ATTEMPTS {
        // Later attempts shrink towards the smallest size, which fits more rooms.
        let shrink = attempt as f32 / ATTEMPTS as f32;
        let pick = |rng: &mut Pcg64Mcg, (lo, hi): (f32, f32)| {
            let v: f32 = rng.random_range(0.0..=1.0);
            lo + (hi - lo) * v * (1.0 - shrink)
        };
        let dims = Dims {
            w: pick(rng, cat.width),
            d: pick(rng, cat.depth),
            h: pick(rng, cat.height),
        };
        let r = rng.random_range(0..4u8);
        let (u, v): (f32, f32) = (rng.random_range(0.0..=1.0), rng.random_range(0.0..=1.0));
        let (cand, margin) = match cat.placement {
            Placement::Freestanding => (free_standing(inner, dims, r, u, v), FREE_AROUND),
            Placement::AgainstWall => (on_wall(inner, dims, r, u), OBJECT_GAP),
        };
        if let Some((center, foot)) = cand
            && fits(&foot, margin)
        {
            found = Some((dims, center, r, foot, margin));
            break;
        }
    }
    if found.is_none() && required {
        let dims = Dims {
            w: cat.width.0,
            d: cat.depth.0,
            h: cat.height.0,
        };
        let mut options = Vec::new();
        for wall in 0..4u8 {
            const STEPS: u32 = 60;
            for k in 0..=STEPS {
                if let Some((center, foot)) = on_wall(inner, dims, wall, k as f32 / STEPS as f32)
                    && fits(&foot, OBJECT_GAP)
                {
                    options.push((dims, center, wall, foot, OBJECT_GAP));
                }
            }
        }
        if !options.is_empty() {
            found = Some(options[rng.random_range(0..options.len())]);
        }
    }
    let (dims, center, rot, foot, margin) = found?;
    let color = cat.colors[rng.random_range(0..cat.colors.len())];
    Some(Placed {
        cat,
        color,
        dims,
        center,
        rot,
        foot,
        margin,
    })
}

/// Whether, with `extra` added to `placed`, an agent of [`AGENT_RADIUS`] can still get from each
/// doorway threshold of the room to every other (a flood fill on a [`WALK_CELL`] grid).
fn walkable(inner: &Rect, thresholds: &[Rect], placed: &[Placed], extra: &Rect) -> bool {
    let nx = ((inner.x1 - inner.x0) / WALK_CELL).floor().max(1.0) as usize;
    let nz = ((inner.z1 - inner.z0) / WALK_CELL).floor().max(1.0) as usize;
    let center = |i: usize, j: usize| {
        (
            inner.x0 + (i as f32 + 0.5) * WALK_CELL,
            inner.z0 + (j as f32 + 0.5) * WALK_CELL,
        )
    };
    let wall_clear = AGENT_RADIUS - WALL_GAP;
    let blocked = |x: f32, z: f32| {
        let inside = |r: &Rect| r.x0 < x && x < r.x1 && r.z0 < z && z < r.z1;
        x < inner.x0 + wall_clear
            || x > inner.x1 - wall_clear
            || z < inner.z0 + wall_clear
            || z > inner.z1 - wall_clear
            || inside(&extra.expand(AGENT_RADIUS))
            || placed.iter().any(|o| inside(&o.foot.expand(AGENT_RADIUS)))
    };
    let mut free = vec![false; nx * nz];
    for j in 0..nz {
        for i in 0..nx {
            let (x, z) = center(i, j);
            free[j * nx + i] = !blocked(x, z);
        }
    }
    // Threshold cells: free cells inside each threshold strip (clipped to the room).
    let cells_in = |r: &Rect| -> Vec<usize> {
        let mut v = Vec::new();
        for j in 0..nz {
            for i in 0..nx {
                let (x, z) = center(i, j);
                if r.x0 <= x && x <= r.x1 && r.z0 <= z && z <= r.z1 && free[j * nx + i] {
                    v.push(j * nx + i);
                }
            }
        }
        v
    };
    let groups: Vec<Vec<usize>> = thresholds.iter().map(cells_in).collect();
    if groups.iter().any(|g| g.is_empty()) {
        return false;
    }
    let Some(&start) = groups.first().and_then(|g| g.first()) else {
        return true;
    };
    let mut seen = vec![false; nx * nz];
    let mut stack = vec![start];
    seen[start] = true;
    while let Some(c) = stack.pop() {
        let (i, j) = (c % nx, c / nx);
        let mut push = |n: usize| {
            if free[n] && !seen[n] {
                seen[n] = true;
                stack.push(n);
            }
        };
        if i > 0 {
            push(c - 1);
        }
        if i + 1 < nx {
            push(c + 1);
        }
        if j > 0 {
            push(c - nx);
        }
        if j + 1 < nz {
            push(c + nx);
        }
    }
    groups.iter().all(|g| g.iter().any(|&c| seen[c]))
}
