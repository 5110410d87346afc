//! A loaded scene with everything built from it: ray BVH, navmesh + path finder, renderer.
//! This is the unit the scene cache holds and an episode runs in.

use std::time::{Duration, Instant};

use crate::error::Result;
use crate::geodesic::PathFinder;
use crate::navmesh::{NavMesh, NavMeshSettings};
use crate::raycast::RayScene;
use crate::render::Renderer;
use crate::scene::Scene;

/// How many per-goal distance fields each world keeps.
pub const CACHED_FIELDS: usize = 32;

/// A scene ready for simulation.
pub struct World {
    /// The scene data.
    pub scene: Scene,
    /// Ray queries.
    pub rays: RayScene,
    /// Navigable space and geodesics.
    pub paths: PathFinder,
    /// Forward-view renderer.
    pub renderer: Renderer,
    /// Time taken to build the navmesh.
    pub navmesh_time: Duration,
    /// Time taken to build everything.
    pub build_time: Duration,
}

impl World {
    /// Builds the acceleration structures and the navmesh of `scene`.
    pub fn build(scene: Scene, nav: &NavMeshSettings) -> Result<Self> {
        let t0 = Instant::now();
        scene.validate().map_err(|p| crate::Error::Unnavigable {
            scene: scene.id.clone(),
            problem: format!("invalid scene: {}", p.join("; ")),
        })?;
        let rays = RayScene::new(&scene);
        let t_nav = Instant::now();
        let navmesh = NavMesh::build(&scene, nav)?;
        let navmesh_time = t_nav.elapsed();
        let renderer = Renderer::new(&scene);
        Ok(Self {
            scene,
            rays,
            paths: PathFinder::new(navmesh, CACHED_FIELDS),
            renderer,
            navmesh_time,
            build_time: t0.elapsed(),
        })
    }

    /// The navmesh.
    pub fn navmesh(&self) -> &NavMesh {
        self.paths.navmesh()
    }

    /// Approximate heap bytes of the scene and everything built from it.
    pub fn byte_size(&self) -> usize {
        self.scene.byte_size()
            + self.rays.byte_size()
            + self.navmesh().byte_size()
            + self.renderer.byte_size()
    }
}
