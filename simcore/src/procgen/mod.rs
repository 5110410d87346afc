//! Procedural apartments: the stand-in for Matterport3D scans.
//!
//! An apartment is 3–8 rectangular rooms of distinct types that tile a rectangular footprint
//! (recursive BSP splits on a 0.25 m grid), joined by doorways along a random spanning tree of
//! the room adjacency graph plus an occasional extra door, with walls, lintels, floors, ceilings
//! and box-composite furniture from [`crate::catalog`]. Everything follows from one `u64` seed
//! through `Pcg64Mcg` streams, integer layout arithmetic and basic IEEE float operations only,
//! so a scene is bit-identical on every machine and thread count.
//!
//! # Splits and seeds
//!
//! As in VLN-CE, `val_seen` episodes live in the *training* scenes: [`scene_seed`] and
//! [`scene_id`] map [`Split::ValSeen`] onto exactly the scenes of [`Split::Train`], while
//! `val_unseen` and `test` get scene seeds of their own (`tag << 32 | index` with distinct tags,
//! so the ranges are disjoint for every `u32` index). Episodes are sampled later from
//! [`episode_seed_base`], which is distinct for all four splits.
//!
//! # Geometry contract (what the renderer and navmesh rely on)
//!
//! * Triangles are counter-clockwise seen from the side they face; materials are single-sided.
//! * Room rectangles meet on wall centre lines. Walls are boxes of `wall_thickness` centred on
//!   those lines, split into pieces so that each side face sees exactly one room (that room's
//!   wall material) or the outside (the exterior material): no duplicated coplanar faces.
//!   Every room corner gets a square post the size of the wall thickness, and pieces stop at
//!   the posts, so corners and T-junctions are closed without overlapping faces.
//! * Doorways are full-thickness gaps of `door_width` up to `door_height`, with a lintel box
//!   above. Floors run to the wall centre lines, so the two rooms' floors meet under every
//!   doorway and the floor is continuous through it.
//! * Faces that can never be seen (wall tops against the ceiling, bottoms on the floor) are
//!   omitted.
//!
//! # Furniture rules
//!
//! Each room gets 2–6 objects (by floor area; at most 2 in a hallway, small items only), its
//! required categories first (see [`crate::catalog::FURNISHINGS`]). Items stand back to a wall
//! facing into the room, turned by quarter turns only so their AABBs are exact, or freestanding
//! with 0.8 m free around. Footprints keep 0.1 m apart and stay out of every door's clearance zone
//! (door width + 0.6 m wide, 1.2 m deep on both sides, extended to a room corner closer than
//! 0.6 m so corners next to doors stay empty) and 0.35 m away from every door line. A flood
//! fill on a 0.1 m grid keeps all doorways of a room mutually reachable for a 0.2 m agent.
//!
//! # Segments
//!
//! * Triangles come in segments: one `Structure` segment (walls, lintels, posts), one
//!   `Room(i)` segment per room (its floor and ceiling), one `Object(i)` segment per object.
//!
//! # Files
//!
//! * `config.rs`: [`ProcgenConfig`], its validation and the clamping generation uses.
//! * `split.rs`: [`Split`], scene seeds and ids per split, episode seed ranges.
//! * `layout.rs`: the room rectangles (BSP on the grid), their adjacency and room types.
//! * `doors.rs`: [`Door`], the door tree and the keep-out zones around doors.
//! * `mesh.rs`: the mesh builder (quads, boxes, deduplicated materials and textures, UVs,
//!   per-room palettes).
//! * `walls.rs`: the wall pieces, posts and lintels of a layout.
//! * `furniture.rs`: furniture placement and its walkability check.
//! * this file: the tuning constants, [`build_apartment`] (which strings the steps together)
//!   and the per-aspect random streams.

mod config;
mod doors;
mod furniture;
mod layout;
mod mesh;
mod split;
#[cfg(test)]
mod tests;
mod walls;

use glam::Vec3;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

use crate::scene::{Object, Room, Scene, Segment, SegmentLabel};
use crate::texture::TextureKind;

pub use config::ProcgenConfig;
pub use doors::Door;
pub use split::{
    Split, UnknownSplit, episode_seed_base, generate_split_scene, scene_id, scene_seed,
};

use doors::{door_zones, threshold};
use furniture::{emit_object, furnish};
use layout::{Rect, make_layout};
use mesh::{Builder, Surface};
use walls::build_walls;

// The tuning constants live here, private, because several of the files below use them (child
// modules see their parent's private items).

/// Layout grid step in metres; every room corner lies on it.
const GRID: f32 = 0.25;
/// Minimum distance from a door to the ends of the shared wall.
const DOOR_MARGIN: f32 = 0.3;
/// Extra width of the door clearance zone (half on each side of the door).
const CLEAR_EXTRA: f32 = 0.6;
/// Depth of the door clearance zone on each side of the wall.
const CLEAR_DEPTH: f32 = 1.2;
/// Nothing within this distance of any door line.
const DOOR_LINE_KEEPOUT: f32 = 0.35;
/// A clearance zone that ends closer than this to a room corner is extended to the corner, so
/// nothing is squeezed into a corner next to a door.
const CORNER_GAP: f32 = 0.6;
/// Room types that are entered from one other room wherever the layout allows (they become
/// leaves of the door tree and never get the extra door), which also leaves their few walls
/// free for furniture.
const PRIVATE_TYPES: [&str; 3] = ["bathroom", "storage room", "laundry room"];
/// Free space kept around freestanding items (to walls and other objects).
const FREE_AROUND: f32 = 0.8;
/// Minimum gap between object footprints.
const OBJECT_GAP: f32 = 0.1;
/// Gap between a piece of furniture's back and the wall face.
const WALL_GAP: f32 = 0.02;
/// Agent radius used by the walkability check of the furniture placement.
const AGENT_RADIUS: f32 = 0.2;
/// Cell size of the walkability check.
const WALK_CELL: f32 = 0.1;
/// Texture repeats per metre on furniture (structure uses one per metre).
const FURNITURE_UV_SCALE: f32 = 2.0;

/// The room types, in the order `layout::assign_types` draws them from.
const CORE_TYPES: [&str; 4] = ["living room", "kitchen", "bedroom", "bathroom"];
const EXTRA_TYPES: [&str; 6] = [
    "hallway",
    "office",
    "dining room",
    "laundry room",
    "storage room",
    "guest bedroom",
];

/// A generated apartment: the scene and the doorways (which the scene model has no place for).
#[derive(Clone, Debug, PartialEq)]
pub struct Apartment {
    /// The scene.
    pub scene: Scene,
    /// Every doorway.
    pub doors: Vec<Door>,
}

/// The apartment with `seed` (see [`build_apartment`]).
pub fn generate_apartment(id: &str, seed: u64, cfg: &ProcgenConfig) -> Scene {
    build_apartment(id, seed, cfg).scene
}

/// Generates the apartment with `seed`: deterministic, identical on every machine. An invalid
/// `cfg` is clamped to the nearest valid config (validate it first to report problems).
pub fn build_apartment(id: &str, seed: u64, cfg: &ProcgenConfig) -> Apartment {
    let cfg = cfg.sanitized();
    let layout = make_layout(&mut stream(seed, 1), &cfg);
    let mut b = Builder::new(seed, cfg.texture_size);
    let rects_m: Vec<Rect> = layout.rects.iter().map(|r| r.to_m()).collect();

    // Structure.
    let wall_mats: Vec<u32> = layout
        .types
        .iter()
        .map(|t| b.room_material(t, Surface::Wall, &mut stream(seed, 3)))
        .collect();
    let exterior = b.textured("exterior wall", TextureKind::Plaster, [165, 163, 158]);
    let trim = b.plain("door frame", [0.62, 0.55, 0.45]);
    let region_mat = |r: Option<usize>| r.map_or(exterior, |i| wall_mats[i]);
    build_walls(&mut b, &layout, &cfg, &region_mat, trim);
    b.end_segment(SegmentLabel::Structure);

    // Floors and ceilings.
    let ceiling = b.textured("ceiling", TextureKind::Plaster, [238, 236, 230]);
    let mut rooms = Vec::with_capacity(rects_m.len());
    for (i, (r, ty)) in rects_m.iter().zip(&layout.types).enumerate() {
        let floor = b.room_material(ty, Surface::Floor, &mut stream(seed, 4));
        let h = cfg.wall_height;
        let corners = |y| {
            [
                Vec3::new(r.x0, y, r.z0),
                Vec3::new(r.x1, y, r.z0),
                Vec3::new(r.x1, y, r.z1),
                Vec3::new(r.x0, y, r.z1),
            ]
        };
        b.quad(corners(0.0), Vec3::Y, floor, 1.0);
        b.quad(corners(h), Vec3::NEG_Y, ceiling, 1.0);
        b.end_segment(SegmentLabel::Room(i as u32));
        rooms.push(Room {
            id: i as u32,
            room_type: ty.to_string(),
            // Counter-clockwise seen from above (+Y), the sense of positive yaw.
            footprint: vec![[r.x1, r.z1], [r.x1, r.z0], [r.x0, r.z0], [r.x0, r.z1]],
            floor_y: 0.0,
        });
    }

    // Furniture.
    let zones: Vec<Rect> = layout
        .doors
        .iter()
        .flat_map(|d| door_zones(d, &rects_m, &cfg))
        .collect();
    let mut rng = stream(seed, 2);
    let mut objects = Vec::new();
    for (i, (r, ty)) in rects_m.iter().zip(&layout.types).enumerate() {
        let thresholds: Vec<Rect> = layout
            .doors
            .iter()
            .filter(|d| d.rooms.contains(&(i as u32)))
            .map(|d| threshold(d, r))
            .collect();
        for p in furnish(r, ty, &zones, &thresholds, &cfg, &mut rng) {
            let first_vertex = b.mesh.positions.len();
            emit_object(&mut b, &p);
            let (lo, hi) = b.mesh.positions[first_vertex..].iter().fold(
                (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
                |(lo, hi), v| (lo.min(*v), hi.max(*v)),
            );
            let id = objects.len() as u32;
            objects.push(Object {
                id,
                category: p.cat.name.to_string(),
                color: p.color.to_string(),
                room: Some(i as u32),
                aabb_min: lo,
                aabb_max: hi,
            });
            b.end_segment(SegmentLabel::Object(id));
        }
    }

    let mut scene = Scene {
        id: id.to_string(),
        mesh: b.mesh,
        materials: b.materials,
        textures: b.textures,
        segments: Vec::new(),
        rooms,
        objects,
    };
    let segments = b
        .segments
        .into_iter()
        .map(|(label, tris)| Segment {
            name: scene.segment_name(&label),
            label,
            tris,
        })
        .collect();
    scene.segments = segments;
    Apartment {
        scene,
        doors: layout.doors,
    }
}

/// An independent random stream for one aspect of scene `seed`, so that e.g. a change to the
/// furniture code does not reshuffle layouts.
fn stream(seed: u64, aspect: u64) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(splitmix(seed ^ splitmix(aspect)))
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
