//! Where scenes come from: a scene id names either a procedural apartment
//! (`procgen/<split>/<index>`, generated on demand from its seed) or a mesh file (`.glb`,
//! `.gltf`, `.obj`) resolved against a scenes directory like VLN-CE's `SCENES_DIR`.
//!
//! Mesh files are brought into habitat's Y-up frame on load (`frame.rs`: the up axis per file,
//! by [`SceneSource::up_axis`]), so everything built from a scene lives in the frame of the
//! episode files.
//!
//! [`SceneSource::world`] is the one recipe "scene id → [`World`]" (load, then build the navmesh
//! and renderer); [`SceneSource::loader`] wraps it for the scene cache.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::cache::Loader;
use crate::error::{Error, Result};
use crate::frame::UpAxisChoice;
use crate::navmesh::NavMeshSettings;
use crate::procgen::{ProcgenConfig, Split, generate_split_scene};
use crate::scene::Scene;
use crate::scene_io::load_scene_in_frame;
use crate::world::World;

/// How to turn scene ids into scenes.
#[derive(Clone, Debug, Default)]
pub struct SceneSource {
    /// Directory file scene ids are relative to (`None`: the working directory).
    pub scenes_dir: Option<PathBuf>,
    /// Generator settings for `procgen/...` ids.
    pub procgen: ProcgenConfig,
    /// How each mesh file's up axis is chosen (default: per file, `frame.rs`).
    pub up_axis: UpAxisChoice,
}

impl SceneSource {
    /// The file a (non-procedural) scene id names.
    pub fn resolve(&self, id: &str) -> PathBuf {
        match &self.scenes_dir {
            Some(dir) => crate::dataset::resolve_scene_path(dir, id),
            None => PathBuf::from(id),
        }
    }

    /// Loads the scene `id`.
    pub fn load(&self, id: &str) -> Result<Scene> {
        if let Some((split, index)) = parse_procgen_id(id)? {
            return Ok(generate_split_scene(split, index, &self.procgen));
        }
        let path = self.resolve(id);
        let (scene, decision) = load_scene_in_frame(&path, self.up_axis)?;
        tracing::debug!(scene = id, up = ?decision.up, rule = %decision.rule, "scene frame");
        Ok(scene)
    }

    /// Loads the scene `id` and builds its [`World`] with `navmesh` settings.
    pub fn world(&self, id: &str, navmesh: &NavMeshSettings) -> Result<World> {
        World::build(self.load(id)?, navmesh)
    }

    /// A scene cache [`Loader`] that builds worlds with [`world`](Self::world).
    pub fn loader(self, navmesh: NavMeshSettings) -> Loader {
        Arc::new(move |id: &str| self.world(id, &navmesh))
    }
}

/// `Some((split, index))` for `procgen/<split>/<index>`, `None` for anything else (a file).
pub fn parse_procgen_id(id: &str) -> Result<Option<(Split, u32)>> {
    let Some(rest) = id.strip_prefix("procgen/") else {
        return Ok(None);
    };
    let bad = |why: String| Error::bad_scene(Path::new(id), why);
    let (split, index) = rest
        .split_once('/')
        .ok_or_else(|| bad("a procedural scene id is procgen/<split>/<index>".into()))?;
    let split: Split = split.parse().map_err(|e| bad(format!("{e}")))?;
    let index = index
        .parse::<u32>()
        .map_err(|_| bad(format!("scene index {index:?} is not a number")))?;
    Ok(Some((split, index)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn procgen_ids_parse_and_bad_ones_are_named() {
        assert_eq!(
            parse_procgen_id("procgen/train/17").unwrap(),
            Some((Split::Train, 17))
        );
        assert_eq!(parse_procgen_id("mp3d/x/x.glb").unwrap(), None);
        let e = parse_procgen_id("procgen/nope/1").unwrap_err().to_string();
        assert!(e.contains("procgen/nope/1") && e.contains("nope"), "{e}");
        let e = parse_procgen_id("procgen/train/x").unwrap_err().to_string();
        assert!(e.contains("\"x\""), "{e}");
        let s = SceneSource::default()
            .load(&crate::procgen::scene_id(Split::ValUnseen, 3))
            .unwrap();
        assert_eq!(s.id, crate::procgen::scene_id(Split::ValUnseen, 3));
    }

    #[test]
    fn world_and_loader_build_the_same_scene() {
        let id = crate::procgen::scene_id(Split::Train, 2);
        let source = SceneSource::default();
        let nav = NavMeshSettings::default();
        let a = source.world(&id, &nav).unwrap();
        let b = source.loader(nav)(&id).unwrap();
        assert_eq!(a.scene, b.scene);
        assert_eq!(a.navmesh().area(), b.navmesh().area());
        let e = SceneSource::default()
            .world("nowhere/missing.glb", &NavMeshSettings::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("missing.glb"), "{e}");
    }
}
