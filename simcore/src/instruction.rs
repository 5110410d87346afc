//! Grounded R2R-style instruction generation from expert paths (the speaker that stands in for
//! R2R's human annotators).
//!
//! Three stages:
//!
//! 1. **Visibility** ([`ObjectLookup`], [`visible_objects`]): the objects seen in the agent's
//!    forward view, with their pixel counts, from the renderer's per-pixel triangle ids and the
//!    scene's segments. A landmark counts as visible from a pose when it covers at least
//!    [`InstructionConfig::min_pixels`] pixels (12 at the agent's 64×64, HFOV 90° camera).
//! 2. **Path analysis** ([`analyze_path`]): from the dense expert poses (one per primitive action)
//!    and the actions, the rooms traversed, the turns (yaw accumulated between forward runs,
//!    classified by [`InstructionConfig`]'s thresholds), the landmarks passed (visible, near the
//!    path and nameable without ambiguity), the stop landmark and the final room.
//! 3. **Realisation** ([`generate_instructions`]): the analysis becomes a plan of clauses (exit,
//!    enter, traverse, turn, go straight, pass, stop), each rendered with a template from the
//!    registry [`PATTERNS`] and synonyms for verbs and prepositions, then grouped into sentences
//!    joined with "and" / "then". Detail varies per instruction (intermediate landmarks and
//!    straight legs are sometimes left out), so the instructions of one path differ.
//!
//! Grounding guarantees: every landmark named is visible from at least one pose of the path,
//! every room named is on the path, and every turn word ("left", "right", "around", with
//! "slight"/"slightly"/"bear"/"veer" for slight turns) names an actual turn of the path, in
//! order. The words "left", "right" and "around" appear in no other role. Everything is
//! deterministic given the random generator's state.

use std::collections::{BTreeMap, HashMap};

use glam::Vec3;
use rand::Rng;
use rayon::prelude::*;

use crate::motion::Action;
use crate::pose::{Pose, wrap_angle};
use crate::render::CameraConfig;
use crate::scene::{Object, Scene, SegmentLabel};
use crate::world::World;

const NO_OBJECT: u32 = u32::MAX;

// ---------------------------------------------------------------------------------------------
// Visibility

/// Triangle → object lookup of one scene, built once per world from its segments.
#[derive(Clone, Debug)]
pub struct ObjectLookup {
    tri_object: Vec<u32>,
}

impl ObjectLookup {
    /// Builds the lookup from the [`SegmentLabel::Object`] segments of `scene`.
    pub fn new(scene: &Scene) -> Self {
        let mut tri_object = vec![NO_OBJECT; scene.mesh.triangles.len()];
        for s in &scene.segments {
            if let SegmentLabel::Object(id) = s.label
                && (id as usize) < scene.objects.len()
            {
                for t in s.tris.clone() {
                    if let Some(slot) = tri_object.get_mut(t as usize) {
                        *slot = id;
                    }
                }
            }
        }
        Self { tri_object }
    }

    /// The object that triangle `tri` belongs to, if any.
    #[inline]
    pub fn object_of(&self, tri: u32) -> Option<u32> {
        self.tri_object
            .get(tri as usize)
            .copied()
            .filter(|&o| o != NO_OBJECT)
    }

    /// `(object id, pixel count)` of every object in a per-pixel triangle id image (as
    /// [`crate::render::Renderer::triangle_ids`] returns), most pixels first, ties by id.
    pub fn count_pixels(&self, tri_ids: &[u32]) -> Vec<(u32, u32)> {
        let mut counts: BTreeMap<u32, u32> = BTreeMap::new();
        for &t in tri_ids {
            if let Some(o) = self.object_of(t) {
                *counts.entry(o).or_default() += 1;
            }
        }
        let mut v: Vec<(u32, u32)> = counts.into_iter().collect();
        v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        v
    }

    /// `(object id, pixel count)` of the objects seen in the forward view from `pose` (every
    /// object with at least one pixel), most pixels first.
    pub fn visible_objects(
        &self,
        world: &World,
        pose: &Pose,
        cam: &CameraConfig,
    ) -> Vec<(u32, u32)> {
        self.count_pixels(&world.renderer.triangle_ids(pose, cam))
    }
}

/// `(object id, pixel count)` of the objects seen in the forward view from `pose`, most pixels
/// first. Builds an [`ObjectLookup`] on every call; keep one per world and call
/// [`ObjectLookup::visible_objects`] when querying many poses.
pub fn visible_objects(world: &World, pose: &Pose, cam: &CameraConfig) -> Vec<(u32, u32)> {
    ObjectLookup::new(&world.scene).visible_objects(world, pose, cam)
}

// ---------------------------------------------------------------------------------------------
// Configuration

/// Thresholds of the path analysis. The defaults suit R2R-CE's 15° / 0.25 m actions and the
/// agent's 64×64 camera.
#[derive(Clone, Debug, PartialEq)]
pub struct InstructionConfig {
    /// The camera landmarks are seen with (default: [`CameraConfig::default`], the agent's).
    pub camera: CameraConfig,
    /// Fewest pixels an object must cover in one view to count as visible (default 12).
    pub min_pixels: u32,
    /// Smallest accumulated yaw change, in degrees, that is mentioned as a slight turn
    /// (default 22.5: with 15° turns, two turn actions). The defaults lie halfway between
    /// multiples of 15° so that rounding never decides a class.
    pub slight_turn_deg: f32,
    /// Smallest yaw change that is a full "turn left/right" (default 52.5: 60° and more).
    pub turn_deg: f32,
    /// Smallest yaw change that is "turn around" (default 142.5: 150° and more).
    pub around_deg: f32,
    /// Turns separated by forward runs merge into one while the walking inside the merged turn
    /// totals less than this, metres (default 0.8).
    pub min_leg_m: f32,
    /// Farthest a passed landmark may be from the path, metres (default 2.0).
    pub pass_distance_m: f32,
    /// Farthest the stop landmark may be from the goal, metres (default 2.0).
    pub stop_distance_m: f32,
    /// The stop landmark must be visible from a pose within this walking distance of the goal,
    /// metres (default 1.5).
    pub final_window_m: f32,
    /// Stop landmarks at most this far from the goal may be "next to" / "beside" / "by" it
    /// (default 1.0); farther ones are "near" / "in front of" it.
    pub next_to_m: f32,
}

impl Default for InstructionConfig {
    fn default() -> Self {
        Self {
            camera: CameraConfig::default(),
            min_pixels: 12,
            slight_turn_deg: 22.5,
            turn_deg: 52.5,
            around_deg: 142.5,
            min_leg_m: 0.8,
            pass_distance_m: 2.0,
            stop_distance_m: 2.0,
            final_window_m: 1.5,
            next_to_m: 1.0,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Path analysis

/// What kind of turn a [`TurnEvent`] is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TurnKind {
    /// A slight left ("bear left").
    SlightLeft,
    /// Turn left.
    Left,
    /// A slight right.
    SlightRight,
    /// Turn right.
    Right,
    /// Turn around (either way).
    Around,
}

impl TurnKind {
    /// Classifies a signed yaw change in degrees (positive = left, counter-clockwise), or `None`
    /// when it is too small to mention.
    pub fn classify(angle_deg: f32, cfg: &InstructionConfig) -> Option<Self> {
        let a = angle_deg.abs();
        let left = angle_deg > 0.0;
        if a >= cfg.around_deg {
            Some(TurnKind::Around)
        } else if a >= cfg.turn_deg {
            Some(if left {
                TurnKind::Left
            } else {
                TurnKind::Right
            })
        } else if a >= cfg.slight_turn_deg {
            Some(if left {
                TurnKind::SlightLeft
            } else {
                TurnKind::SlightRight
            })
        } else {
            None
        }
    }

    /// "left" or "right" (`None` for [`TurnKind::Around`]).
    pub fn direction_word(self) -> Option<&'static str> {
        match self {
            TurnKind::SlightLeft | TurnKind::Left => Some("left"),
            TurnKind::SlightRight | TurnKind::Right => Some("right"),
            TurnKind::Around => None,
        }
    }
}

/// A turn of the path: the yaw accumulated over a run of turn actions (and any short forward
/// runs between them, [`InstructionConfig::min_leg_m`] in all).
#[derive(Clone, Debug, PartialEq)]
pub struct TurnEvent {
    /// Its classification.
    pub kind: TurnKind,
    /// Net yaw change in degrees, positive to the left.
    pub angle_deg: f32,
    /// Pose index where the turn begins.
    pub start: usize,
    /// Pose index where it ends (the yaw change is summed over `start..end` steps).
    pub end: usize,
    /// Forward distance walked after it, up to the next turn event or the goal, metres.
    pub leg_after_m: f32,
}

/// A stay in one room: pose indices `first..=last`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RoomVisit {
    /// The room id.
    pub room: u32,
    /// First pose index in the room.
    pub first: usize,
    /// Last pose index in the room.
    pub last: usize,
}

/// How an object was seen along the path.
#[derive(Clone, Debug, PartialEq)]
pub struct Sighting {
    /// The object id.
    pub object: u32,
    /// Most pixels it covered in one view.
    pub max_pixels: u32,
    /// The pose of that view.
    pub best_pose: usize,
    /// First pose it was visible from.
    pub first_seen: usize,
    /// The pose closest to it (XZ distance to its bounding box).
    pub closest_pose: usize,
    /// That distance, metres.
    pub closest_m: f32,
}

/// Everything the realiser needs to know about a path.
#[derive(Clone, Debug, PartialEq)]
pub struct PathAnalysis {
    /// The room of each pose (`None` in doorways and outside annotated rooms).
    pub room_per_pose: Vec<Option<u32>>,
    /// The rooms traversed, in order (brief excursions to a room and straight back removed).
    pub visits: Vec<RoomVisit>,
    /// The turns, in order.
    pub turns: Vec<TurnEvent>,
    /// Forward distance before the first turn event, metres.
    pub initial_leg_m: f32,
    /// Every object visible (by [`InstructionConfig::min_pixels`]) from some pose, by id.
    pub sightings: Vec<Sighting>,
    /// Landmarks passed on the way that can be named unambiguously, in path order.
    pub passed: Vec<u32>,
    /// The nameable object nearest to the goal that is visible from the final poses.
    pub stop_landmark: Option<u32>,
    /// XZ distance from the goal to the stop landmark's box, metres.
    pub stop_distance_m: f32,
    /// The room the path ends in.
    pub final_room: Option<u32>,
    /// Horizontal distance walked, metres.
    pub path_length_m: f32,
}

impl PathAnalysis {
    /// The room the path starts in.
    pub fn start_room(&self) -> Option<u32> {
        self.visits.first().map(|v| v.room)
    }

    /// Every room the path passes through (unique, in order of first visit).
    pub fn rooms_on_path(&self) -> Vec<u32> {
        let mut out: Vec<u32> = Vec::new();
        for r in self.room_per_pose.iter().flatten() {
            if !out.contains(r) {
                out.push(*r);
            }
        }
        out
    }

    /// How `object` was seen, if it was visible from some pose.
    pub fn sighting(&self, object: u32) -> Option<&Sighting> {
        self.sightings
            .binary_search_by_key(&object, |s| s.object)
            .ok()
            .map(|i| &self.sightings[i])
    }
}

/// XZ distance from `p` to the bounding box of `o`.
fn xz_distance(p: Vec3, o: &Object) -> f32 {
    let dx = (o.aabb_min.x - p.x).max(p.x - o.aabb_max.x).max(0.0);
    let dz = (o.aabb_min.z - p.z).max(p.z - o.aabb_max.z).max(0.0);
    (dx * dx + dz * dz).sqrt()
}

fn xz_step(a: &Pose, b: &Pose) -> f32 {
    let d = b.position - a.position;
    (d.x * d.x + d.z * d.z).sqrt()
}

/// A run of steps of one kind.
#[derive(Clone, Debug)]
struct Run {
    forward: bool,
    angle: f32,
    dist: f32,
    start: usize,
    end: usize,
}

/// Analyses an expert path. `poses[i]` is where `actions[i]` is taken (so `actions` may be as
/// long as `poses`, ending with STOP, or one shorter); a step without a usable action is
/// classified from the poses (moved → forward, else turn).
pub fn analyze_path(
    world: &World,
    lookup: &ObjectLookup,
    poses: &[Pose],
    actions: &[Action],
    cfg: &InstructionConfig,
) -> PathAnalysis {
    let scene = &world.scene;
    let n = poses.len();

    // Runs of forward / turn steps.
    let mut runs: Vec<Run> = Vec::new();
    for i in 0..n.saturating_sub(1) {
        let disp = xz_step(&poses[i], &poses[i + 1]);
        let dyaw = wrap_angle(poses[i + 1].yaw - poses[i].yaw);
        let forward = match actions.get(i) {
            Some(Action::MoveForward) => true,
            Some(Action::TurnLeft | Action::TurnRight) => false,
            _ => disp > 1e-4,
        };
        if !forward && dyaw.abs() < 1e-6 {
            continue;
        }
        match runs.last_mut() {
            Some(r) if r.forward == forward => {
                r.angle += dyaw;
                r.dist += disp;
                r.end = i + 1;
            }
            _ => runs.push(Run {
                forward,
                angle: dyaw,
                dist: disp,
                start: i,
                end: i + 1,
            }),
        }
    }
    // Turn, short forward, turn → one turn.
    let mut merged: Vec<Run> = Vec::new();
    for r in runs {
        merged.push(r);
        loop {
            let k = merged.len();
            if k >= 3
                && !merged[k - 1].forward
                && merged[k - 2].forward
                && !merged[k - 3].forward
                && merged[k - 3].dist + merged[k - 2].dist < cfg.min_leg_m
            {
                let c = merged.pop().expect("k >= 3");
                let b = merged.pop().expect("k >= 3");
                let a = merged.last_mut().expect("k >= 3");
                a.angle += b.angle + c.angle;
                a.dist += b.dist;
                a.end = c.end;
            } else {
                break;
            }
        }
    }
    let mut turns: Vec<TurnEvent> = Vec::new();
    let mut initial_leg_m = 0.0;
    for r in &merged {
        let kind = if r.forward {
            None
        } else {
            TurnKind::classify(r.angle.to_degrees(), cfg)
        };
        match kind {
            Some(kind) => turns.push(TurnEvent {
                kind,
                angle_deg: r.angle.to_degrees(),
                start: r.start,
                end: r.end,
                leg_after_m: 0.0,
            }),
            None => match turns.last_mut() {
                Some(t) => t.leg_after_m += r.dist,
                None => initial_leg_m += r.dist,
            },
        }
    }
    let path_length_m: f32 = poses.windows(2).map(|w| xz_step(&w[0], &w[1])).sum();

    // Rooms.
    let room_per_pose: Vec<Option<u32>> = poses
        .iter()
        .map(|p| scene.room_at(p.position).map(|r| r.id))
        .collect();
    let mut visits: Vec<RoomVisit> = Vec::new();
    for (i, r) in room_per_pose.iter().enumerate() {
        let Some(r) = *r else { continue };
        match visits.last_mut() {
            Some(v) if v.room == r => v.last = i,
            _ => visits.push(RoomVisit {
                room: r,
                first: i,
                last: i,
            }),
        }
    }
    // A one- or two-pose excursion into a room and straight back is not a room change.
    let mut k = 1;
    while k + 1 < visits.len() {
        if visits[k].last - visits[k].first < 2 && visits[k - 1].room == visits[k + 1].room {
            let last = visits[k + 1].last;
            visits[k - 1].last = last;
            visits.drain(k..k + 2);
            k = k.max(2) - 1;
        } else {
            k += 1;
        }
    }
    let final_room = room_per_pose
        .last()
        .copied()
        .flatten()
        .or(visits.last().map(|v| v.room));

    // Sightings.
    let per_pose: Vec<Vec<(u32, u32)>> = poses
        .par_iter()
        .map(|p| lookup.visible_objects(world, p, &cfg.camera))
        .collect();
    let mut by_object: BTreeMap<u32, Sighting> = BTreeMap::new();
    for (i, seen) in per_pose.iter().enumerate() {
        for &(o, px) in seen {
            if px < cfg.min_pixels || o as usize >= scene.objects.len() {
                continue;
            }
            let s = by_object.entry(o).or_insert(Sighting {
                object: o,
                max_pixels: 0,
                best_pose: i,
                first_seen: i,
                closest_pose: 0,
                closest_m: f32::INFINITY,
            });
            if px > s.max_pixels {
                s.max_pixels = px;
                s.best_pose = i;
            }
        }
    }
    for s in by_object.values_mut() {
        let o = &scene.objects[s.object as usize];
        for (i, p) in poses.iter().enumerate() {
            let d = xz_distance(p.position, o);
            if d < s.closest_m {
                s.closest_m = d;
                s.closest_pose = i;
            }
        }
    }
    let sightings: Vec<Sighting> = by_object.into_values().collect();

    let names = Names::new(scene);
    let mut rooms_on_path: Vec<u32> = Vec::new();
    for r in room_per_pose.iter().flatten() {
        if !rooms_on_path.contains(r) {
            rooms_on_path.push(*r);
        }
    }
    let nameable = |o: u32| !names.options(scene, o, &rooms_on_path).is_empty();

    // The stop landmark.
    let mut final_start = n.saturating_sub(1);
    let mut remaining = 0.0;
    while final_start > 0 {
        let d = xz_step(&poses[final_start - 1], &poses[final_start]);
        if remaining + d > cfg.final_window_m {
            break;
        }
        remaining += d;
        final_start -= 1;
    }
    let mut stop_landmark = None;
    let mut stop_distance_m = f32::INFINITY;
    if let Some(goal) = poses.last() {
        let mut candidates: Vec<u32> = per_pose[final_start..]
            .iter()
            .flatten()
            .filter(|&&(o, px)| px >= cfg.min_pixels && (o as usize) < scene.objects.len())
            .map(|&(o, _)| o)
            .collect();
        candidates.sort_unstable();
        candidates.dedup();
        for o in candidates {
            let obj = &scene.objects[o as usize];
            if obj.room.is_some() && final_room.is_some() && obj.room != final_room {
                continue;
            }
            let d = xz_distance(goal.position, obj);
            if d <= cfg.stop_distance_m && d < stop_distance_m && nameable(o) {
                stop_distance_m = d;
                stop_landmark = Some(o);
            }
        }
    }

    // Landmarks passed: near the path, seen before (or as) they are passed, in the room where
    // they are passed, not at the goal; at most two per room visit, the most prominent.
    let last_index = n.saturating_sub(1);
    let mut passed_by_visit: BTreeMap<usize, Vec<&Sighting>> = BTreeMap::new();
    for s in &sightings {
        if Some(s.object) == stop_landmark
            || s.closest_m > cfg.pass_distance_m
            || s.first_seen > s.closest_pose + 2
            || s.closest_pose + 4 > last_index
            || !nameable(s.object)
        {
            continue;
        }
        // Passed in its own room ("walk past the sofa" while still in the kitchen misleads).
        let obj = &scene.objects[s.object as usize];
        let visit = visits
            .iter()
            .position(|v| v.first <= s.closest_pose && s.closest_pose <= v.last)
            .unwrap_or(usize::MAX);
        let here = visits.get(visit).map(|v| v.room);
        if obj.room.is_some() && obj.room != here {
            continue;
        }
        passed_by_visit.entry(visit).or_default().push(s);
    }
    let mut passed: Vec<(usize, u32)> = Vec::new();
    for (_, mut list) in passed_by_visit {
        list.sort_by(|a, b| {
            b.max_pixels
                .cmp(&a.max_pixels)
                .then(a.object.cmp(&b.object))
        });
        passed.extend(list.iter().take(2).map(|s| (s.closest_pose, s.object)));
    }
    passed.sort_unstable();

    PathAnalysis {
        room_per_pose,
        visits,
        turns,
        initial_leg_m,
        sightings,
        passed: passed.into_iter().map(|(_, o)| o).collect(),
        stop_landmark,
        stop_distance_m,
        final_room,
        path_length_m,
    }
}

/// How often each name occurs, scene-wide and per room, to name objects unambiguously.
struct Names {
    cat: HashMap<String, usize>,
    color_cat: HashMap<(String, String), usize>,
    room_cat: HashMap<(u32, String), usize>,
    room_color_cat: HashMap<(u32, String, String), usize>,
}

impl Names {
    fn new(scene: &Scene) -> Self {
        let mut n = Names {
            cat: HashMap::new(),
            color_cat: HashMap::new(),
            room_cat: HashMap::new(),
            room_color_cat: HashMap::new(),
        };
        for o in &scene.objects {
            *n.cat.entry(o.category.clone()).or_default() += 1;
            *n.color_cat
                .entry((o.color.clone(), o.category.clone()))
                .or_default() += 1;
            if let Some(r) = o.room {
                *n.room_cat.entry((r, o.category.clone())).or_default() += 1;
                *n.room_color_cat
                    .entry((r, o.color.clone(), o.category.clone()))
                    .or_default() += 1;
            }
        }
        n
    }

    /// The unambiguous names of object `o` (without article) and the room each one names:
    /// the category alone or with its colour when the category is unique in the scene, the
    /// colour + category when that is unique, and either qualified with "in the <room>" when
    /// unique in a room on the path.
    fn options(&self, scene: &Scene, o: u32, path_rooms: &[u32]) -> Vec<(String, Option<u32>)> {
        let obj = &scene.objects[o as usize];
        let (cat, color) = (obj.category.clone(), obj.color.clone());
        let colored = if color.is_empty() {
            cat.clone()
        } else {
            format!("{color} {cat}")
        };
        let mut out = Vec::new();
        if self.cat.get(&cat) == Some(&1) {
            out.push((cat.clone(), None));
            out.push((colored.clone(), None));
        } else if self.color_cat.get(&(color.clone(), cat.clone())) == Some(&1) {
            out.push((colored.clone(), None));
        }
        if let Some(r) = obj.room
            && path_rooms.contains(&r)
            && let Some(room) = scene.rooms.get(r as usize)
        {
            let rt = &room.room_type;
            if self.room_cat.get(&(r, cat.clone())) == Some(&1) {
                out.push((format!("{cat} in the {rt}"), Some(r)));
                out.push((format!("{colored} in the {rt}"), Some(r)));
            } else if self.room_color_cat.get(&(r, color, cat)) == Some(&1) {
                out.push((format!("{colored} in the {rt}"), Some(r)));
            }
        }
        out.dedup();
        out
    }
}

// ---------------------------------------------------------------------------------------------
// Pattern registry

/// The segment type a [`Pattern`] realises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PatternKind {
    /// Sentence-initial "starting in the <room>," (prefix).
    Start,
    /// Leaving the start room.
    Exit,
    /// Entering a room.
    Enter,
    /// Sentence-initial "once in the <room>," (prefix).
    EnterPrefix,
    /// Passing through a room without stopping.
    Traverse,
    /// Passing through a hallway.
    TraverseHall,
    /// A left or right turn.
    Turn,
    /// A left or right turn at a landmark.
    TurnAt,
    /// A slight turn.
    SlightTurn,
    /// Turning around.
    TurnAround,
    /// Going straight.
    Straight,
    /// Going straight for a number of metres.
    StraightDist,
    /// A few steps forward.
    StraightShort,
    /// Passing a landmark (definite).
    Pass,
    /// Passing a landmark (indefinite, "you will pass a ...").
    PassSee,
    /// Stopping close to the stop landmark.
    StopNext,
    /// Stopping at / near the stop landmark.
    StopNear,
    /// Stopping in the final room.
    StopRoom,
    /// Stopping, no landmark.
    StopPlain,
}

/// One clause template. Slots: `{go}` (walk / go / head / move), `{past}` (past / by /
/// beyond), `{stop}` (stop / wait / halt), `{room}` (a room type), `{lm}` (a landmark's name,
/// after "the"), `{a_lm}` (a landmark with "a" / "an"), `{dir}` (left / right), `{n}` (a number
/// word).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pattern {
    /// What it realises.
    pub kind: PatternKind,
    /// The template, lower case, without final punctuation.
    pub template: &'static str,
}

const fn p(kind: PatternKind, template: &'static str) -> Pattern {
    Pattern { kind, template }
}

/// Every clause template the realiser draws from.
pub const PATTERNS: &[Pattern] = {
    use PatternKind::*;
    &[
        p(Start, "starting in the {room}"),
        p(Start, "from the {room}"),
        p(Start, "beginning in the {room}"),
        p(Exit, "{go} out of the {room}"),
        p(Exit, "exit the {room}"),
        p(Exit, "leave the {room}"),
        p(Exit, "{go} out of the {room} through the doorway"),
        p(Exit, "exit the {room} through the doorway"),
        p(Enter, "enter the {room}"),
        p(Enter, "{go} into the {room}"),
        p(Enter, "{go} through the doorway into the {room}"),
        p(Enter, "continue into the {room}"),
        p(Enter, "step into the {room}"),
        p(EnterPrefix, "once in the {room}"),
        p(EnterPrefix, "once you are in the {room}"),
        p(EnterPrefix, "when you reach the {room}"),
        p(EnterPrefix, "after entering the {room}"),
        p(Traverse, "{go} through the {room}"),
        p(Traverse, "cross the {room}"),
        p(Traverse, "{go} across the {room}"),
        p(TraverseHall, "{go} down the {room}"),
        p(TraverseHall, "{go} along the {room}"),
        p(Turn, "turn {dir}"),
        p(Turn, "make a {dir}"),
        p(Turn, "take a {dir}"),
        p(Turn, "turn to the {dir}"),
        p(Turn, "make a {dir} turn"),
        p(TurnAt, "turn {dir} at the {lm}"),
        p(TurnAt, "make a {dir} at the {lm}"),
        p(SlightTurn, "bear {dir}"),
        p(SlightTurn, "veer slightly {dir}"),
        p(SlightTurn, "turn slightly {dir}"),
        p(SlightTurn, "make a slight {dir}"),
        p(TurnAround, "turn around"),
        p(TurnAround, "turn all the way around"),
        p(TurnAround, "turn around to face the other way"),
        p(Straight, "{go} straight"),
        p(Straight, "continue straight"),
        p(Straight, "keep going straight"),
        p(Straight, "{go} forward"),
        p(Straight, "{go} straight ahead"),
        p(StraightDist, "{go} straight for about {n} meters"),
        p(StraightDist, "continue forward about {n} meters"),
        p(StraightShort, "{go} forward a few steps"),
        p(StraightShort, "take a few steps forward"),
        p(Pass, "{go} {past} the {lm}"),
        p(Pass, "continue {past} the {lm}"),
        p(Pass, "pass the {lm}"),
        p(Pass, "keep going {past} the {lm}"),
        p(Pass, "{go} toward the {lm}"),
        p(PassSee, "you will pass {a_lm}"),
        p(StopNext, "{stop} next to the {lm}"),
        p(StopNext, "{stop} beside the {lm}"),
        p(StopNext, "{stop} by the {lm}"),
        p(StopNear, "{stop} near the {lm}"),
        p(StopNear, "{stop} in front of the {lm}"),
        p(StopNear, "{stop} when you reach the {lm}"),
        p(StopNear, "{stop} once you get to the {lm}"),
        p(StopNear, "{go} to the {lm} and {stop}"),
        p(StopNear, "{stop} when you see {a_lm}"),
        p(StopRoom, "{stop} in the {room}"),
        p(StopRoom, "{stop} once you are in the {room}"),
        p(StopRoom, "{stop} inside the {room}"),
        p(StopPlain, "{stop} there"),
        p(StopPlain, "{stop}"),
    ]
};

const GO: [&str; 4] = ["walk", "go", "head", "move"];
const PAST: [&str; 3] = ["past", "by", "beyond"];
const STOP: [&str; 3] = ["stop", "wait", "halt"];

fn pick<'a, T, R: Rng + ?Sized>(rng: &mut R, items: &'a [T]) -> &'a T {
    &items[rng.random_range(0..items.len())]
}

fn number_word(n: u32) -> String {
    const W: [&str; 13] = [
        "zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
        "eleven", "twelve",
    ];
    W.get(n as usize)
        .map_or_else(|| n.to_string(), |w| w.to_string())
}

/// `phrase` with "a" or "an" in front.
fn indefinite(phrase: &str) -> String {
    let vowel = phrase
        .chars()
        .next()
        .is_some_and(|c| "aeiou".contains(c.to_ascii_lowercase()));
    if vowel {
        format!("an {phrase}")
    } else {
        format!("a {phrase}")
    }
}

// ---------------------------------------------------------------------------------------------
// Realisation

/// One generated instruction with what it names.
#[derive(Clone, Debug, PartialEq)]
pub struct GeneratedInstruction {
    /// The text: capitalised sentences ending in periods.
    pub text: String,
    /// Object ids of the landmarks named, in order of first mention.
    pub landmarks: Vec<u32>,
    /// Room ids named, in order of first mention.
    pub rooms: Vec<u32>,
    /// The turn events named, in text order.
    pub turns: Vec<TurnEvent>,
    /// Indices into [`PATTERNS`] of the templates used, in text order.
    pub patterns: Vec<usize>,
}

impl GeneratedInstruction {
    /// Number of words (see [`crate::dataset::split_words`]).
    pub fn word_count(&self) -> usize {
        crate::dataset::split_words(&self.text).len()
    }
}

/// A planned clause.
#[derive(Clone, Debug, PartialEq)]
enum Clause {
    Start(u32),
    Exit(u32),
    Enter(u32),
    EnterPrefix(u32),
    Traverse(u32),
    /// Turn event index, optional landmark to turn at.
    Turn(usize, Option<u32>),
    Straight(f32),
    Pass(u32),
    /// Landmark, final room.
    Stop(Option<u32>, Option<u32>),
}

/// How much detail one instruction gives.
#[derive(Clone, Copy, Debug)]
struct Detail {
    pass: f64,
    straight: f64,
    start: f64,
    enter: f64,
}

impl Detail {
    fn random<R: Rng + ?Sized>(rng: &mut R) -> Self {
        Detail {
            pass: *pick(rng, &[0.2, 0.45, 0.75]),
            straight: *pick(rng, &[0.1, 0.3, 0.5]),
            start: *pick(rng, &[0.0, 0.15, 0.4]),
            enter: *pick(rng, &[0.6, 0.85, 1.0]),
        }
    }
    const FULL: Detail = Detail {
        pass: 1.0,
        straight: 0.8,
        start: 1.0,
        enter: 1.0,
    };
    const SPARSE: Detail = Detail {
        pass: 0.1,
        straight: 0.0,
        start: 0.0,
        enter: 0.5,
    };
}

/// Builds the clause plan of one instruction.
fn plan<R: Rng + ?Sized>(scene: &Scene, an: &PathAnalysis, d: Detail, rng: &mut R) -> Vec<Clause> {
    // Events in path order: (pose index, order within the index, event).
    #[derive(Clone, Copy)]
    enum Ev {
        Turn(usize),
        Room(usize),
        Pass(u32),
    }
    let mut evs: Vec<(usize, u8, Ev)> = Vec::new();
    for (i, t) in an.turns.iter().enumerate() {
        evs.push((t.start, 0, Ev::Turn(i)));
    }
    for k in 1..an.visits.len() {
        evs.push((an.visits[k].first, 1, Ev::Room(k)));
    }
    // Landmarks right where a left / right turn happens may become "turn left at the X".
    let mut turn_at: HashMap<usize, u32> = HashMap::new();
    let mut used_at: Vec<u32> = Vec::new();
    let obj_room = |o: u32| scene.objects[o as usize].room;
    for &o in &an.passed {
        let s = an.sighting(o).expect("passed landmarks are sighted");
        let turn = an.turns.iter().position(|t| {
            matches!(t.kind, TurnKind::Left | TurnKind::Right)
                && s.closest_pose + 3 >= t.start
                && s.closest_pose <= t.end + 3
                && s.first_seen <= t.start
                && (obj_room(o).is_none() || obj_room(o) == an.room_per_pose[t.start])
        });
        match turn {
            Some(t) if !turn_at.contains_key(&t) && rng.random_bool(0.5) => {
                turn_at.insert(t, o);
                used_at.push(o);
            }
            _ => evs.push((s.closest_pose, 2, Ev::Pass(o))),
        }
    }
    evs.sort_by_key(|e| (e.0, e.1));

    let mut out: Vec<Clause> = Vec::new();
    let start_room = an.start_room();
    let moves_rooms = an.visits.len() > 1;
    if let Some(r) = start_room {
        let p_start = if moves_rooms { d.start * 0.4 } else { d.start };
        if rng.random_bool(p_start.clamp(0.0, 1.0)) {
            out.push(Clause::Start(r));
        }
    }
    let first_is_turn = matches!(evs.first(), Some((_, _, Ev::Turn(_))));
    if !first_is_turn && an.initial_leg_m >= 2.5 && rng.random_bool(d.straight) {
        out.push(Clause::Straight(an.initial_leg_m));
    }
    let last_visit = an.visits.len().saturating_sub(1);
    let mut skip_enter_of: Option<usize> = None;
    for (idx, &(_, _, ev)) in evs.iter().enumerate() {
        match ev {
            Ev::Turn(i) => {
                let slight = matches!(
                    an.turns[i].kind,
                    TurnKind::SlightLeft | TurnKind::SlightRight
                );
                if slight && !turn_at.contains_key(&i) && rng.random_bool(0.35) {
                    continue;
                }
                out.push(Clause::Turn(i, turn_at.get(&i).copied()));
                let leg = an.turns[i].leg_after_m;
                let next_is_turn = matches!(evs.get(idx + 1), Some((_, _, Ev::Turn(_))));
                if leg >= 2.5 && !next_is_turn && rng.random_bool(d.straight) {
                    out.push(Clause::Straight(leg));
                }
            }
            Ev::Room(k) => {
                let from = an.visits[k - 1].room;
                let to = an.visits[k].room;
                if k == 1 && Some(from) == start_room {
                    let after_start = matches!(out.last(), Some(Clause::Start(_)));
                    if !after_start || rng.random_bool(0.3) {
                        if after_start {
                            out.pop();
                        }
                        out.push(Clause::Exit(from));
                    }
                }
                if skip_enter_of == Some(k) {
                    continue;
                }
                // A room crossed without anything happening in it.
                let quiet = k < last_visit
                    && !evs.iter().any(|&(i, _, e)| {
                        !matches!(e, Ev::Room(_))
                            && i >= an.visits[k].first
                            && i <= an.visits[k].last
                    });
                if quiet && rng.random_bool(0.6) {
                    out.push(Clause::Traverse(to));
                    skip_enter_of = Some(k + 1).filter(|_| rng.random_bool(0.5));
                } else if k == last_visit || rng.random_bool(d.enter) {
                    out.push(Clause::Enter(to));
                }
            }
            Ev::Pass(o) => {
                if rng.random_bool(d.pass) {
                    out.push(Clause::Pass(o));
                }
            }
        }
    }
    let lm = an
        .stop_landmark
        .filter(|o| !used_at.contains(o) && rng.random_bool(0.9));
    out.push(Clause::Stop(lm, an.final_room));

    // Some entries become sentence-initial "once in the ..." prefixes.
    for i in 0..out.len().saturating_sub(1) {
        if let Clause::Enter(r) = out[i] {
            let next_ok = match &out[i + 1] {
                Clause::Turn(..) | Clause::Pass(_) | Clause::Straight(_) => true,
                Clause::Stop(l, _) => l.is_some(),
                _ => false,
            };
            if next_ok && rng.random_bool(0.3) {
                out[i] = Clause::EnterPrefix(r);
            }
        }
    }
    out
}

/// A rendered clause: its text and whether it is a sentence-initial prefix.
struct Piece {
    text: String,
    prefix: bool,
}

/// Renders clauses, collecting what they name.
struct Realiser<'a> {
    scene: &'a Scene,
    an: &'a PathAnalysis,
    cfg: &'a InstructionConfig,
    names: &'a Names,
    path_rooms: Vec<u32>,
    landmarks: Vec<u32>,
    rooms: Vec<u32>,
    turns: Vec<TurnEvent>,
    patterns: Vec<usize>,
    /// The room named last.
    last_room: Option<u32>,
    /// The motion verb used last.
    last_go: &'static str,
}

impl Realiser<'_> {
    fn name_room(&mut self, r: u32) -> String {
        self.last_room = Some(r);
        if !self.rooms.contains(&r) {
            self.rooms.push(r);
        }
        self.scene.rooms[r as usize].room_type.clone()
    }

    fn name_object<R: Rng + ?Sized>(&mut self, o: u32, rng: &mut R) -> String {
        let mut opts = self.names.options(self.scene, o, &self.path_rooms);
        // "Once in the kitchen, stop by the fridge in the kitchen": say the room once.
        if opts.iter().any(|x| x.1.is_none() || x.1 != self.last_room) {
            opts.retain(|x| x.1.is_none() || x.1 != self.last_room);
        }
        // Prefer the short names: qualified ones are drawn less often.
        let (name, room) = if opts.len() > 1 && rng.random_bool(0.7) {
            let plain: Vec<_> = opts.iter().filter(|o| o.1.is_none()).collect();
            if plain.is_empty() {
                pick(rng, &opts).clone()
            } else {
                (*pick(rng, &plain)).clone()
            }
        } else {
            pick(rng, &opts).clone()
        };
        if let Some(r) = room {
            self.name_room(r);
        }
        if !self.landmarks.contains(&o) {
            self.landmarks.push(o);
        }
        name
    }

    /// Fills a template drawn from `kinds`.
    fn fill<R: Rng + ?Sized>(
        &mut self,
        kinds: &[PatternKind],
        room: Option<u32>,
        object: Option<u32>,
        dir: Option<&str>,
        n: Option<u32>,
        rng: &mut R,
    ) -> String {
        let mut cands: Vec<usize> = (0..PATTERNS.len())
            .filter(|&i| kinds.contains(&PATTERNS[i].kind))
            .collect();
        // No template twice in a row ("continue into the kitchen, continue into the ...").
        if cands.len() > 1
            && let Some(last) = self.patterns.last()
        {
            cands.retain(|c| c != last);
        }
        let pi = *pick(rng, &cands);
        self.patterns.push(pi);
        let t = PATTERNS[pi].template;
        let mut out = String::new();
        let mut rest = t;
        while let Some(open) = rest.find('{') {
            out.push_str(&rest[..open]);
            let close = open + rest[open..].find('}').expect("templates close their slots");
            let slot = &rest[open + 1..close];
            let text = match slot {
                "go" => {
                    let verbs: Vec<&'static str> =
                        GO.iter().copied().filter(|v| *v != self.last_go).collect();
                    self.last_go = *pick(rng, &verbs);
                    self.last_go.to_string()
                }
                "past" => pick(rng, &PAST).to_string(),
                "stop" => pick(rng, &STOP).to_string(),
                "room" => self.name_room(room.expect("room slot")),
                "lm" => self.name_object(object.expect("landmark slot"), rng),
                "a_lm" => indefinite(&self.name_object(object.expect("landmark slot"), rng)),
                "dir" => dir.expect("direction slot").to_string(),
                "n" => number_word(n.expect("number slot")),
                other => panic!("unknown slot {other}"),
            };
            out.push_str(&text);
            rest = &rest[close + 1..];
        }
        out.push_str(rest);
        out
    }

    fn render<R: Rng + ?Sized>(&mut self, c: &Clause, rng: &mut R) -> Piece {
        use PatternKind as K;
        let normal = |text| Piece {
            text,
            prefix: false,
        };
        match *c {
            Clause::Start(r) => Piece {
                text: self.fill(&[K::Start], Some(r), None, None, None, rng),
                prefix: true,
            },
            Clause::EnterPrefix(r) => Piece {
                text: self.fill(&[K::EnterPrefix], Some(r), None, None, None, rng),
                prefix: true,
            },
            Clause::Exit(r) => normal(self.fill(&[K::Exit], Some(r), None, None, None, rng)),
            Clause::Enter(r) => normal(self.fill(&[K::Enter], Some(r), None, None, None, rng)),
            Clause::Traverse(r) => {
                let hall = self.scene.rooms[r as usize].room_type.contains("hallway");
                let kinds: &[K] = if hall {
                    &[K::Traverse, K::TraverseHall]
                } else {
                    &[K::Traverse]
                };
                normal(self.fill(kinds, Some(r), None, None, None, rng))
            }
            Clause::Turn(i, at) => {
                let ev = self.an.turns[i].clone();
                let dir = ev.kind.direction_word();
                self.turns.push(ev.clone());
                let text = match ev.kind {
                    TurnKind::Around => self.fill(&[K::TurnAround], None, None, None, None, rng),
                    TurnKind::SlightLeft | TurnKind::SlightRight => {
                        self.fill(&[K::SlightTurn], None, None, dir, None, rng)
                    }
                    TurnKind::Left | TurnKind::Right => match at {
                        Some(o) => self.fill(&[K::TurnAt], None, Some(o), dir, None, rng),
                        None => self.fill(&[K::Turn], None, None, dir, None, rng),
                    },
                };
                normal(text)
            }
            Clause::Straight(m) => {
                let text = if m < 1.5 {
                    self.fill(&[K::StraightShort], None, None, None, None, rng)
                } else if m >= 2.5 && rng.random_bool(0.3) {
                    let n = m.round().max(2.0) as u32;
                    self.fill(&[K::StraightDist], None, None, None, Some(n), rng)
                } else {
                    self.fill(&[K::Straight], None, None, None, None, rng)
                };
                normal(text)
            }
            Clause::Pass(o) => {
                let kinds: &[K] = if rng.random_bool(0.1) {
                    &[K::PassSee]
                } else {
                    &[K::Pass]
                };
                normal(self.fill(kinds, None, Some(o), None, None, rng))
            }
            Clause::Stop(lm, room) => {
                // "Enter the kitchen and stop in the kitchen": once the final room has been
                // named, just stop.
                let just_entered = room.is_some_and(|r| self.rooms.contains(&r));
                let text = match (lm, room) {
                    (Some(o), _) => {
                        let kinds: &[K] = if self.an.stop_distance_m <= self.cfg.next_to_m {
                            &[K::StopNext, K::StopNear]
                        } else {
                            &[K::StopNear]
                        };
                        self.fill(kinds, None, Some(o), None, None, rng)
                    }
                    (None, Some(r)) if !just_entered => {
                        self.fill(&[K::StopRoom], Some(r), None, None, None, rng)
                    }
                    _ => self.fill(&[K::StopPlain], None, None, None, None, rng),
                };
                normal(text)
            }
        }
    }
}

fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_uppercase().chain(c).collect(),
        None => String::new(),
    }
}

/// Groups pieces into sentences of one to three clauses.
fn assemble<R: Rng + ?Sized>(pieces: &[Piece], rng: &mut R) -> String {
    let mut sentences: Vec<String> = Vec::new();
    let mut i = 0;
    while i < pieces.len() {
        let mut prefix = None;
        if pieces[i].prefix {
            prefix = Some(pieces[i].text.clone());
            i += 1;
        }
        let want = match rng.random_range(0..100) {
            0..40 => 1,
            40..85 => 2,
            _ => 3,
        };
        let mut group: Vec<&str> = Vec::new();
        while i < pieces.len() && !pieces[i].prefix && group.len() < want {
            group.push(&pieces[i].text);
            i += 1;
        }
        let mut body = String::new();
        for (k, g) in group.iter().enumerate() {
            if k > 0 {
                let last = k + 1 == group.len();
                let conj = if !last {
                    ", "
                } else if g.contains(" and ") || group.len() == 3 {
                    *pick(rng, &[", then ", " and then ", ", and then "])
                } else {
                    *pick(rng, &[" and ", " and ", ", then ", " and then "])
                };
                body.push_str(conj);
            }
            body.push_str(g);
        }
        let sentence = match (prefix, body.is_empty()) {
            (Some(p), false) => format!("{p}, {body}"),
            (Some(p), true) => p,
            (None, _) => body,
        };
        if !sentence.is_empty() {
            sentences.push(format!("{}.", capitalise(&sentence)));
        }
    }
    sentences.join(" ")
}

/// Generates up to `n` instructions for the path with the default [`InstructionConfig`]
/// (see [`generate_instructions_with`]).
pub fn generate_instructions(
    world: &World,
    poses: &[Pose],
    actions: &[Action],
    rng: &mut impl Rng,
    n: usize,
) -> Vec<GeneratedInstruction> {
    let lookup = ObjectLookup::new(&world.scene);
    let analysis = analyze_path(
        world,
        &lookup,
        poses,
        actions,
        &InstructionConfig::default(),
    );
    generate_from_analysis(world, &analysis, &InstructionConfig::default(), rng, n)
}

/// Analyses the path (see [`analyze_path`]) and generates `n` instructions for it.
pub fn generate_instructions_with(
    world: &World,
    lookup: &ObjectLookup,
    poses: &[Pose],
    actions: &[Action],
    cfg: &InstructionConfig,
    rng: &mut impl Rng,
    n: usize,
) -> Vec<GeneratedInstruction> {
    let analysis = analyze_path(world, lookup, poses, actions, cfg);
    generate_from_analysis(world, &analysis, cfg, rng, n)
}

/// Most words an instruction should have (R2R's mean is about 29).
pub const MAX_WORDS: usize = 80;
/// Fewest words an instruction should have.
pub const MIN_WORDS: usize = 8;

/// Generates `n` instructions from an analysis, each differing from the others where the
/// path allows it and between [`MIN_WORDS`] and [`MAX_WORDS`] words where it can be.
pub fn generate_from_analysis(
    world: &World,
    analysis: &PathAnalysis,
    cfg: &InstructionConfig,
    rng: &mut impl Rng,
    n: usize,
) -> Vec<GeneratedInstruction> {
    let scene = &world.scene;
    let names = Names::new(scene);
    let path_rooms = analysis.rooms_on_path();
    let mut out: Vec<GeneratedInstruction> = Vec::new();
    for _ in 0..n {
        let mut best: Option<GeneratedInstruction> = None;
        let mut detail = Detail::random(rng);
        for _attempt in 0..8 {
            let clauses = plan(scene, analysis, detail, rng);
            let mut r = Realiser {
                scene,
                an: analysis,
                cfg,
                names: &names,
                path_rooms: path_rooms.clone(),
                landmarks: Vec::new(),
                rooms: Vec::new(),
                turns: Vec::new(),
                patterns: Vec::new(),
                last_room: None,
                last_go: "",
            };
            let mut pieces = Vec::new();
            for c in &clauses {
                pieces.push(r.render(c, rng));
            }
            let g = GeneratedInstruction {
                text: assemble(&pieces, rng),
                landmarks: r.landmarks,
                rooms: r.rooms,
                turns: r.turns,
                patterns: r.patterns,
            };
            let words = g.word_count();
            let fresh = !out.iter().any(|o| o.text == g.text);
            let fits = (MIN_WORDS..=MAX_WORDS).contains(&words);
            let better = match &best {
                None => true,
                Some(b) => {
                    let bw = b.word_count();
                    let b_fits = (MIN_WORDS..=MAX_WORDS).contains(&bw);
                    let b_fresh = !out.iter().any(|o| o.text == b.text);
                    (fits, fresh) > (b_fits, b_fresh)
                }
            };
            if better {
                best = Some(g);
            }
            if fits && fresh {
                break;
            }
            detail = if words < MIN_WORDS {
                Detail::FULL
            } else if words > MAX_WORDS {
                Detail::SPARSE
            } else {
                Detail::random(rng)
            };
        }
        out.extend(best);
    }
    out
}

#[cfg(test)]
mod tests {
    use std::sync::OnceLock;

    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    use super::*;
    use crate::dataset::{Vocab, split_words};
    use crate::navmesh::NavMeshSettings;
    use crate::procgen::{ProcgenConfig, Split, generate_split_scene};

    /// An expert-like dense path along the shortest path's corners: 15° turns toward the next
    /// corner, 0.25 m steps. `poses[i]` is where `actions[i]` is taken; the last action is STOP.
    fn dense_path(world: &World, a: Vec3, b: Vec3, yaw0: f32) -> Option<(Vec<Pose>, Vec<Action>)> {
        let sp = world.paths.shortest_path(a, b)?;
        let turn = 15f32.to_radians();
        let mut pose = Pose::new(sp.points[0], yaw0);
        let (mut poses, mut actions) = (Vec::new(), Vec::new());
        for &target in &sp.points[1..] {
            for _ in 0..2000 {
                let d = target - pose.position;
                let dist = (d.x * d.x + d.z * d.z).sqrt();
                if dist < 0.125 {
                    break;
                }
                let diff = wrap_angle(Pose::yaw_towards(pose.position, target) - pose.yaw);
                poses.push(pose);
                if diff.abs() > turn * 0.5 + 1e-4 {
                    let (act, s) = if diff > 0.0 {
                        (Action::TurnLeft, 1.0)
                    } else {
                        (Action::TurnRight, -1.0)
                    };
                    actions.push(act);
                    pose.yaw = wrap_angle(pose.yaw + s * turn);
                } else {
                    let next = pose.position + pose.forward() * 0.25;
                    let e = target - next;
                    if dist < 0.25 && (e.x * e.x + e.z * e.z).sqrt() >= dist {
                        // Overshooting would not get closer: this corner is reached.
                        poses.pop();
                        break;
                    }
                    actions.push(Action::MoveForward);
                    pose.position += pose.forward() * 0.25;
                    pose.position.y = target.y;
                }
            }
        }
        poses.push(pose);
        actions.push(Action::Stop);
        Some((poses, actions))
    }

    struct Case {
        world: usize,
        poses: Vec<Pose>,
        actions: Vec<Action>,
        seed: u64,
        instrs: Vec<GeneratedInstruction>,
    }

    struct Fixture {
        worlds: Vec<World>,
        cases: Vec<Case>,
    }

    const SCENES: u32 = 20;
    const PATHS_PER_SCENE: usize = 4;

    fn fixture() -> &'static Fixture {
        static F: OnceLock<Fixture> = OnceLock::new();
        F.get_or_init(|| {
            let worlds: Vec<World> = (0..SCENES)
                .into_par_iter()
                .map(|i| {
                    let scene = generate_split_scene(Split::Train, i, &ProcgenConfig::default());
                    World::build(scene, &NavMeshSettings::default()).expect("procgen scenes build")
                })
                .collect();
            let mut cases = Vec::new();
            for (wi, world) in worlds.iter().enumerate() {
                let mut rng = Pcg64Mcg::seed_from_u64(1000 + wi as u64);
                let mut found = 0;
                for _ in 0..400 {
                    if found == PATHS_PER_SCENE {
                        break;
                    }
                    let a = world.navmesh().random_navigable_point(&mut rng);
                    let b = world.navmesh().random_navigable_point(&mut rng);
                    let yaw0 = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
                    let d = world.paths.geodesic_distance(a, b);
                    if !(4.0..=16.0).contains(&d) {
                        continue;
                    }
                    let Some((poses, actions)) = dense_path(world, a, b, yaw0) else {
                        continue;
                    };
                    found += 1;
                    cases.push(Case {
                        world: wi,
                        poses,
                        actions,
                        seed: (wi * 100 + found) as u64,
                        instrs: Vec::new(),
                    });
                }
            }
            let cases = cases
                .into_par_iter()
                .map(|mut c| {
                    let mut rng = Pcg64Mcg::seed_from_u64(c.seed);
                    c.instrs =
                        generate_instructions(&worlds[c.world], &c.poses, &c.actions, &mut rng, 3);
                    c
                })
                .collect();
            Fixture { worlds, cases }
        })
    }

    /// `(direction word, slight?)` sequence of a text: "left" / "right" (slight when one of
    /// "slight", "slightly", "bear", "veer" is among the three words before) and "around".
    fn turn_words(text: &str) -> Vec<TurnKind> {
        let w = split_words(text);
        let mut out = Vec::new();
        for (i, word) in w.iter().enumerate() {
            let slight = w[i.saturating_sub(3)..i]
                .iter()
                .rev()
                .take_while(|p| !["left", "right", "around"].contains(&p.as_str()))
                .any(|p| ["slight", "slightly", "bear", "veer"].contains(&p.as_str()));
            match word.as_str() {
                "left" => out.push(if slight {
                    TurnKind::SlightLeft
                } else {
                    TurnKind::Left
                }),
                "right" => out.push(if slight {
                    TurnKind::SlightRight
                } else {
                    TurnKind::Right
                }),
                "around" => out.push(TurnKind::Around),
                _ => {}
            }
        }
        out
    }

    #[test]
    fn fixture_has_enough_paths() {
        let f = fixture();
        assert!(f.cases.len() >= 70, "{} paths", f.cases.len());
        assert!(f.cases.iter().all(|c| c.instrs.len() == 3));
        // The dense paths are sane: about one pose per 0.25 m or 15 degrees.
        assert!(f.cases.iter().all(|c| c.poses.len() < 400));
    }

    #[test]
    fn landmarks_named_are_visible_from_the_path() {
        let f = fixture();
        let cam = CameraConfig::default();
        let mut named = 0;
        for c in &f.cases {
            let world = &f.worlds[c.world];
            let all: Vec<u32> = c.instrs.iter().flat_map(|g| g.landmarks.clone()).collect();
            if all.is_empty() {
                continue;
            }
            // Independent of the analysis: the free function, pose by pose.
            let mut seen: Vec<u32> = Vec::new();
            for p in &c.poses {
                for (o, px) in visible_objects(world, p, &cam) {
                    if px >= 12 && !seen.contains(&o) {
                        seen.push(o);
                    }
                }
            }
            for g in &c.instrs {
                for &o in &g.landmarks {
                    named += 1;
                    assert!(seen.contains(&o), "{}: object {o} is never visible", g.text);
                    let cat = &world.scene.objects[o as usize].category;
                    assert!(
                        g.text.contains(cat.as_str()),
                        "{} does not name {cat}",
                        g.text
                    );
                }
            }
        }
        assert!(named > 100, "only {named} landmark mentions");
    }

    #[test]
    fn rooms_named_are_on_the_path() {
        let f = fixture();
        for c in &f.cases {
            let scene = &f.worlds[c.world].scene;
            let on_path: Vec<u32> = c
                .poses
                .iter()
                .filter_map(|p| scene.room_at(p.position).map(|r| r.id))
                .collect();
            for g in &c.instrs {
                for r in &g.rooms {
                    assert!(on_path.contains(r), "{}: room {r} is off the path", g.text);
                }
                for room in &scene.rooms {
                    if !on_path.contains(&room.id) {
                        let phrase = format!("the {}", room.room_type);
                        let hit = g.text.to_lowercase().match_indices(&phrase).any(|(i, _)| {
                            // "the bedroom" must not be matched inside "the bedroom..."-words.
                            let after = g.text[i + phrase.len()..].chars().next();
                            !after.is_some_and(|ch| ch.is_alphanumeric())
                        });
                        assert!(
                            !hit,
                            "{}: names the {} off the path",
                            g.text, room.room_type
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn turn_words_agree_with_the_turns() {
        let f = fixture();
        let cfg = InstructionConfig::default();
        let mut turns = 0;
        for c in &f.cases {
            for g in &c.instrs {
                let kinds: Vec<TurnKind> = g.turns.iter().map(|t| t.kind).collect();
                assert_eq!(turn_words(&g.text), kinds, "{}", g.text);
                let mut last_end = 0;
                for t in &g.turns {
                    turns += 1;
                    assert!(t.start >= last_end && t.end <= c.poses.len(), "{t:?}");
                    last_end = t.end;
                    let net: f32 = (t.start..t.end)
                        .map(|i| wrap_angle(c.poses[i + 1].yaw - c.poses[i].yaw))
                        .sum::<f32>()
                        .to_degrees();
                    assert_eq!(
                        TurnKind::classify(net, &cfg),
                        Some(t.kind),
                        "{t:?}: net {net}"
                    );
                    // The turn happens in place mostly: the range starts and ends with turns.
                    assert_ne!(c.actions[t.start], Action::MoveForward);
                    assert_ne!(c.actions[t.end - 1], Action::MoveForward);
                }
            }
        }
        assert!(turns > 50, "only {turns} turns named");
    }

    #[test]
    fn enough_patterns_and_they_are_used() {
        let distinct: std::collections::BTreeSet<&str> =
            PATTERNS.iter().map(|p| p.template).collect();
        assert_eq!(distinct.len(), PATTERNS.len(), "duplicate templates");
        assert!(PATTERNS.len() >= 30);
        // Every segment type has several patterns.
        use PatternKind as K;
        let groups: [&[K]; 8] = [
            &[K::Exit],
            &[K::Enter, K::EnterPrefix],
            &[K::Turn, K::TurnAt, K::SlightTurn, K::TurnAround],
            &[K::Straight, K::StraightDist, K::StraightShort],
            &[K::Pass, K::PassSee],
            &[K::Traverse, K::TraverseHall],
            &[K::StopNext, K::StopNear],
            &[K::StopRoom],
        ];
        for g in groups {
            let n = PATTERNS.iter().filter(|p| g.contains(&p.kind)).count();
            assert!(n >= 3, "{g:?} has {n} patterns");
        }
        let doorway = PATTERNS
            .iter()
            .filter(|p| p.template.contains("doorway"))
            .count();
        assert!(doorway >= 3);
        let f = fixture();
        let mut used = std::collections::BTreeSet::new();
        for g in f.cases.iter().flat_map(|c| &c.instrs) {
            used.extend(g.patterns.iter().copied());
        }
        println!("{} of {} patterns used", used.len(), PATTERNS.len());
        assert!(used.len() >= 30, "only {} patterns used", used.len());
    }

    #[test]
    fn instructions_differ_and_are_deterministic() {
        let f = fixture();
        let mut all_same = 0;
        for c in &f.cases {
            let t: Vec<&str> = c.instrs.iter().map(|g| g.text.as_str()).collect();
            if t.iter().all(|x| *x == t[0]) {
                all_same += 1;
            }
        }
        assert_eq!(all_same, 0, "paths with three identical instructions");
        for c in f.cases.iter().step_by(9) {
            let mut rng = Pcg64Mcg::seed_from_u64(c.seed);
            let again =
                generate_instructions(&f.worlds[c.world], &c.poses, &c.actions, &mut rng, 3);
            assert_eq!(again, c.instrs);
        }
    }

    #[test]
    fn instructions_look_like_r2r() {
        let f = fixture();
        let mut words = Vec::new();
        for g in f.cases.iter().flat_map(|c| &c.instrs) {
            let n = g.word_count();
            assert!(
                (MIN_WORDS..=MAX_WORDS).contains(&n),
                "{n} words: {}",
                g.text
            );
            words.push(n);
            for s in g.text.split_inclusive('.') {
                let s = s.trim();
                assert!(s.ends_with('.'), "{}", g.text);
                assert!(
                    s.chars().next().is_some_and(|c| c.is_uppercase()),
                    "{}",
                    g.text
                );
            }
            assert!(
                !g.text.contains("  ") && !g.text.contains(" ,"),
                "{}",
                g.text
            );
            let w: Vec<&str> = g.text.split_whitespace().collect();
            for pair in w.windows(2) {
                let vowel = pair[1].starts_with(['a', 'e', 'i', 'o', 'u']);
                let bad = (pair[0].eq_ignore_ascii_case("a") && vowel)
                    || (pair[0].eq_ignore_ascii_case("an") && !vowel);
                assert!(!bad, "article: {}", g.text);
            }
        }
        let mean = words.iter().sum::<usize>() as f64 / words.len() as f64;
        println!("{} instructions, mean {mean:.1} words", words.len());
        assert!((12.0..=45.0).contains(&mean), "mean {mean}");
    }

    #[test]
    fn vocabulary_is_sensible() {
        let f = fixture();
        let texts: Vec<&str> = f
            .cases
            .iter()
            .flat_map(|c| c.instrs.iter().map(|g| g.text.as_str()))
            .take(200)
            .collect();
        assert_eq!(texts.len(), 200);
        let vocab = Vocab::from_corpus(&texts, 1);
        println!("vocabulary of 200 instructions: {} words", vocab.len());
        assert!((80..=400).contains(&vocab.len()), "{}", vocab.len());
        for w in ["walk", "turn", "left", "right", "stop", "the", "kitchen"] {
            assert!(vocab.index_of(w).is_some(), "missing {w}");
        }
    }

    #[test]
    fn degenerate_paths_do_not_panic() {
        let f = fixture();
        let world = &f.worlds[0];
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        assert!(generate_instructions(world, &[], &[], &mut rng, 2).len() == 2);
        let p = f.cases[0].poses[0];
        let one = generate_instructions(world, &[p], &[Action::Stop], &mut rng, 3);
        assert_eq!(one.len(), 3);
        assert!(
            one.iter()
                .all(|g| g.text.ends_with('.') && g.turns.is_empty())
        );
    }

    #[test]
    fn print_examples() {
        let f = fixture();
        for c in f.cases.iter().step_by(8).take(10) {
            let scene = &f.worlds[c.world].scene;
            println!(
                "[{} | {} poses] {}",
                scene.id,
                c.poses.len(),
                c.instrs[0].text
            );
        }
        let c = &f.cases[0];
        for g in &c.instrs {
            println!("  variant: {}", g.text);
        }
    }

    #[test]
    fn visibility_counts_object_pixels() {
        let f = fixture();
        let world = &f.worlds[0];
        let lookup = ObjectLookup::new(&world.scene);
        let cam = CameraConfig::default();
        // Stand 1.2 m in front of an object's centre, facing it.
        let mut checked = 0;
        for o in &world.scene.objects {
            let c = o.center();
            for k in 0..8 {
                let yaw = k as f32 * std::f32::consts::FRAC_PI_4;
                let from = Pose::new(Vec3::new(c.x, 0.0, c.z), yaw);
                let p = from.position - from.forward() * 1.5;
                if !world.navmesh().is_navigable(p) {
                    continue;
                }
                let pose = Pose::new(p, yaw);
                let seen = lookup.visible_objects(world, &pose, &cam);
                let px: u32 = seen.iter().map(|s| s.1).sum();
                assert!(px <= cam.width * cam.height);
                assert!(seen.windows(2).all(|w| w[0].1 >= w[1].1));
                if seen.iter().any(|s| s.0 == o.id && s.1 >= 12) {
                    checked += 1;
                }
                assert_eq!(seen, visible_objects(world, &pose, &cam));
                break;
            }
        }
        assert!(checked >= 3, "{checked} objects seen from 1.5 m");
    }
}
