//! Agent motion with VLN-CE semantics: STOP, MOVE_FORWARD (0.25 m), TURN_LEFT / TURN_RIGHT
//! (15°; RxR uses 30°), forward moves filtered by the navmesh with sliding like habitat's
//! `try_step`, and habitat's `collided` flag. Per-step code cannot fail.

use serde::{Deserialize, Serialize};

use crate::navmesh::NavMesh;
use crate::pose::{Pose, wrap_angle};

/// A primitive action, numbered as VLN-CE numbers them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum Action {
    /// End the episode.
    Stop = 0,
    /// Move forward by the step size.
    MoveForward = 1,
    /// Turn left (counter-clockwise seen from above) by the turn angle.
    TurnLeft = 2,
    /// Turn right by the turn angle.
    TurnRight = 3,
}

impl Action {
    /// All actions in id order.
    pub const ALL: [Action; 4] = [
        Action::Stop,
        Action::MoveForward,
        Action::TurnLeft,
        Action::TurnRight,
    ];

    /// The VLN-CE action id.
    pub fn id(self) -> u8 {
        self as u8
    }

    /// The action with VLN-CE id `id`.
    pub fn from_id(id: u8) -> Option<Self> {
        Self::ALL.get(id as usize).copied()
    }
}

/// Step size, turn angle and sliding; defaults are R2R-CE's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionConfig {
    /// Metres per MOVE_FORWARD (default 0.25).
    pub forward_step: f32,
    /// Degrees per TURN_LEFT / TURN_RIGHT (default 15; RxR-CE uses 30).
    pub turn_angle_deg: f32,
    /// Slide along obstacles instead of stopping at them (default true, as in R2R-CE).
    pub allow_sliding: bool,
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self {
            forward_step: 0.25,
            turn_angle_deg: 15.0,
            allow_sliding: true,
        }
    }
}

impl MotionConfig {
    /// Lists every out-of-range field.
    pub fn validate(&self) -> Result<(), Vec<String>> {
        let mut p = Vec::new();
        if !(self.forward_step > 0.0 && self.forward_step <= 2.0) {
            p.push(format!(
                "forward_step {} is outside (0, 2] m",
                self.forward_step
            ));
        }
        if !(self.turn_angle_deg > 0.0 && self.turn_angle_deg <= 180.0) {
            p.push(format!(
                "turn_angle_deg {} is outside (0, 180]",
                self.turn_angle_deg
            ));
        }
        if p.is_empty() { Ok(()) } else { Err(p) }
    }

    /// The turn angle in radians.
    pub fn turn_angle(&self) -> f32 {
        self.turn_angle_deg.to_radians()
    }
}

/// What one action did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    /// The pose after the action.
    pub pose: Pose,
    /// Habitat's flag: the forward move covered less than asked
    /// (`moved² + 1e-5 < asked²`, horizontal distances).
    pub collided: bool,
}

/// Applies `action` to `pose`. STOP leaves the pose as it is (the episode logic ends there).
pub fn step(nav: &NavMesh, pose: Pose, action: Action, cfg: &MotionConfig) -> StepOutcome {
    match action {
        Action::Stop => StepOutcome {
            pose,
            collided: false,
        },
        Action::TurnLeft => StepOutcome {
            pose: Pose::new(pose.position, wrap_angle(pose.yaw + cfg.turn_angle())),
            collided: false,
        },
        Action::TurnRight => StepOutcome {
            pose: Pose::new(pose.position, wrap_angle(pose.yaw - cfg.turn_angle())),
            collided: false,
        },
        Action::MoveForward => {
            let target = pose.position + pose.forward() * cfg.forward_step;
            let end = nav.try_step(pose.position, target, cfg.allow_sliding);
            let moved = (end - pose.position).truncate_y();
            let asked = (target - pose.position).truncate_y();
            let collided = moved.length_squared() + 1e-5 < asked.length_squared();
            StepOutcome {
                pose: Pose::new(end, pose.yaw),
                collided,
            }
        }
    }
}

/// Horizontal part of a vector.
trait TruncateY {
    fn truncate_y(self) -> glam::Vec2;
}

impl TruncateY for glam::Vec3 {
    #[inline]
    fn truncate_y(self) -> glam::Vec2 {
        glam::Vec2::new(self.x, self.z)
    }
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use super::*;
    use crate::fixtures::two_rooms;
    use crate::navmesh::NavMeshSettings;

    #[test]
    fn forward_turns_and_collisions() {
        let nav = NavMesh::build(&two_rooms(), &NavMeshSettings::default()).unwrap();
        let cfg = MotionConfig::default();
        let p0 = Pose::new(Vec3::new(2.0, 0.0, 2.0), 0.0);
        let f = step(&nav, p0, Action::MoveForward, &cfg);
        assert!(!f.collided);
        assert!((f.pose.position - Vec3::new(2.0, 0.0, 1.75)).length() < 1e-5);
        let l = step(&nav, p0, Action::TurnLeft, &cfg);
        assert!((l.pose.yaw - 15f32.to_radians()).abs() < 1e-6);
        let r = step(&nav, l.pose, Action::TurnRight, &cfg);
        assert!(r.pose.yaw.abs() < 1e-6);
        // Walking into the north wall at z = 0.05: stops at the eroded edge and collides.
        let mut p = p0;
        let mut collided = false;
        for _ in 0..12 {
            let o = step(&nav, p, Action::MoveForward, &cfg);
            collided |= o.collided;
            p = o.pose;
            assert!(nav.is_navigable(p.position));
        }
        assert!(
            collided && p.position.z > 0.14 && p.position.z < 0.2,
            "{:?}",
            p.position
        );
    }

    #[test]
    fn action_ids_are_vlnce() {
        for a in Action::ALL {
            assert_eq!(Action::from_id(a.id()), Some(a));
        }
        assert_eq!(Action::MoveForward.id(), 1);
        assert_eq!(Action::from_id(4), None);
    }
}
