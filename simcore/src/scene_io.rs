//! Scene files: one entry point that loads `.glb`, `.gltf` and `.obj` meshes into a [`Scene`]
//! and saves scenes as glTF, with atomic writes (temporary file in the same directory, then a
//! rename), so a crashed or concurrent writer never leaves a half-written scene behind.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};
use crate::scene::Scene;
use crate::{gltf_io, obj_io};

/// The extensions [`load_scene`] understands, as written in error messages.
pub const SUPPORTED_LOAD: &str = ".glb, .gltf, .obj";

/// The lower-cased extension of `path`, if it has one.
pub(crate) fn extension(path: &Path) -> Option<String> {
    path.extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
}

/// The file stem of `path` as a scene id (`"scene"` when it has none).
pub(crate) fn stem_id(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "scene".to_string())
}

/// Loads a scene, choosing the reader by file extension (case-insensitive): `.glb` and `.gltf`
/// through [`gltf_io::import_gltf`], `.obj` through [`obj_io::import_obj`].
///
/// The scene id is the file stem unless the file is one simcore wrote, which carries its id.
/// Any other extension gives [`Error::BadScene`] naming the file and the supported extensions.
pub fn load_scene(path: &Path) -> Result<Scene> {
    match extension(path).as_deref() {
        Some("glb") | Some("gltf") => gltf_io::import_gltf(path),
        Some("obj") => obj_io::import_obj(path),
        Some(other) => Err(Error::bad_scene(
            path,
            format!("unsupported scene format '.{other}' (supported: {SUPPORTED_LOAD})"),
        )),
        None => Err(Error::bad_scene(
            path,
            format!("no file extension to tell the scene format (supported: {SUPPORTED_LOAD})"),
        )),
    }
}

/// Saves a scene as binary glTF (`.glb`) or glTF with an embedded buffer (`.gltf`), atomically.
///
/// The scene must pass [`Scene::validate`]; otherwise, or for any other extension, this returns
/// [`Error::BadScene`] and writes nothing.
pub fn save_scene(scene: &Scene, path: &Path) -> Result<()> {
    match extension(path).as_deref() {
        Some("glb") => gltf_io::export_glb(scene, path),
        Some("gltf") => gltf_io::export_gltf(scene, path),
        _ => Err(Error::bad_scene(
            path,
            "can only save scenes as .glb or .gltf",
        )),
    }
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, flushed to disk,
/// then renamed over `path`. On failure the temporary file is removed.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| Error::bad_scene(path, "not a file path"))?
        .to_string_lossy();
    let tmp = dir.join(format!(
        ".{name}.tmp{}.{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let mut f = fs::File::create_new(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gltf_io::tests::sample_scene;

    #[test]
    fn save_then_load_round_trips_both_formats() {
        let dir = tempfile::tempdir().unwrap();
        let scene = sample_scene();
        for name in ["a.glb", "b.gltf", "C.GLB"] {
            let path = dir.path().join(name);
            save_scene(&scene, &path).unwrap();
            let loaded = load_scene(&path).unwrap();
            assert_eq!(loaded, scene, "{name}");
        }
        // Overwriting works and leaves no temporary files behind.
        save_scene(&scene, &dir.path().join("a.glb")).unwrap();
        let mut names: Vec<String> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, ["C.GLB", "a.glb", "b.gltf"]);
    }

    #[test]
    fn id_falls_back_to_file_stem() {
        let dir = tempfile::tempdir().unwrap();
        let bytes = crate::gltf_io::tests::foreign_nested_gltf(false);
        let path = dir.path().join("apartment_7.gltf");
        fs::write(&path, bytes).unwrap();
        assert_eq!(load_scene(&path).unwrap().id, "apartment_7");
    }

    #[test]
    fn unsupported_extensions_are_rejected_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scene.ply");
        fs::write(&path, b"ply\n").unwrap();
        let msg = load_scene(&path).unwrap_err().to_string();
        assert!(msg.contains(&*path.to_string_lossy()), "{msg}");
        assert!(
            msg.contains(".ply") && msg.contains(".glb, .gltf, .obj"),
            "{msg}"
        );

        let msg = load_scene(&dir.path().join("noext"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("noext") && msg.contains("extension"), "{msg}");

        let out = dir.path().join("out.obj");
        let msg = save_scene(&sample_scene(), &out).unwrap_err().to_string();
        assert!(msg.contains("out.obj") && msg.contains(".glb"), "{msg}");
        assert!(!out.exists());
    }

    #[test]
    fn invalid_scene_is_not_saved() {
        let dir = tempfile::tempdir().unwrap();
        let mut scene = sample_scene();
        scene.mesh.tri_material[0] = 99;
        let path = dir.path().join("bad.glb");
        let msg = save_scene(&scene, &path).unwrap_err().to_string();
        assert!(
            msg.contains("bad.glb") && msg.contains("missing material"),
            "{msg}"
        );
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn failed_write_names_the_path_and_cleans_up() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("missing_dir").join("x.glb");
        let msg = save_scene(&sample_scene(), &path).unwrap_err().to_string();
        assert!(msg.contains("missing_dir"), "{msg}");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
