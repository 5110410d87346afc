//! simcore: the continuous indoor simulator that stands in for habitat-sim + Matterport3D.
//!
//! Scenes (procedural apartments or imported meshes) → navigable space and geodesic distances →
//! agent motion with VLN-CE semantics (sliding along obstacles) → forward RGB/depth and top-down
//! maps. Everything is deterministic from seeds and independent of thread count.
//!
//! simcore knows nothing of shared memory, the actor or the learner.

pub mod catalog;
pub mod error;
pub mod pose;
pub mod procgen;
pub mod scene;
pub mod texture;

pub use error::{Error, Result};
pub use pose::Pose;
pub use scene::{Material, Mesh, Object, Room, Scene, Segment, SegmentLabel, Texture};
