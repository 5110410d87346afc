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
//! required categories first (see [`catalog::FURNISHINGS`]). Items stand back to a wall facing
//! into the room, turned by quarter turns only so their AABBs are exact, or freestanding with
//! 0.8 m free around. Footprints keep 0.1 m apart and stay out of every door's clearance zone
//! (door width + 0.6 m wide, 1.2 m deep on both sides, extended to a room corner closer than
//! 0.6 m so corners next to doors stay empty) and 0.35 m away from every door line. A flood
//! fill on a 0.1 m grid keeps all doorways of a room mutually reachable for a 0.2 m agent.
//!
//! # Segments
//!
//! * Triangles come in segments: one `Structure` segment (walls, lintels, posts), one
//!   `Room(i)` segment per room (its floor and ceiling), one `Object(i)` segment per object.

use std::fmt;
use std::str::FromStr;

use glam::Vec3;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::catalog::{self, Category, Dims, Placement, Shape, Tint};
use crate::scene::{Material, Mesh, Object, Room, Scene, Segment, SegmentLabel, Texture};
use crate::texture::{self, TextureKind};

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

/// The room types, in the order [`choose_types`] draws them from.
const CORE_TYPES: [&str; 4] = ["living room", "kitchen", "bedroom", "bathroom"];
const EXTRA_TYPES: [&str; 6] = [
    "hallway",
    "office",
    "dining room",
    "laundry room",
    "storage room",
    "guest bedroom",
];

/// How apartments are generated. Every field has a default (see [`Default`]), so a config file
/// only names what it changes; unknown fields are rejected.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProcgenConfig {
    /// Fewest rooms (default 3, at least 3).
    pub min_rooms: u32,
    /// Most rooms (default 8, at most 10: the number of distinct room types).
    pub max_rooms: u32,
    /// Shortest room side in metres (default 2.5, at least 2.2).
    pub min_room_side: f32,
    /// Longest room side in metres (default 6.0, at least twice `min_room_side`).
    pub max_room_side: f32,
    /// Wall height = ceiling height in metres (default 2.6).
    pub wall_height: f32,
    /// Wall thickness in metres (default 0.1, at most 0.2).
    pub wall_thickness: f32,
    /// Doorway width in metres (default 1.0).
    pub door_width: f32,
    /// Doorway height in metres (default 2.1, below `wall_height`).
    pub door_height: f32,
    /// Fewest furniture objects per room, space permitting (default 2).
    pub min_furniture: u32,
    /// Most furniture objects per room (default 6).
    pub max_furniture: u32,
    /// Probability of one extra door beyond the spanning tree (default 0.3).
    pub extra_door_prob: f32,
    /// Texture edge length in pixels, 32 or 64 (default 64).
    pub texture_size: u32,
}

impl Default for ProcgenConfig {
    fn default() -> Self {
        Self {
            min_rooms: 3,
            max_rooms: 8,
            min_room_side: 2.5,
            max_room_side: 6.0,
            wall_height: 2.6,
            wall_thickness: 0.1,
            door_width: 1.0,
            door_height: 2.1,
            min_furniture: 2,
            max_furniture: 6,
            extra_door_prob: 0.3,
            texture_size: 64,
        }
    }
}

impl ProcgenConfig {
    /// Checks the config; every problem found is listed, each naming its field.
    pub fn validate(&self) -> Result<(), Vec<String>> {
        let mut p = Vec::new();
        let n_types = (CORE_TYPES.len() + EXTRA_TYPES.len()) as u32;
        if self.min_rooms < 3 {
            p.push(format!(
                "min_rooms is {}, must be at least 3",
                self.min_rooms
            ));
        }
        if self.min_rooms > self.max_rooms {
            p.push(format!(
                "min_rooms ({}) is greater than max_rooms ({})",
                self.min_rooms, self.max_rooms
            ));
        }
        if self.max_rooms > n_types {
            p.push(format!(
                "max_rooms is {}, but there are only {n_types} distinct room types",
                self.max_rooms
            ));
        }
        let finite = [
            ("min_room_side", self.min_room_side),
            ("max_room_side", self.max_room_side),
            ("wall_height", self.wall_height),
            ("wall_thickness", self.wall_thickness),
            ("door_width", self.door_width),
            ("door_height", self.door_height),
            ("extra_door_prob", self.extra_door_prob),
        ];
        for (name, v) in finite {
            if !v.is_finite() {
                p.push(format!("{name} is {v}, must be a finite number"));
            }
        }
        if self.min_room_side < 2.2 {
            p.push(format!(
                "min_room_side is {} m, must be at least 2.2 m",
                self.min_room_side
            ));
        }
        if self.max_room_side < 2.0 * self.min_room_side {
            p.push(format!(
                "max_room_side ({} m) must be at least twice min_room_side ({} m) so rooms can \
                 be split",
                self.max_room_side, self.min_room_side
            ));
        }
        if !(self.wall_height >= 2.0 && self.wall_height <= 5.0) {
            p.push(format!(
                "wall_height is {} m, must be within 2..=5 m",
                self.wall_height
            ));
        }
        if !(self.wall_thickness > 0.0 && self.wall_thickness <= 0.2) {
            p.push(format!(
                "wall_thickness is {} m, must be within (0, 0.2] m",
                self.wall_thickness
            ));
        }
        if self.door_width.is_nan() || self.door_width < 0.6 {
            p.push(format!(
                "door_width is {} m, must be at least 0.6 m",
                self.door_width
            ));
        }
        if self.door_width + CLEAR_EXTRA > self.min_room_side {
            p.push(format!(
                "door_width ({} m) plus {CLEAR_EXTRA} m of margins is wider than the smallest \
                 room side (min_room_side {} m)",
                self.door_width, self.min_room_side
            ));
        }
        if !(self.door_height >= 1.8 && self.door_height < self.wall_height) {
            p.push(format!(
                "door_height ({} m) must be at least 1.8 m and below wall_height ({} m)",
                self.door_height, self.wall_height
            ));
        }
        if self.min_furniture > self.max_furniture {
            p.push(format!(
                "min_furniture ({}) is greater than max_furniture ({})",
                self.min_furniture, self.max_furniture
            ));
        }
        if self.max_furniture > 12 {
            p.push(format!(
                "max_furniture is {}, must be at most 12",
                self.max_furniture
            ));
        }
        if !(0.0..=1.0).contains(&self.extra_door_prob) {
            p.push(format!(
                "extra_door_prob is {}, must be within 0..=1",
                self.extra_door_prob
            ));
        }
        if self.texture_size != 32 && self.texture_size != 64 {
            p.push(format!(
                "texture_size is {}, must be 32 or 64",
                self.texture_size
            ));
        }
        if p.is_empty() { Ok(()) } else { Err(p) }
    }

    /// The nearest config that passes [`validate`](Self::validate) (field by field; a
    /// non-finite value takes its default). Generation uses this, so it never fails.
    fn sanitized(&self) -> Self {
        let d = Self::default();
        let fin = |v: f32, dv: f32| if v.is_finite() { v } else { dv };
        let n_types = (CORE_TYPES.len() + EXTRA_TYPES.len()) as u32;
        let min_rooms = self.min_rooms.clamp(3, n_types);
        let min_room_side = fin(self.min_room_side, d.min_room_side).clamp(2.2, 10.0);
        let wall_height = fin(self.wall_height, d.wall_height).clamp(2.0, 5.0);
        let max_furniture = self.max_furniture.min(12);
        Self {
            min_rooms,
            max_rooms: self.max_rooms.clamp(min_rooms, n_types),
            min_room_side,
            max_room_side: fin(self.max_room_side, d.max_room_side).max(2.0 * min_room_side),
            wall_height,
            wall_thickness: fin(self.wall_thickness, d.wall_thickness).clamp(0.01, 0.2),
            door_width: fin(self.door_width, d.door_width)
                .clamp(0.6, (min_room_side - CLEAR_EXTRA).max(0.6)),
            door_height: fin(self.door_height, d.door_height).clamp(1.8, wall_height - 0.05),
            min_furniture: self.min_furniture.min(max_furniture),
            max_furniture,
            extra_door_prob: fin(self.extra_door_prob, d.extra_door_prob).clamp(0.0, 1.0),
            texture_size: if self.texture_size <= 32 { 32 } else { 64 },
        }
    }
}

/// A dataset split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Training episodes in training scenes.
    Train,
    /// Validation episodes in the training scenes.
    ValSeen,
    /// Validation episodes in scenes never trained on.
    ValUnseen,
    /// Test episodes in scenes of their own.
    Test,
}

impl Split {
    /// All splits.
    pub const ALL: [Split; 4] = [Split::Train, Split::ValSeen, Split::ValUnseen, Split::Test];

    /// The split's name: "train", "val_seen", "val_unseen" or "test".
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::ValSeen => "val_seen",
            Split::ValUnseen => "val_unseen",
            Split::Test => "test",
        }
    }

    /// The split whose scenes this split's episodes use (val_seen uses train's).
    pub fn scene_split(self) -> Split {
        match self {
            Split::ValSeen => Split::Train,
            s => s,
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A split name that is not one of ours.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown split `{0}` (expected one of: train, val_seen, val_unseen, test)")]
pub struct UnknownSplit(pub String);

impl FromStr for Split {
    type Err = UnknownSplit;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Split::ALL
            .into_iter()
            .find(|sp| sp.name() == s)
            .ok_or_else(|| UnknownSplit(s.to_string()))
    }
}

/// The seed of scene `index` of `split`: `tag << 32 | index`, with tag 1 for train (and
/// val_seen, which shares train's scenes), 2 for val_unseen and 3 for test.
pub fn scene_seed(split: Split, index: u32) -> u64 {
    let tag: u64 = match split.scene_split() {
        Split::Train | Split::ValSeen => 1,
        Split::ValUnseen => 2,
        Split::Test => 3,
    };
    (tag << 32) | index as u64
}

/// The first episode seed of `split`; each split owns `2^56` seeds from there, disjoint from
/// the other three (val_seen included: its episodes differ from train's, its scenes do not).
pub fn episode_seed_base(split: Split) -> u64 {
    let k: u64 = match split {
        Split::Train => 1,
        Split::ValSeen => 2,
        Split::ValUnseen => 3,
        Split::Test => 4,
    };
    k << 56
}

/// The scene id of scene `index` of `split`, e.g. `procgen/train/000017`; val_seen names the
/// train scenes.
pub fn scene_id(split: Split, index: u32) -> String {
    format!("procgen/{}/{index:06}", split.scene_split().name())
}

/// Scene `index` of `split` (see [`scene_seed`] and [`scene_id`]).
pub fn generate_split_scene(split: Split, index: u32, cfg: &ProcgenConfig) -> Scene {
    generate_apartment(&scene_id(split, index), scene_seed(split, index), cfg)
}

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
    fn span(&self) -> (f32, f32, f32) {
        if self.on_x_line() {
            (self.start[0], self.start[1], self.end[1])
        } else {
            (self.start[1], self.start[0], self.end[0])
        }
    }
}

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

// ---------------------------------------------------------------------------------------------
// Layout
// ---------------------------------------------------------------------------------------------

/// A rectangle in grid units (exact integer arithmetic for the layout).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct GRect {
    x0: i32,
    z0: i32,
    x1: i32,
    z1: i32,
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
    fn to_m(self) -> Rect {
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
struct Rect {
    x0: f32,
    z0: f32,
    x1: f32,
    z1: f32,
}

impl Rect {
    fn expand(&self, m: f32) -> Rect {
        Rect {
            x0: self.x0 - m,
            z0: self.z0 - m,
            x1: self.x1 + m,
            z1: self.z1 + m,
        }
    }
    /// Overlap with positive area (touching edges do not count).
    fn intersects(&self, o: &Rect) -> bool {
        self.x0 < o.x1 && o.x0 < self.x1 && self.z0 < o.z1 && o.z0 < self.z1
    }
    fn contains(&self, o: &Rect) -> bool {
        self.x0 <= o.x0 && o.x1 <= self.x1 && self.z0 <= o.z0 && o.z1 <= self.z1
    }
    fn is_empty(&self) -> bool {
        self.x0 > self.x1 || self.z0 > self.z1
    }
}

/// Where two rooms share a wall: on the line `coord` (x if `x_line`, else z), over `lo..hi`
/// (grid units); `neg` is the room on the lower-coordinate side.
#[derive(Clone, Copy, Debug)]
struct Shared {
    neg: usize,
    pos: usize,
    x_line: bool,
    coord: i32,
    lo: i32,
    hi: i32,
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

struct Layout {
    rects: Vec<GRect>,
    types: Vec<&'static str>,
    doors: Vec<Door>,
}

fn make_layout(rng: &mut Pcg64Mcg, cfg: &ProcgenConfig) -> Layout {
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

/// Doors along a random spanning tree of the adjacency graph, plus maybe one extra. Kruskal
/// over randomly weighted edges, with edges into private rooms weighed last so those rooms
/// become leaves when the graph allows it.
fn make_doors(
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
fn door_zones(d: &Door, rooms: &[Rect], cfg: &ProcgenConfig) -> Vec<Rect> {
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
fn threshold(d: &Door, room: &Rect) -> Rect {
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

// ---------------------------------------------------------------------------------------------
// Geometry
// ---------------------------------------------------------------------------------------------

/// Accumulates mesh, deduplicated materials and textures, and segments.
struct Builder {
    seed: u64,
    tex_size: u32,
    mesh: Mesh,
    materials: Vec<Material>,
    textures: Vec<Texture>,
    tex_keys: Vec<(TextureKind, [u8; 3])>,
    segments: Vec<(SegmentLabel, std::ops::Range<u32>)>,
    seg_start: u32,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Surface {
    Floor,
    Wall,
}

impl Builder {
    fn new(seed: u64, tex_size: u32) -> Self {
        Self {
            seed,
            tex_size,
            mesh: Mesh::default(),
            materials: Vec::new(),
            textures: Vec::new(),
            tex_keys: Vec::new(),
            segments: Vec::new(),
            seg_start: 0,
        }
    }

    fn end_segment(&mut self, label: SegmentLabel) {
        let end = self.mesh.triangles.len() as u32;
        self.segments.push((label, self.seg_start..end));
        self.seg_start = end;
    }

    fn texture(&mut self, kind: TextureKind, color: [u8; 3]) -> u32 {
        if let Some(i) = self.tex_keys.iter().position(|k| *k == (kind, color)) {
            return i as u32;
        }
        let key = (kind as u64) << 24 | (color[0] as u64) << 16 | (color[1] as u64) << 8;
        let tseed = splitmix(self.seed ^ splitmix(key | color[2] as u64)) as u32;
        self.textures
            .push(texture::generate(kind, color, tseed, self.tex_size));
        self.tex_keys.push((kind, color));
        (self.textures.len() - 1) as u32
    }

    fn material(&mut self, name: String, base: [f32; 3], texture: Option<u32>) -> u32 {
        if let Some(i) = self.materials.iter().position(|m| m.name == name) {
            return i as u32;
        }
        self.materials.push(Material {
            name,
            base_color: base,
            texture,
            double_sided: false,
        });
        (self.materials.len() - 1) as u32
    }

    fn textured(&mut self, name: &str, kind: TextureKind, color: [u8; 3]) -> u32 {
        let t = self.texture(kind, color);
        self.material(name.to_string(), [1.0; 3], Some(t))
    }

    fn plain(&mut self, name: &str, base: [f32; 3]) -> u32 {
        self.material(name.to_string(), base, None)
    }

    /// The floor or wall material of a room type; the variant is drawn from `rng`.
    fn room_material(&mut self, ty: &str, s: Surface, rng: &mut Pcg64Mcg) -> u32 {
        let options = palette(ty, s);
        let (kind, color) = options[rng.random_range(0..options.len())];
        let what = if s == Surface::Floor { "floor" } else { "wall" };
        self.textured(&format!("{ty} {what}"), kind, color)
    }

    /// The material of a named furniture colour (shared by every object of that colour).
    fn color_material(&mut self, name: &str) -> u32 {
        let linear = catalog::color(name).map_or([0.5; 3], |c| c.linear);
        let t = self.texture(TextureKind::Fabric, [242, 242, 242]);
        self.material(name.to_string(), linear, Some(t))
    }

    /// Pushes a planar quad (corners in cyclic order, either sense) facing `normal`, with
    /// world-planar UVs at `uv_scale` repeats per metre.
    fn quad(&mut self, p: [Vec3; 4], normal: Vec3, mat: u32, uv_scale: f32) {
        let q = if (p[1] - p[0]).cross(p[2] - p[0]).dot(normal) < 0.0 {
            [p[0], p[3], p[2], p[1]]
        } else {
            p
        };
        let uv = q.map(|v| planar_uv(v, normal, uv_scale));
        self.mesh
            .push_triangle([q[0], q[1], q[2]], [uv[0], uv[1], uv[2]], mat);
        self.mesh
            .push_triangle([q[0], q[2], q[3]], [uv[0], uv[2], uv[3]], mat);
    }

    fn tri(&mut self, p: [Vec3; 3], normal: Vec3, mat: u32, uv_scale: f32) {
        let q = if (p[1] - p[0]).cross(p[2] - p[0]).dot(normal) < 0.0 {
            [p[0], p[2], p[1]]
        } else {
            p
        };
        let uv = q.map(|v| planar_uv(v, normal, uv_scale));
        self.mesh.push_triangle(q, uv, mat);
    }

    /// An axis-aligned box; the bottom is left out when it rests on the floor, the top when
    /// `open_top`.
    fn aabox(&mut self, lo: Vec3, hi: Vec3, open_top: bool, mat: u32, uv: f32) {
        let v = |x: f32, y: f32, z: f32| Vec3::new(x, y, z);
        let (a, b) = (lo, hi);
        self.quad(
            [
                v(a.x, a.y, a.z),
                v(a.x, b.y, a.z),
                v(a.x, b.y, b.z),
                v(a.x, a.y, b.z),
            ],
            Vec3::NEG_X,
            mat,
            uv,
        );
        self.quad(
            [
                v(b.x, a.y, a.z),
                v(b.x, b.y, a.z),
                v(b.x, b.y, b.z),
                v(b.x, a.y, b.z),
            ],
            Vec3::X,
            mat,
            uv,
        );
        self.quad(
            [
                v(a.x, a.y, a.z),
                v(b.x, a.y, a.z),
                v(b.x, b.y, a.z),
                v(a.x, b.y, a.z),
            ],
            Vec3::NEG_Z,
            mat,
            uv,
        );
        self.quad(
            [
                v(a.x, a.y, b.z),
                v(b.x, a.y, b.z),
                v(b.x, b.y, b.z),
                v(a.x, b.y, b.z),
            ],
            Vec3::Z,
            mat,
            uv,
        );
        if !open_top {
            self.quad(
                [
                    v(a.x, b.y, a.z),
                    v(b.x, b.y, a.z),
                    v(b.x, b.y, b.z),
                    v(a.x, b.y, b.z),
                ],
                Vec3::Y,
                mat,
                uv,
            );
        }
        if a.y > 1e-4 {
            self.quad(
                [
                    v(a.x, a.y, a.z),
                    v(b.x, a.y, a.z),
                    v(b.x, a.y, b.z),
                    v(a.x, a.y, b.z),
                ],
                Vec3::NEG_Y,
                mat,
                uv,
            );
        }
    }

    /// A vertical prism with the given corner table (unit circumradius, CCW from above).
    fn prism(&mut self, c: [f32; 2], r: f32, y0: f32, y1: f32, table: &[[f32; 2]], mat: u32) {
        let pts: Vec<[f32; 2]> = table
            .iter()
            .map(|t| [c[0] + r * t[0], c[1] + r * t[1]])
            .collect();
        let n = pts.len();
        for i in 0..n {
            let (p, q) = (pts[i], pts[(i + 1) % n]);
            let out = Vec3::new((p[0] + q[0]) * 0.5 - c[0], 0.0, (p[1] + q[1]) * 0.5 - c[1]);
            self.quad(
                [
                    Vec3::new(p[0], y0, p[1]),
                    Vec3::new(q[0], y0, q[1]),
                    Vec3::new(q[0], y1, q[1]),
                    Vec3::new(p[0], y1, p[1]),
                ],
                out,
                mat,
                FURNITURE_UV_SCALE,
            );
        }
        let at = |p: [f32; 2], y: f32| Vec3::new(p[0], y, p[1]);
        for i in 1..n - 1 {
            self.tri(
                [at(pts[0], y1), at(pts[i], y1), at(pts[i + 1], y1)],
                Vec3::Y,
                mat,
                FURNITURE_UV_SCALE,
            );
            if y0 > 1e-4 {
                self.tri(
                    [at(pts[0], y0), at(pts[i], y0), at(pts[i + 1], y0)],
                    Vec3::NEG_Y,
                    mat,
                    FURNITURE_UV_SCALE,
                );
            }
        }
    }
}

/// World-planar UVs: floors and ceilings by (x, z), walls by (horizontal position, -y) so that
/// textures are upright and slide past as the agent moves.
fn planar_uv(v: Vec3, n: Vec3, s: f32) -> [f32; 2] {
    let a = n.abs();
    if a.y >= a.x && a.y >= a.z {
        [v.x * s, v.z * s]
    } else if a.x >= a.z {
        [v.z * s, -v.y * s]
    } else {
        [v.x * s, -v.y * s]
    }
}

/// `(texture kind, sRGB colour)` variants for a room type's floor or walls.
fn palette(ty: &str, s: Surface) -> &'static [(TextureKind, [u8; 3])] {
    use TextureKind::*;
    match (ty, s) {
        ("living room", Surface::Floor) => &[
            (WoodPlanks, [150, 105, 70]),
            (WoodPlanks, [120, 82, 52]),
            (Carpet, [150, 140, 120]),
        ],
        ("living room", Surface::Wall) => &[
            (PaintedWall, [225, 215, 195]),
            (Brick, [165, 88, 66]),
            (Wallpaper, [200, 190, 160]),
        ],
        ("kitchen", Surface::Floor) => &[
            (FloorTiles, [210, 205, 195]),
            (FloorTiles, [180, 170, 150]),
            (FloorTiles, [196, 198, 205]),
        ],
        ("kitchen", Surface::Wall) => &[
            (BathroomTiles, [230, 230, 224]),
            (PaintedWall, [235, 225, 170]),
        ],
        ("bedroom", Surface::Floor) => &[
            (WoodPlanks, [170, 125, 85]),
            (Carpet, [120, 130, 150]),
            (Carpet, [160, 140, 130]),
        ],
        ("bedroom", Surface::Wall) => &[
            (PaintedWall, [190, 205, 225]),
            (Wallpaper, [215, 195, 210]),
            (PaintedWall, [200, 220, 195]),
        ],
        ("bathroom", Surface::Floor) => &[
            (BathroomTiles, [215, 220, 226]),
            (BathroomTiles, [175, 205, 212]),
            (FloorTiles, [200, 200, 200]),
        ],
        ("bathroom", Surface::Wall) => &[
            (BathroomTiles, [225, 235, 240]),
            (BathroomTiles, [190, 225, 215]),
        ],
        ("hallway", Surface::Floor) => {
            &[(WoodPlanks, [140, 100, 65]), (FloorTiles, [190, 180, 165])]
        }
        ("hallway", Surface::Wall) => {
            &[(PaintedWall, [220, 215, 205]), (Wallpaper, [205, 200, 180])]
        }
        ("office", Surface::Floor) => &[(Carpet, [110, 115, 122]), (WoodPlanks, [160, 120, 80])],
        ("office", Surface::Wall) => {
            &[(PaintedWall, [205, 205, 205]), (Wallpaper, [180, 195, 180])]
        }
        ("dining room", Surface::Floor) => {
            &[(WoodPlanks, [130, 90, 60]), (WoodPlanks, [175, 135, 95])]
        }
        ("dining room", Surface::Wall) => {
            &[(Wallpaper, [210, 180, 150]), (PaintedWall, [230, 200, 170])]
        }
        ("laundry room", Surface::Floor) => &[
            (FloorTiles, [190, 190, 190]),
            (BathroomTiles, [200, 200, 190]),
        ],
        ("laundry room", Surface::Wall) => &[
            (PaintedWall, [210, 225, 230]),
            (BathroomTiles, [220, 220, 220]),
        ],
        ("storage room", Surface::Floor) => {
            &[(Carpet, [130, 130, 130]), (Plaster, [150, 150, 145])]
        }
        ("storage room", Surface::Wall) => {
            &[(PaintedWall, [190, 190, 185]), (Brick, [150, 140, 130])]
        }
        ("guest bedroom", Surface::Floor) => {
            &[(Carpet, [150, 125, 125]), (WoodPlanks, [165, 120, 80])]
        }
        ("guest bedroom", Surface::Wall) => {
            &[(Wallpaper, [200, 215, 200]), (PaintedWall, [235, 210, 190])]
        }
        (_, Surface::Floor) => &[(WoodPlanks, [150, 110, 75])],
        (_, Surface::Wall) => &[(PaintedWall, [215, 215, 210])],
    }
}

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

fn build_walls(
    b: &mut Builder,
    layout: &Layout,
    cfg: &ProcgenConfig,
    region_mat: &dyn Fn(Option<usize>) -> u32,
    trim: u32,
) {
    let rects = &layout.rects;
    let (t2, h, dh) = (cfg.wall_thickness * 0.5, cfg.wall_height, cfg.door_height);
    for x_line in [true, false] {
        let mut coords: Vec<i32> = rects
            .iter()
            .flat_map(|r| if x_line { [r.x0, r.x1] } else { [r.z0, r.z1] })
            .collect();
        coords.sort_unstable();
        coords.dedup();
        for k in coords {
            // Room edges on this line: (lo, hi) along it, in grid units.
            let edge = |r: &GRect| if x_line { (r.z0, r.z1) } else { (r.x0, r.x1) };
            let low = |r: &GRect| if x_line { r.x1 } else { r.z1 };
            let high = |r: &GRect| if x_line { r.x0 } else { r.z0 };
            let mut breaks: Vec<f32> = rects
                .iter()
                .filter(|r| low(r) == k || high(r) == k)
                .flat_map(|r| {
                    let (a, b) = edge(r);
                    [a as f32 * GRID, b as f32 * GRID]
                })
                .collect();
            let km = k as f32 * GRID;
            let doors: Vec<(f32, f32)> = layout
                .doors
                .iter()
                .filter(|d| d.on_x_line() == x_line && d.span().0 == km)
                .map(|d| (d.span().1, d.span().2))
                .collect();
            breaks.extend(doors.iter().flat_map(|&(a, b)| [a, b]));
            breaks.sort_by(f32::total_cmp);
            breaks.dedup();
            let side_room = |m: f32, on_low: bool| {
                rects.iter().position(|r| {
                    let (a, b) = edge(r);
                    let on = if on_low { low(r) == k } else { high(r) == k };
                    on && (a as f32 * GRID) < m && m < (b as f32 * GRID)
                })
            };
            let elems: Vec<Elem> = breaks
                .windows(2)
                .map(|w| {
                    let m = (w[0] + w[1]) * 0.5;
                    Elem {
                        a: w[0],
                        b: w[1],
                        lo_side: side_room(m, true),
                        hi_side: side_room(m, false),
                        door: doors.iter().any(|&(a, b)| a < m && m < b),
                    }
                })
                .filter(|e| e.lo_side.is_some() || e.hi_side.is_some())
                .collect();
            let is_door_edge = |v: f32| doors.iter().any(|&(a, b)| a == v || b == v);
            // Point from (along, across, y); normals across (towards the high side) and along.
            let pt = |al: f32, ac: f32, y: f32| {
                if x_line {
                    Vec3::new(ac, y, al)
                } else {
                    Vec3::new(al, y, ac)
                }
            };
            let (n_ac, n_al) = if x_line {
                (Vec3::X, Vec3::Z)
            } else {
                (Vec3::Z, Vec3::X)
            };
            for e in &elems {
                let (ml, mh) = (region_mat(e.lo_side), region_mat(e.hi_side));
                if e.door {
                    // Lintel: two sides and the underside.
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
                        trim,
                        1.0,
                    );
                    continue;
                }
                let (door_a, door_b) = (is_door_edge(e.a), is_door_edge(e.b));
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
                            trim,
                            1.0,
                        );
                    }
                }
            }
        }
    }
    // Corner posts: every room corner, with the faces no wall piece covers.
    let mut corners: Vec<(i32, i32)> = rects
        .iter()
        .flat_map(|r| [(r.x0, r.z0), (r.x1, r.z0), (r.x0, r.z1), (r.x1, r.z1)])
        .collect();
    corners.sort_unstable();
    corners.dedup();
    for (gx, gz) in corners {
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
                region_mat(rp),
                1.0,
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Furniture
// ---------------------------------------------------------------------------------------------

/// A placed object: category, colour, size, centre and quarter turns.
struct Placed {
    cat: &'static Category,
    color: &'static str,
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

fn emit_object(b: &mut Builder, p: &Placed) {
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
fn furnish(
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

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn apt(seed: u64) -> Apartment {
        build_apartment(&format!("t/{seed}"), seed, &ProcgenConfig::default())
    }

    fn aabb_rect(o: &Object) -> Rect {
        Rect {
            x0: o.aabb_min.x,
            z0: o.aabb_min.z,
            x1: o.aabb_max.x,
            z1: o.aabb_max.z,
        }
    }

    fn segment(s: &Scene, label: &SegmentLabel) -> std::ops::Range<usize> {
        let seg = s.segments.iter().find(|g| &g.label == label);
        seg.map_or(0..0, |g| g.tris.start as usize..g.tris.end as usize)
    }

    fn normal(s: &Scene, t: usize) -> Vec3 {
        let [a, b, c] = s.mesh.corners(t);
        (b - a).cross(c - a)
    }

    /// Every rule about one apartment; returns the problems found.
    fn check(a: &Apartment, cfg: &ProcgenConfig) -> Vec<String> {
        let s = &a.scene;
        let mut p = Vec::new();
        if let Err(e) = s.validate() {
            p.extend(e);
        }
        let n = s.rooms.len();
        if n < cfg.min_rooms as usize || n > cfg.max_rooms as usize {
            p.push(format!("{n} rooms"));
        }
        for (i, r) in s.rooms.iter().enumerate() {
            if s.rooms[..i].iter().any(|o| o.room_type == r.room_type) {
                p.push(format!("duplicate room type {}", r.room_type));
            }
            let f = &r.footprint;
            let area2: f32 = (0..f.len())
                .map(|k| {
                    let (u, v) = (f[k], f[(k + 1) % f.len()]);
                    u[1] * v[0] - u[0] * v[1]
                })
                .sum();
            if area2 <= 0.0 {
                p.push(format!("room {i} footprint not CCW from above"));
            }
            let (w, d) = ((f[0][0] - f[2][0]).abs(), (f[0][1] - f[2][1]).abs());
            if w.min(d) < cfg.min_room_side - 1e-4 || w.max(d) > cfg.max_room_side + 1e-4 {
                p.push(format!("room {i} is {w} x {d}"));
            }
        }
        // Reachability through doors from room 0.
        let mut seen = vec![false; n];
        let mut stack = vec![0usize];
        seen[0] = true;
        while let Some(r) = stack.pop() {
            for d in &a.doors {
                for (x, y) in [(d.rooms[0], d.rooms[1]), (d.rooms[1], d.rooms[0])] {
                    if x as usize == r && !seen[y as usize] {
                        seen[y as usize] = true;
                        stack.push(y as usize);
                    }
                }
            }
        }
        if !seen.iter().all(|&v| v) {
            p.push("not every room is reachable".into());
        }
        // Objects: inside their room, clear of door zones and of each other.
        let rects: Vec<Rect> = s
            .rooms
            .iter()
            .map(|r| Rect {
                x0: r.footprint[2][0],
                z0: r.footprint[2][1],
                x1: r.footprint[0][0],
                z1: r.footprint[0][1],
            })
            .collect();
        let zones: Vec<Rect> = a
            .doors
            .iter()
            .flat_map(|d| door_zones(d, &rects, cfg))
            .collect();
        for (i, o) in s.objects.iter().enumerate() {
            let f = aabb_rect(o);
            let Some(room) = o.room.and_then(|r| rects.get(r as usize)) else {
                p.push(format!("object {i} has no room"));
                continue;
            };
            if !room.expand(-cfg.wall_thickness * 0.5).contains(&f) {
                p.push(format!("object {i} ({}) outside its room", o.category));
            }
            if let Some(z) = zones.iter().find(|z| z.intersects(&f)) {
                p.push(format!("object {i} ({}) in door zone {z:?}", o.category));
            }
            for (j, q) in s.objects[..i].iter().enumerate() {
                if aabb_rect(q).expand(OBJECT_GAP - 1e-3).intersects(&f) {
                    p.push(format!("objects {j} and {i} overlap"));
                }
            }
            if o.aabb_max.y > cfg.wall_height || o.aabb_min.y < 0.0 {
                p.push(format!("object {i} height out of range"));
            }
            if s.rooms[room_index(o)].room_type == "hallway"
                && catalog::category(&o.category).is_some_and(|c| !c.small)
            {
                p.push(format!("big {} in the hallway", o.category));
            }
        }
        // Floor and ceiling orientation.
        for (i, r) in s.rooms.iter().enumerate() {
            let tris = segment(s, &SegmentLabel::Room(i as u32));
            if tris.len() != 4 {
                p.push(format!(
                    "room {i} has {} floor/ceiling triangles",
                    tris.len()
                ));
            }
            for t in tris {
                let nrm = normal(s, t).normalize();
                let y = s.mesh.corners(t)[0].y;
                let want = if y == 0.0 { Vec3::Y } else { Vec3::NEG_Y };
                if nrm.dot(want) < 0.999 {
                    p.push(format!(
                        "room {i} ({}) triangle {t} faces {nrm}",
                        r.room_type
                    ));
                }
            }
        }
        for t in 0..s.mesh.triangles.len() {
            if normal(s, t).length() < 1e-8 {
                p.push(format!("triangle {t} is degenerate"));
            }
        }
        p
    }

    fn room_index(o: &Object) -> usize {
        o.room.unwrap_or(0) as usize
    }

    #[test]
    fn same_seed_same_scene_and_different_seeds_differ() {
        let cfg = ProcgenConfig::default();
        let a = generate_apartment("x", 42, &cfg);
        assert_eq!(a, generate_apartment("x", 42, &cfg));
        let b = generate_apartment("x", 43, &cfg);
        assert_ne!(a.mesh, b.mesh);
        // Threads do not matter: generate concurrently and compare.
        let handles: Vec<_> = (0..4)
            .map(|_| std::thread::spawn(|| generate_apartment("x", 42, &ProcgenConfig::default())))
            .collect();
        for h in handles {
            assert_eq!(h.join().ok(), Some(a.clone()));
        }
    }

    #[test]
    fn apartments_obey_every_rule_for_many_seeds() {
        let cfg = ProcgenConfig::default();
        let mut counts = vec![0u32; 11];
        for seed in 0..200 {
            let a = apt(seed);
            let problems = check(&a, &cfg);
            assert!(problems.is_empty(), "seed {seed}: {problems:#?}");
            counts[a.scene.rooms.len()] += 1;
        }
        // Every room count in the range occurs.
        for n in cfg.min_rooms..=cfg.max_rooms {
            assert!(
                counts[n as usize] > 0,
                "no apartment with {n} rooms: {counts:?}"
            );
        }
    }

    #[test]
    fn required_furniture_mostly_present() {
        let mut missing = 0;
        let mut total = 0;
        for seed in 0..100 {
            let s = apt(seed).scene;
            for r in &s.rooms {
                let Some(f) = catalog::furnishing(&r.room_type) else {
                    continue;
                };
                for group in f.required {
                    total += 1;
                    if !s
                        .objects
                        .iter()
                        .any(|o| o.room == Some(r.id) && group.contains(&o.category.as_str()))
                    {
                        let req = group[0];
                        missing += 1;
                        let f = &r.footprint;
                        let (w, d) = (f[0][0] - f[2][0], f[0][1] - f[2][1]);
                        println!("missing {req} in the {w} x {d} m {}", r.room_type);
                    }
                }
            }
        }
        assert!(
            missing * 20 <= total,
            "{missing} of {total} required objects missing"
        );
    }

    #[test]
    fn no_duplicated_coplanar_structure_faces() {
        for seed in 0..40 {
            let s = apt(seed).scene;
            let tris = segment(&s, &SegmentLabel::Structure);
            // Structure faces are quads: two consecutive triangles.
            let mut quads = Vec::new();
            for t in tris.step_by(2) {
                let n = normal(&s, t).normalize();
                let [a, b, c] = s.mesh.corners(t);
                let [_, _, d] = s.mesh.corners(t + 1);
                let lo = a.min(b).min(c).min(d);
                let hi = a.max(b).max(c).max(d);
                quads.push((n, lo, hi));
            }
            for (i, (n, lo, hi)) in quads.iter().enumerate() {
                for (m, lo2, hi2) in &quads[..i] {
                    if n.dot(*m) < 0.999 {
                        continue;
                    }
                    let axis = n.abs().max_position();
                    if (lo[axis] - lo2[axis]).abs() > 1e-5 {
                        continue;
                    }
                    let overlap = (hi.min(*hi2) - lo.max(*lo2)).to_array();
                    let positive = (0..3).filter(|&k| k != axis).all(|k| overlap[k] > 1e-5);
                    assert!(
                        !positive,
                        "seed {seed}: coplanar faces overlap {lo} {hi} / {lo2} {hi2}"
                    );
                }
            }
        }
    }

    #[test]
    fn walls_enclose_every_room() {
        // Horizontal rays from each room centre hit a structure triangle before leaving it,
        // except through door openings (below door height) — test at head height above them.
        let cfg = ProcgenConfig::default();
        for seed in 0..30 {
            let s = apt(seed).scene;
            let tris = segment(&s, &SegmentLabel::Structure);
            for r in &s.rooms {
                let c = Vec3::new(
                    (r.footprint[0][0] + r.footprint[2][0]) * 0.5,
                    cfg.door_height + 0.2,
                    (r.footprint[0][1] + r.footprint[2][1]) * 0.5,
                );
                for k in 0..16 {
                    let dir =
                        crate::pose::Pose::new(Vec3::ZERO, k as f32 * std::f32::consts::FRAC_PI_8)
                            .forward();
                    let hit = tris.clone().any(|t| {
                        let [a, b, cc] = s.mesh.corners(t);
                        ray_hits(c, dir, a, b, cc)
                    });
                    assert!(hit, "seed {seed}: ray from {} centre escapes", r.room_type);
                }
            }
        }
    }

    /// Möller–Trumbore, front or back face.
    fn ray_hits(o: Vec3, d: Vec3, a: Vec3, b: Vec3, c: Vec3) -> bool {
        let (e1, e2) = (b - a, c - a);
        let p = d.cross(e2);
        let det = e1.dot(p);
        if det.abs() < 1e-9 {
            return false;
        }
        let inv = 1.0 / det;
        let s = o - a;
        let u = s.dot(p) * inv;
        let q = s.cross(e1);
        let v = d.dot(q) * inv;
        u >= -1e-6 && v >= -1e-6 && u + v <= 1.0 + 1e-6 && e2.dot(q) * inv > 0.0
    }

    #[test]
    fn wall_faces_face_their_rooms() {
        // Every structure face whose front side lies inside a room gets that room's wall
        // material (or the trim), and faces pointing outside get the exterior material.
        for seed in 0..30 {
            let s = apt(seed).scene;
            let ext = s.materials.iter().position(|m| m.name == "exterior wall");
            for t in segment(&s, &SegmentLabel::Structure) {
                let [a, b, c] = s.mesh.corners(t);
                let n = normal(&s, t).normalize();
                let probe = (a + b + c) / 3.0 + n * 0.01;
                let mat = &s.materials[s.mesh.tri_material[t] as usize];
                match s.room_at(probe) {
                    Some(r) => {
                        let ok =
                            mat.name == format!("{} wall", r.room_type) || mat.name == "door frame";
                        assert!(ok, "seed {seed}: {} faces into {}", mat.name, r.room_type);
                    }
                    None => assert_eq!(
                        Some(s.mesh.tri_material[t] as usize),
                        ext,
                        "seed {seed}: {} faces outside at {probe}",
                        mat.name
                    ),
                }
            }
        }
    }

    #[test]
    fn triangle_counts() {
        let counts: Vec<usize> = (0..50).map(|s| apt(s).scene.mesh.triangles.len()).collect();
        let min = counts.iter().min().copied().unwrap_or(0);
        let max = counts.iter().max().copied().unwrap_or(0);
        let mean = counts.iter().sum::<usize>() as f64 / counts.len() as f64;
        let eight: Vec<usize> = (0..200)
            .map(apt)
            .filter(|a| a.scene.rooms.len() == 8)
            .map(|a| a.scene.mesh.triangles.len())
            .collect();
        let eight_max = eight.iter().max().copied().unwrap_or(0);
        let s = apt(0).scene;
        println!(
            "triangles over seeds 0..50: min {min} mean {mean:.0} max {max}; 8-room max {eight_max} \
             ({} eight-room scenes of 200); seed 0: {} materials, {} textures, {} objects",
            eight.len(),
            s.materials.len(),
            s.textures.len(),
            s.objects.len()
        );
        assert!(eight_max <= 4500, "{eight_max}");
    }

    #[test]
    fn splits_and_seeds() {
        for sp in Split::ALL {
            assert_eq!(sp.name().parse::<Split>(), Ok(sp));
            assert_eq!(sp.to_string(), sp.name());
        }
        let err = "validation".parse::<Split>().unwrap_err().to_string();
        assert!(
            err.contains("validation") && err.contains("val_unseen"),
            "{err}"
        );
        for i in [0u32, 1, 17, 999_999, u32::MAX] {
            assert_eq!(scene_seed(Split::Train, i), scene_seed(Split::ValSeen, i));
            assert_eq!(scene_id(Split::ValSeen, i), scene_id(Split::Train, i));
            for j in [0u32, 1, 17, 999_999, u32::MAX] {
                let train = scene_seed(Split::Train, j);
                assert_ne!(scene_seed(Split::ValUnseen, i), train);
                assert_ne!(scene_seed(Split::Test, i), train);
                assert_ne!(scene_seed(Split::Test, i), scene_seed(Split::ValUnseen, j));
            }
        }
        assert_eq!(scene_id(Split::Train, 17), "procgen/train/000017");
        assert_eq!(scene_id(Split::Test, 3), "procgen/test/000003");
        let mut bases: Vec<u64> = Split::ALL.iter().map(|&s| episode_seed_base(s)).collect();
        bases.sort_unstable();
        assert!(bases.windows(2).all(|w| w[1] - w[0] >= 1 << 56));
        let s = generate_split_scene(Split::ValSeen, 5, &ProcgenConfig::default());
        assert_eq!(
            s,
            generate_split_scene(Split::Train, 5, &ProcgenConfig::default())
        );
        assert_eq!(s.id, "procgen/train/000005");
    }

    #[test]
    fn config_validation_lists_every_problem() {
        assert_eq!(ProcgenConfig::default().validate(), Ok(()));
        let bad = ProcgenConfig {
            min_rooms: 2,
            max_rooms: 1,
            door_width: 2.4,
            wall_height: f32::NAN,
            texture_size: 48,
            ..ProcgenConfig::default()
        };
        let problems = bad.validate().unwrap_err();
        assert!(problems.len() >= 5, "{problems:#?}");
        for field in ["min_rooms", "door_width", "wall_height", "texture_size"] {
            assert!(
                problems.iter().any(|p| p.contains(field)),
                "{field}: {problems:#?}"
            );
        }
        // Generation still works on the clamped config.
        let s = generate_apartment("bad", 1, &bad);
        assert_eq!(s.validate(), Ok(()));
        assert!(
            bad.sanitized().validate().is_ok(),
            "{:?}",
            bad.sanitized().validate()
        );
    }

    #[test]
    fn config_serde() {
        let cfg: ProcgenConfig = serde_json::from_str(r#"{"max_rooms": 5}"#).unwrap_or_default();
        assert_eq!(cfg.max_rooms, 5);
        assert_eq!(cfg.min_rooms, 3);
        assert!(serde_json::from_str::<ProcgenConfig>(r#"{"max_room": 5}"#).is_err());
        let text = toml::to_string(&ProcgenConfig::default()).unwrap_or_default();
        assert_eq!(
            toml::from_str::<ProcgenConfig>(&text).ok(),
            Some(ProcgenConfig::default())
        );
    }

    #[test]
    fn room_count_follows_the_config() {
        let cfg = ProcgenConfig {
            min_rooms: 5,
            max_rooms: 5,
            ..ProcgenConfig::default()
        };
        for seed in 0..20 {
            let a = build_apartment("c", seed, &cfg);
            assert_eq!(a.scene.rooms.len(), 5);
            assert!(check(&a, &cfg).is_empty(), "{:?}", check(&a, &cfg));
        }
        let ten = ProcgenConfig {
            min_rooms: 10,
            max_rooms: 10,
            ..ProcgenConfig::default()
        };
        let a = build_apartment("c", 3, &ten);
        assert!(check(&a, &ten).is_empty(), "{:?}", check(&a, &ten));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn any_seed_gives_a_valid_apartment(seed in any::<u64>()) {
            let cfg = ProcgenConfig::default();
            let a = build_apartment("p", seed, &cfg);
            let problems = check(&a, &cfg);
            prop_assert!(problems.is_empty(), "{:#?}", problems);
        }
    }
}
