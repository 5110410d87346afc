//! The shortest-path expert (oracle) with VLN-CE's follower semantics
//! (`ShortestPathFollowerCompat`, the follower the R2R-CE ground truth was made with): STOP once
//! within the goal radius; otherwise face the next corner of the shortest path — forward when
//! the heading error is within one turn angle, else the turn that reduces it.
//!
//! It answers "best action from this pose" for any pose (DAgger needs that), and rolls out whole
//! episodes; the number of primitive actions it takes (STOP included) is |τ*|, the expert length
//! that dynamic early stopping budgets against.

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::geodesic::PathFinder;
use crate::motion::{Action, MotionConfig, step};
use crate::pose::{Pose, wrap_angle};

/// Expert settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExpertConfig {
    /// STOP when the geodesic distance to the goal is at most this (default 0.5 m, habitat's
    /// `ShortestPathSensor` GOAL_RADIUS).
    pub goal_radius: f32,
    /// Give up after this many actions (default 500, VLN-CE's MAX_EPISODE_STEPS).
    pub max_steps: usize,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self {
            goal_radius: 0.5,
            max_steps: 500,
        }
    }
}

/// The expert's best action at `pose` for reaching `goal`. `None` when the goal cannot be
/// reached from here (habitat's follower errors; callers usually STOP).
pub fn best_action(
    paths: &PathFinder,
    pose: &Pose,
    goal: Vec3,
    motion: &MotionConfig,
    cfg: &ExpertConfig,
) -> Option<Action> {
    let path = paths.shortest_path(pose.position, goal)?;
    if path.length <= cfg.goal_radius {
        return Some(Action::Stop);
    }
    // The next corner that is not (numerically) where we stand.
    let here = pose.position;
    let next = path
        .points
        .iter()
        .skip(1)
        .find(|p| horizontal(**p - here) > 1e-3)
        .copied()?;
    let want = Pose::yaw_towards(here, next);
    let err = wrap_angle(want - pose.yaw);
    let turn = motion.turn_angle();
    if err.abs() <= turn + 1e-6 {
        return Some(Action::MoveForward);
    }
    // Turn the way that reduces the error (the compat follower simulates a left turn and
    // keeps it if the angle shrank).
    let after_left = wrap_angle(want - (pose.yaw + turn)).abs();
    Some(if after_left < err.abs() {
        Action::TurnLeft
    } else {
        Action::TurnRight
    })
}

fn horizontal(v: Vec3) -> f32 {
    (v.x * v.x + v.z * v.z).sqrt()
}

/// An expert rollout.
#[derive(Clone, Debug, PartialEq)]
pub struct ExpertTrajectory {
    /// The poses before each action, then the final pose (`actions.len() + 1` entries).
    pub poses: Vec<Pose>,
    /// The actions taken; ends with STOP when the expert reached the goal radius.
    pub actions: Vec<Action>,
    /// Whether it stopped within the goal radius (false: step limit or unreachable goal).
    pub reached: bool,
}

impl ExpertTrajectory {
    /// |τ*|: the number of primitive actions, STOP included.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// Whether no action was taken.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// The dense positions after each action, starting at the start (VLN-CE's GT `locations`).
    pub fn locations(&self) -> Vec<Vec3> {
        self.poses.iter().map(|p| p.position).collect()
    }

    /// Number of MOVE_FORWARD actions.
    pub fn forward_steps(&self) -> usize {
        self.actions
            .iter()
            .filter(|a| **a == Action::MoveForward)
            .count()
    }
}

/// Runs the expert from `start` to `goal`.
pub fn rollout(
    paths: &PathFinder,
    start: Pose,
    goal: Vec3,
    motion: &MotionConfig,
    cfg: &ExpertConfig,
) -> ExpertTrajectory {
    let mut pose = start;
    let (mut poses, mut actions) = (vec![pose], Vec::new());
    // A follower that turns back and forth without progress is cut off like habitat's
    // thrashing guard: after 16 alternating turns it moves forward once.
    let mut alternating = 0;
    while actions.len() < cfg.max_steps {
        let Some(mut a) = best_action(paths, &pose, goal, motion, cfg) else {
            break;
        };
        if let (Some(&prev), Action::TurnLeft | Action::TurnRight) = (actions.last(), a) {
            let flip = matches!(
                (prev, a),
                (Action::TurnLeft, Action::TurnRight) | (Action::TurnRight, Action::TurnLeft)
            );
            alternating = if flip { alternating + 1 } else { 0 };
            if alternating >= 16 {
                a = Action::MoveForward;
                alternating = 0;
            }
        }
        actions.push(a);
        if a == Action::Stop {
            poses.push(pose);
            return ExpertTrajectory {
                poses,
                actions,
                reached: true,
            };
        }
        pose = step(paths.navmesh(), pose, a, motion).pose;
        poses.push(pose);
    }
    ExpertTrajectory {
        poses,
        actions,
        reached: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::two_rooms;
    use crate::navmesh::{NavMesh, NavMeshSettings};

    #[test]
    fn expert_walks_through_the_door_and_stops() {
        let pf = PathFinder::new(
            NavMesh::build(&two_rooms(), &NavMeshSettings::default()).unwrap(),
            4,
        );
        let (start, goal) = (
            Pose::new(Vec3::new(1.0, 0.0, 0.5), 0.0),
            Vec3::new(7.0, 0.0, 0.7),
        );
        let t = rollout(
            &pf,
            start,
            goal,
            &MotionConfig::default(),
            &ExpertConfig::default(),
        );
        assert!(t.reached, "{:?}", t.actions);
        assert_eq!(t.actions.last(), Some(&Action::Stop));
        let end = t.poses.last().unwrap().position;
        assert!(pf.geodesic_distance(end, goal) <= 0.5);
        // Roughly the geodesic in forward steps, plus turns.
        let d = pf.geodesic_distance(start.position, goal);
        let fw = t.forward_steps() as f32 * 0.25;
        assert!(
            fw >= d - 0.5 - 0.25 && fw <= d * 1.15,
            "forward {fw} m for {d} m"
        );
        assert_eq!(t.poses.len(), t.actions.len() + 1);
    }

    #[test]
    fn best_action_turns_towards_the_path() {
        let pf = PathFinder::new(
            NavMesh::build(&two_rooms(), &NavMeshSettings::default()).unwrap(),
            4,
        );
        let (m, c) = (MotionConfig::default(), ExpertConfig::default());
        let goal = Vec3::new(3.0, 0.0, 2.0);
        // Goal straight ahead (-Z is ahead at yaw 0): forward. Behind-left: turn left.
        let p = Pose::new(Vec3::new(3.0, 0.0, 3.5), 0.0);
        assert_eq!(
            best_action(&pf, &p, goal, &m, &c),
            Some(Action::MoveForward)
        );
        let p = Pose::new(Vec3::new(3.0, 0.0, 3.5), -std::f32::consts::FRAC_PI_2 - 0.3);
        assert_eq!(best_action(&pf, &p, goal, &m, &c), Some(Action::TurnLeft));
        let p = Pose::new(Vec3::new(3.0, 0.0, 2.2), 0.0);
        assert_eq!(best_action(&pf, &p, goal, &m, &c), Some(Action::Stop));
        assert_eq!(
            best_action(&pf, &p, Vec3::new(6.3, 0.8, 1.3), &m, &c),
            None,
            "box top is unreachable"
        );
    }
}

#[cfg(test)]
mod apartment_tests {
    use rand::SeedableRng;

    use super::*;
    use crate::World;
    use crate::navmesh::NavMeshSettings;
    use crate::procgen::{ProcgenConfig, Split, generate_split_scene};

    /// Unfiltered: every connected random pair at 4–16 m counts, so this is the expert's own
    /// success rate, not the dataset's (which keeps only successful paths).
    #[test]
    fn expert_succeeds_on_random_pairs() {
        let (m, c) = (MotionConfig::default(), ExpertConfig::default());
        let (mut tried, mut ok, mut stopped_near) = (0, 0, 0);
        for i in 0..10 {
            let scene = generate_split_scene(Split::ValUnseen, i, &ProcgenConfig::default());
            let w = World::build(scene, &NavMeshSettings::default()).unwrap();
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(i as u64);
            let mut pairs = 0;
            while pairs < 30 {
                let nav = w.navmesh();
                let (a, b) = (
                    nav.random_navigable_point(&mut rng),
                    nav.random_navigable_point(&mut rng),
                );
                let d = w.paths.geodesic_distance(a, b);
                if !(4.0..=16.0).contains(&d) {
                    continue;
                }
                pairs += 1;
                tried += 1;
                let t = rollout(&w.paths, Pose::new(a, (i * pairs) as f32), b, &m, &c);
                let end = t.poses.last().unwrap().position;
                ok += t.reached as usize;
                stopped_near += (t.reached && w.paths.geodesic_distance(end, b) < 3.0) as usize;
            }
        }
        let rate = stopped_near as f64 / tried as f64;
        eprintln!("expert: {ok}/{tried} reached the goal radius, success rate {rate:.4}");
        assert!(rate >= 0.99, "expert success {rate}");
    }
}
