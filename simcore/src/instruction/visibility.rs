//! Stage 1, visibility: which objects the agent's forward view shows and how many pixels each
//! covers, from the renderer's per-pixel triangle ids and the scene's object segments.

use std::collections::BTreeMap;

use crate::pose::Pose;
use crate::render::CameraConfig;
use crate::scene::{Scene, SegmentLabel};
use crate::world::World;

const NO_OBJECT: u32 = u32::MAX;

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
