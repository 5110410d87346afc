//! Agent pose: a position on the floor and a heading (yaw about +Y), with habitat's conventions.
//!
//! At yaw 0 the agent faces −Z; a positive yaw turns it left (counter-clockwise seen from above).
//! Rotations are stored in datasets as `[x, y, z, w]` quaternions about +Y.

use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

/// Where the agent stands (its base, on the floor) and where it faces.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Base position in metres.
    pub position: Vec3,
    /// Heading in radians, counter-clockwise about +Y; 0 faces −Z.
    pub yaw: f32,
}

impl Pose {
    /// A pose at `position` facing `yaw`.
    pub fn new(position: Vec3, yaw: f32) -> Self {
        Self { position, yaw }
    }

    /// Unit forward vector in the XZ plane.
    #[inline]
    pub fn forward(&self) -> Vec3 {
        Vec3::new(-self.yaw.sin(), 0.0, -self.yaw.cos())
    }

    /// Unit right vector in the XZ plane.
    #[inline]
    pub fn right(&self) -> Vec3 {
        Vec3::new(self.yaw.cos(), 0.0, -self.yaw.sin())
    }

    /// The rotation as an `[x, y, z, w]` quaternion (VLN-CE's `start_rotation`).
    pub fn rotation_xyzw(&self) -> [f32; 4] {
        let q = Quat::from_rotation_y(self.yaw);
        [q.x, q.y, q.z, q.w]
    }

    /// The yaw of an `[x, y, z, w]` quaternion, keeping only its rotation about +Y (the
    /// follower zeroes the other components the same way).
    pub fn yaw_from_xyzw(q: [f32; 4]) -> f32 {
        let v = Quat::from_xyzw(q[0], q[1], q[2], q[3]) * Vec3::NEG_Z;
        (-v.x).atan2(-v.z)
    }

    /// The yaw that faces from `from` towards `to` in the XZ plane.
    pub fn yaw_towards(from: Vec3, to: Vec3) -> f32 {
        let d = to - from;
        (-d.x).atan2(-d.z)
    }
}

/// Wraps an angle into (−π, π].
#[inline]
pub fn wrap_angle(a: f32) -> f32 {
    let mut a = a.rem_euclid(std::f32::consts::TAU);
    if a > std::f32::consts::PI {
        a -= std::f32::consts::TAU;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_quaternion_round_trip() {
        for k in -12..12 {
            let yaw = k as f32 * 0.5;
            let p = Pose::new(Vec3::ZERO, yaw);
            let back = Pose::yaw_from_xyzw(p.rotation_xyzw());
            assert!(wrap_angle(back - yaw).abs() < 1e-5, "{yaw} -> {back}");
        }
    }

    #[test]
    fn forward_and_towards_agree() {
        let p = Pose::new(Vec3::ZERO, 0.7);
        let target = p.forward() * 3.0;
        assert!(wrap_angle(Pose::yaw_towards(Vec3::ZERO, target) - 0.7).abs() < 1e-5);
        assert!((Pose::new(Vec3::ZERO, 0.0).forward() - Vec3::NEG_Z).length() < 1e-6);
        // Turning left by 90 degrees faces -X.
        let left = Pose::new(Vec3::ZERO, std::f32::consts::FRAC_PI_2).forward();
        assert!((left - Vec3::NEG_X).length() < 1e-6);
    }
}
