//! Stage 2, path analysis: from the dense expert poses and actions, the rooms traversed, the
//! turns (classified by [`InstructionConfig`]'s thresholds), the landmarks passed, the stop
//! landmark and the final room; and [`Names`], the unambiguous ways to name an object.

use std::collections::{BTreeMap, HashMap};

use glam::Vec3;
use rayon::prelude::*;

use super::{InstructionConfig, ObjectLookup};
use crate::motion::Action;
use crate::pose::{Pose, wrap_angle};
use crate::scene::{Object, Scene};
use crate::world::World;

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
        rooms_in_order(&self.room_per_pose)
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

    // Runs of forward / turn steps, then the turns they make.
    let merged = merge_turns(step_runs(poses, actions), cfg);
    let (turns, initial_leg_m) = turn_events(&merged, cfg);
    let path_length_m: f32 = poses.windows(2).map(|w| xz_step(&w[0], &w[1])).sum();

    // Rooms.
    let room_per_pose: Vec<Option<u32>> = poses
        .iter()
        .map(|p| scene.room_at(p.position).map(|r| r.id))
        .collect();
    let visits = room_visits(&room_per_pose);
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
    let sightings = collect_sightings(scene, poses, &per_pose, cfg);

    // Landmarks: the one at the goal, and those passed on the way.
    let landmarks = Landmarks {
        scene,
        cfg,
        names: Names::new(scene),
        rooms_on_path: rooms_in_order(&room_per_pose),
    };
    let (stop_landmark, stop_distance_m) = landmarks.stop_landmark(poses, &per_pose, final_room);
    let passed = landmarks.passed(&sightings, &visits, stop_landmark, poses.len());

    PathAnalysis {
        room_per_pose,
        visits,
        turns,
        initial_leg_m,
        sightings,
        passed,
        stop_landmark,
        stop_distance_m,
        final_room,
        path_length_m,
    }
}

/// Groups the steps into runs of forward and of turn steps (turn steps without a yaw change
/// are dropped).
fn step_runs(poses: &[Pose], actions: &[Action]) -> Vec<Run> {
    let n = poses.len();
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
    runs
}

/// Merges turn, short forward, turn (walking under [`InstructionConfig::min_leg_m`]) into one
/// turn run.
fn merge_turns(runs: Vec<Run>, cfg: &InstructionConfig) -> Vec<Run> {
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
    merged
}

/// The turn events of the runs (turn runs big enough to mention), each with the forward
/// distance after it, and the forward distance before the first one.
fn turn_events(merged: &[Run], cfg: &InstructionConfig) -> (Vec<TurnEvent>, f32) {
    let mut turns: Vec<TurnEvent> = Vec::new();
    let mut initial_leg_m = 0.0;
    for r in merged {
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
    (turns, initial_leg_m)
}

/// The stays in rooms along the path, without one- or two-pose excursions into a room and
/// straight back.
fn room_visits(room_per_pose: &[Option<u32>]) -> Vec<RoomVisit> {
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
    visits
}

/// Every room of `room_per_pose`, unique, in order of first visit.
fn rooms_in_order(room_per_pose: &[Option<u32>]) -> Vec<u32> {
    let mut out: Vec<u32> = Vec::new();
    for r in room_per_pose.iter().flatten() {
        if !out.contains(r) {
            out.push(*r);
        }
    }
    out
}

/// How each object visible from some pose (by [`InstructionConfig::min_pixels`]) was seen,
/// and the pose closest to it, by object id.
fn collect_sightings(
    scene: &Scene,
    poses: &[Pose],
    per_pose: &[Vec<(u32, u32)>],
    cfg: &InstructionConfig,
) -> Vec<Sighting> {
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
    by_object.into_values().collect()
}

/// The first pose within [`InstructionConfig::final_window_m`] walking distance of the goal.
fn final_window_start(poses: &[Pose], cfg: &InstructionConfig) -> usize {
    let mut final_start = poses.len().saturating_sub(1);
    let mut remaining = 0.0;
    while final_start > 0 {
        let d = xz_step(&poses[final_start - 1], &poses[final_start]);
        if remaining + d > cfg.final_window_m {
            break;
        }
        remaining += d;
        final_start -= 1;
    }
    final_start
}

/// What choosing landmarks needs: the scene, the thresholds, and how objects can be named
/// given the rooms on the path.
struct Landmarks<'a> {
    scene: &'a Scene,
    cfg: &'a InstructionConfig,
    names: Names,
    rooms_on_path: Vec<u32>,
}

impl Landmarks<'_> {
    /// Whether object `o` has an unambiguous name on this path.
    fn nameable(&self, o: u32) -> bool {
        !self
            .names
            .options(self.scene, o, &self.rooms_on_path)
            .is_empty()
    }

    /// The nameable object nearest to the goal, within [`InstructionConfig::stop_distance_m`],
    /// visible from the final poses and not in another room than the final one; with its XZ
    /// distance from the goal (infinite when there is none).
    fn stop_landmark(
        &self,
        poses: &[Pose],
        per_pose: &[Vec<(u32, u32)>],
        final_room: Option<u32>,
    ) -> (Option<u32>, f32) {
        let (scene, cfg) = (self.scene, self.cfg);
        let final_start = final_window_start(poses, cfg);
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
                if d <= cfg.stop_distance_m && d < stop_distance_m && self.nameable(o) {
                    stop_distance_m = d;
                    stop_landmark = Some(o);
                }
            }
        }
        (stop_landmark, stop_distance_m)
    }

    /// Landmarks passed, in path order: near the path, seen before (or as) they are passed, in
    /// the room where they are passed, not at the goal; at most two per room visit, the most
    /// prominent. `n` is the number of poses.
    fn passed(
        &self,
        sightings: &[Sighting],
        visits: &[RoomVisit],
        stop_landmark: Option<u32>,
        n: usize,
    ) -> Vec<u32> {
        let (scene, cfg) = (self.scene, self.cfg);
        let last_index = n.saturating_sub(1);
        let mut passed_by_visit: BTreeMap<usize, Vec<&Sighting>> = BTreeMap::new();
        for s in sightings {
            if Some(s.object) == stop_landmark
                || s.closest_m > cfg.pass_distance_m
                || s.first_seen > s.closest_pose + 2
                || s.closest_pose + 4 > last_index
                || !self.nameable(s.object)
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
        passed.into_iter().map(|(_, o)| o).collect()
    }
}

/// How often each name occurs, scene-wide and per room, to name objects unambiguously.
pub(super) struct Names {
    cat: HashMap<String, usize>,
    color_cat: HashMap<(String, String), usize>,
    room_cat: HashMap<(u32, String), usize>,
    room_color_cat: HashMap<(u32, String, String), usize>,
}

impl Names {
    pub(super) fn new(scene: &Scene) -> Self {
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
    pub(super) fn options(
        &self,
        scene: &Scene,
        o: u32,
        path_rooms: &[u32],
    ) -> Vec<(String, Option<u32>)> {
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
