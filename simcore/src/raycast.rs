//! Ray queries against a scene's triangles through parry3d's BVH.
//!
//! parry3d 0.31 works in glam types (`parry3d::math::Vector` is `glam::Vec3`), and so does all of
//! simcore: no nalgebra conversions anywhere in the hot loops. We call the SIMD composite-shape
//! traversal (`CompositeShapeRef::cast_local_ray`) and look normals up in our own table, which
//! measured 1.6–1.7× faster than `cast_local_ray_and_get_normal` (shared/reference/simulators.md).

use glam::Vec3;
use parry3d::query::Ray;
use parry3d::shape::{CompositeShapeRef, TriMesh};

use crate::scene::Scene;

/// A ray hit: distance along the (unit or not) direction and the triangle hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayHit {
    /// Time of impact in units of the ray direction's length.
    pub t: f32,
    /// Index of the triangle in the scene mesh.
    pub tri: u32,
}

/// The scene's triangles in a parry BVH, with a per-triangle unit normal table.
pub struct RayScene {
    mesh: TriMesh,
    normals: Vec<Vec3>,
}

impl RayScene {
    /// Builds the BVH. Triangle ids are the scene's (no triangle is dropped or reordered).
    ///
    /// # Panics
    /// Never for a scene that passed [`Scene::validate`] (which requires triangles).
    pub fn new(scene: &Scene) -> Self {
        let m = &scene.mesh;
        let normals = (0..m.triangles.len())
            .map(|t| {
                let [a, b, c] = m.corners(t);
                (b - a).cross(c - a).normalize_or_zero()
            })
            .collect();
        let mesh = TriMesh::new(m.positions.clone(), m.triangles.clone())
            .expect("validated scenes have triangles");
        Self { mesh, normals }
    }

    /// The first triangle hit within `max_t`, seen from either side.
    #[inline]
    pub fn cast(&self, origin: Vec3, dir: Vec3, max_t: f32) -> Option<RayHit> {
        let ray = Ray::new(origin, dir);
        CompositeShapeRef(&self.mesh)
            .cast_local_ray(&ray, max_t, false)
            .map(|(tri, t)| RayHit { t, tri })
    }

    /// Unit normal of triangle `tri` from its counter-clockwise winding.
    #[inline]
    pub fn normal(&self, tri: u32) -> Vec3 {
        self.normals[tri as usize]
    }

    /// Heap bytes held (BVH and tables), for the scene cache's budget.
    pub fn byte_size(&self) -> usize {
        self.mesh.heap_memory_size() + self.normals.len() * 12
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::two_rooms;

    #[test]
    fn casts_hit_walls_and_floor() {
        let s = two_rooms();
        let rs = RayScene::new(&s);
        let down = rs
            .cast(Vec3::new(1.0, 1.0, 1.0), Vec3::NEG_Y, 10.0)
            .unwrap();
        assert!((down.t - 1.0).abs() < 1e-5);
        assert!(rs.normal(down.tri).y > 0.99);
        // Towards -X from x = 1: the outer wall's inner face at x = 0.05.
        let west = rs
            .cast(Vec3::new(1.0, 1.0, 1.0), Vec3::NEG_X, 10.0)
            .unwrap();
        assert!((west.t - 0.95).abs() < 1e-5);
        // Through the doorway the ray reaches the far wall of room 2 (x = 7.95).
        let east = rs.cast(Vec3::new(1.0, 1.0, 2.0), Vec3::X, 20.0).unwrap();
        assert!((east.t - 6.95).abs() < 1e-4, "{}", east.t);
    }
}
