//! simcore: the continuous indoor simulator that stands in for habitat-sim + Matterport3D.
//!
//! Scenes (procedural apartments or imported meshes) → navigable space and geodesic distances →
//! agent motion with VLN-CE semantics (sliding along obstacles) → forward RGB/depth and top-down
//! maps. Everything is deterministic from seeds and independent of thread count.
//!
//! simcore knows nothing of shared memory, the actor or the learner. Its command line (`simcore
//! gen-scenes`, `render`, ..., `bench`) is the `simcore-cli` package.

pub mod benchmark;
pub mod cache;
pub mod catalog;
pub mod datagen;
pub mod dataset;
pub mod episode;
pub mod error;
pub mod evaluate;
pub mod expert;
pub mod fixtures;
pub mod frame;
pub mod geodesic;
pub mod geodesic_exact;
pub mod instruction;
pub mod metrics;
pub mod motion;
pub mod navmesh;
pub mod pose;
pub mod procgen;
pub mod raycast;
pub mod render;
pub mod scene;
pub mod scene_io;
pub mod source;
pub mod texture;
pub mod topdown;
pub mod world;

pub use error::{Error, Result};
pub use pose::Pose;
pub use scene::{Material, Mesh, Object, Room, Scene, Segment, SegmentLabel, Texture};
pub use scene_io::{load_scene, load_scene_in_frame, save_scene};
pub use world::World;
