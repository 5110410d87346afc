//! R2R-style episode sampling: a start pose and a goal beside a nameable object on the navmesh of
//! a scene, a geodesic distance in a configurable range, a room change on most paths, the
//! expert's dense trajectory as ground truth and a sparse reference path. Deterministic from a
//! seed.

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::expert::{ExpertConfig, ExpertTrajectory, rollout};
use crate::motion::MotionConfig;
use crate::pose::Pose;
use crate::world::World;

/// Sampling constraints; defaults follow R2R's path statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplerConfig {
    /// Shortest geodesic start–goal distance in metres (default 4).
    pub min_geodesic: f32,
    /// Longest geodesic start–goal distance in metres (default 16).
    pub max_geodesic: f32,
    /// Probability that a path must end in a different room than it starts (default 0.9).
    pub room_change_prob: f32,
    /// The goal stands at most this far from its landmark object's bounding box (default 1.0 m).
    pub goal_object_distance: f32,
    /// Spacing of the sparse reference path's nodes (default 2.0 m, like MP3D's nav graph).
    pub reference_spacing: f32,
    /// Attempts per path before giving up on a scene (default 400).
    pub max_attempts: u32,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self {
            min_geodesic: 4.0,
            max_geodesic: 16.0,
            room_change_prob: 0.9,
            goal_object_distance: 1.0,
            reference_spacing: 2.0,
            max_attempts: 400,
        }
    }
}

impl SamplerConfig {
    /// Lists every inconsistent field.
    pub fn validate(&self) -> Result<(), Vec<String>> {
        let mut p = Vec::new();
        if self.min_geodesic.is_nan()
            || self.min_geodesic <= 0.0
            || self.min_geodesic > self.max_geodesic
        {
            p.push(format!(
                "min_geodesic {} must be positive and at most max_geodesic {}",
                self.min_geodesic, self.max_geodesic
            ));
        }
        if !(0.0..=1.0).contains(&self.room_change_prob) {
            p.push(format!(
                "room_change_prob {} is outside [0, 1]",
                self.room_change_prob
            ));
        }
        if self.goal_object_distance.is_nan() || self.goal_object_distance <= 0.0 {
            p.push(format!(
                "goal_object_distance {} must be positive",
                self.goal_object_distance
            ));
        }
        if self.reference_spacing.is_nan() || self.reference_spacing <= 0.0 {
            p.push(format!(
                "reference_spacing {} must be positive",
                self.reference_spacing
            ));
        }
        if self.max_attempts == 0 {
            p.push("max_attempts must be at least 1".into());
        }
        if p.is_empty() { Ok(()) } else { Err(p) }
    }
}

/// A sampled path: what every instruction of one R2R trajectory shares.
#[derive(Clone, Debug, PartialEq)]
pub struct SampledPath {
    /// Start pose.
    pub start: Pose,
    /// Goal position (on the navmesh).
    pub goal: Vec3,
    /// The object the goal stands beside (`None` on a mesh without object annotations).
    pub goal_object: Option<u32>,
    /// Geodesic start–goal distance.
    pub geodesic: f32,
    /// Sparse reference path: start, nodes about `reference_spacing` apart along the shortest
    /// path, goal.
    pub reference_path: Vec<Vec3>,
    /// The expert's rollout (dense ground truth).
    pub expert: ExpertTrajectory,
}

/// Samples one path in `world`; `None` when `max_attempts` found none.
pub fn sample_path(
    world: &World,
    seed: u64,
    cfg: &SamplerConfig,
    motion: &MotionConfig,
    expert: &ExpertConfig,
) -> Option<SampledPath> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let nav = world.navmesh();
    let objects = &world.scene.objects;
    for _ in 0..cfg.max_attempts {
        // R2R's paths end at a landmark: beside an annotated object. A mesh without annotations
        // (a user's scan) gets a random point of its main floor instead.
        let (goal, goal_object) = if objects.is_empty() {
            (nav.random_navigable_point(&mut rng), None)
        } else {
            let obj = &objects[rng.random_range(0..objects.len())];
            let Some(goal) = goal_beside(world, obj, cfg.goal_object_distance, &mut rng) else {
                continue;
            };
            (goal, Some(obj.id))
        };
        let start = nav.random_navigable_point(&mut rng);
        let need_room_change = rng.random_bool(cfg.room_change_prob as f64);
        // Without room annotations there are no rooms to change between.
        if need_room_change && !world.scene.rooms.is_empty() {
            let (a, b) = (
                world.scene.room_at(start).map(|r| r.id),
                world.scene.room_at(goal).map(|r| r.id),
            );
            if a.is_none() || a == b {
                continue;
            }
        }
        let Some(path) = world.paths.shortest_path(start, goal) else {
            continue;
        };
        if !(cfg.min_geodesic..=cfg.max_geodesic).contains(&path.length) {
            continue;
        }
        let yaw = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
        let start_pose = Pose::new(path.points[0], yaw);
        let traj = rollout(&world.paths, start_pose, goal, motion, expert);
        if !traj.reached {
            continue;
        }
        let reference_path = resample(&path.points, cfg.reference_spacing);
        return Some(SampledPath {
            start: start_pose,
            goal,
            goal_object,
            geodesic: path.length,
            reference_path,
            expert: traj,
        });
    }
    None
}

/// A navigable point of the largest island within `max_dist` of the object's footprint, on its
/// floor, nearest to it among a few random candidates.
fn goal_beside(
    world: &World,
    obj: &crate::scene::Object,
    max_dist: f32,
    rng: &mut Pcg64Mcg,
) -> Option<Vec3> {
    let nav = world.navmesh();
    let floor = world
        .scene
        .room_at(obj.center())
        .map_or(obj.aabb_min.y, |r| r.floor_y);
    let mut best: Option<(f32, Vec3)> = None;
    for _ in 0..48 {
        let p = Vec3::new(
            rng.random_range(obj.aabb_min.x - max_dist..obj.aabb_max.x + max_dist),
            floor,
            rng.random_range(obj.aabb_min.z - max_dist..obj.aabb_max.z + max_dist),
        );
        let dx = (obj.aabb_min.x - p.x).max(p.x - obj.aabb_max.x).max(0.0);
        let dz = (obj.aabb_min.z - p.z).max(p.z - obj.aabb_max.z).max(0.0);
        let d = (dx * dx + dz * dz).sqrt();
        if d > max_dist || best.is_some_and(|(bd, _)| bd <= d) {
            continue;
        }
        let Some(cell) = nav.locate(p, 0.5) else {
            continue;
        };
        if nav.island_of(cell) == nav.main_island() {
            best = Some((d, Vec3::new(p.x, nav.cell_y(cell), p.z)));
        }
    }
    best.map(|(_, p)| p)
}

/// Points along the polyline every `spacing` metres (start and end kept).
pub fn resample(points: &[Vec3], spacing: f32) -> Vec<Vec3> {
    let mut out = vec![points[0]];
    let mut carry = 0.0;
    for w in points.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = a.distance(b);
        let mut t = spacing - carry;
        while t < len {
            out.push(a + (b - a) * (t / len));
            t += spacing;
        }
        carry = len - (t - spacing);
    }
    let last = *points.last().expect("non-empty polyline");
    if out.last().is_none_or(|p| p.distance(last) > 1e-4) {
        out.push(last);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::navmesh::NavMeshSettings;
    use crate::procgen::{ProcgenConfig, Split, generate_split_scene};

    #[test]
    fn resample_keeps_ends_and_spacing() {
        let pts = [
            Vec3::ZERO,
            Vec3::new(3.0, 0.0, 0.0),
            Vec3::new(3.0, 0.0, 2.5),
        ];
        let r = resample(&pts, 2.0);
        assert_eq!(r.first(), Some(&Vec3::ZERO));
        assert_eq!(r.last(), Some(&Vec3::new(3.0, 0.0, 2.5)));
        assert_eq!(r.len(), 4, "{r:?}");
        assert!((r[1] - Vec3::new(2.0, 0.0, 0.0)).length() < 1e-5);
        assert!((r[2] - Vec3::new(3.0, 0.0, 1.0)).length() < 1e-5);
    }

    #[test]
    fn sampled_paths_meet_the_constraints_and_are_deterministic() {
        let cfg = SamplerConfig::default();
        let (m, e) = (MotionConfig::default(), ExpertConfig::default());
        let (mut n, mut room_changes) = (0, 0);
        for i in 0..6 {
            let world = World::build(
                generate_split_scene(Split::Train, i, &ProcgenConfig::default()),
                &NavMeshSettings::default(),
            )
            .unwrap();
            for k in 0..5 {
                let Some(p) = sample_path(&world, 1000 * i as u64 + k, &cfg, &m, &e) else {
                    continue;
                };
                n += 1;
                assert!((4.0..=16.0).contains(&p.geodesic));
                assert!(p.expert.reached);
                let obj =
                    &world.scene.objects[p.goal_object.expect("apartments have objects") as usize];
                let lo = obj.aabb_min - Vec3::splat(1.01);
                let hi = obj.aabb_max + Vec3::splat(1.01);
                assert!(
                    p.goal.x >= lo.x && p.goal.x <= hi.x && p.goal.z >= lo.z && p.goal.z <= hi.z
                );
                let rooms = (
                    world.scene.room_at(p.start.position).map(|r| r.id),
                    world.scene.room_at(p.goal).map(|r| r.id),
                );
                room_changes += (rooms.0 != rooms.1) as usize;
                assert_eq!(p.reference_path.first(), Some(&p.start.position));
                assert_eq!(
                    sample_path(&world, 1000 * i as u64 + k, &cfg, &m, &e).as_ref(),
                    Some(&p)
                );
            }
        }
        assert!(n >= 20, "only {n} of 30 paths sampled");
        assert!(
            room_changes * 10 >= n * 7,
            "{room_changes} of {n} change rooms"
        );
    }
}
