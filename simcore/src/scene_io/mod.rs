//! Scene files: one entry point that loads `.glb`, `.gltf` and `.obj` meshes into a [`Scene`]
//! and saves scenes as glTF, with atomic writes (temporary file in the same directory, then a
//! rename), so a crashed or concurrent writer never leaves a half-written scene behind.
//!
//! The formats (see each file's docs):
//!
//! * `gltf_export.rs`: [`Scene`] → glTF document (one node per segment, annotations in
//!   `extras`), as GLB or `.gltf` bytes; [`export_glb`] / [`export_gltf`] here write them.
//! * `gltf_import.rs`: any glTF 2.0 file → [`Scene`] ([`import_gltf`]).
//! * `obj.rs`: Wavefront OBJ → [`Scene`] ([`import_obj`]).
//! * `landmarks.rs`: objects from node and material names of foreign meshes (applied by
//!   [`load_scene_in_frame`], after the frame rotation).
//! * `common.rs`: what those share (the `extras` schema, GLB chunk tags, base64, the default
//!   material, file-name helpers). The format files depend on it and on nothing here, so the
//!   modules form no import circle; only this file writes files.

mod common;
mod gltf_export;
mod gltf_import;
mod landmarks;
mod obj;
#[cfg(test)]
mod tests;

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};
use crate::frame::{FrameDecision, UpAxisChoice, decide_up_axis, to_y_up};
use crate::scene::Scene;

use common::extension;
pub use common::{DEFAULT_GREY, DEFAULT_MATERIAL_NAME, FORMAT_VERSION, default_material};
pub use gltf_export::{to_glb_bytes, to_gltf_bytes, to_plain_glb_bytes};
pub use gltf_import::import_gltf;
pub use obj::import_obj;

/// The extensions [`load_scene`] understands, as written in error messages.
pub const SUPPORTED_LOAD: &str = ".glb, .gltf, .obj";

/// Loads a scene, choosing the reader by file extension (case-insensitive): `.glb` and `.gltf`
/// through [`import_gltf`], `.obj` through [`import_obj`].
///
/// The scene id is the file stem unless the file is one simcore wrote, which carries its id.
/// Any other extension gives [`Error::BadScene`] naming the file and the supported extensions.
pub fn load_scene(path: &Path) -> Result<Scene> {
    match extension(path).as_deref() {
        Some("glb") | Some("gltf") => import_gltf(path),
        Some("obj") => import_obj(path),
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

/// Loads a scene like [`load_scene`] and brings it into habitat's Y-up frame, choosing the up
/// axis by `choice` (see `frame.rs` for the rules of [`UpAxisChoice::Auto`]). Returns the
/// decision with the scene so callers can report it.
pub fn load_scene_in_frame(path: &Path, choice: UpAxisChoice) -> Result<(Scene, FrameDecision)> {
    let (mut scene, marked) = match extension(path).as_deref() {
        Some("glb") | Some("gltf") => gltf_import::import_gltf_marked(path)?,
        _ => (load_scene(path)?, false),
    };
    let decision = decide_up_axis(path, choice, marked)?;
    to_y_up(&mut scene, decision.up);
    let named = landmarks::annotate_from_names(&mut scene);
    if named > 0 {
        tracing::debug!(scene = %scene.id, objects = named, "landmarks from node and material names");
    }
    Ok((scene, decision))
}

/// Saves a scene as binary glTF (`.glb`) or glTF with an embedded buffer (`.gltf`), atomically.
///
/// The scene must pass [`Scene::validate`]; otherwise, or for any other extension, this returns
/// [`Error::BadScene`] and writes nothing.
pub fn save_scene(scene: &Scene, path: &Path) -> Result<()> {
    match extension(path).as_deref() {
        Some("glb") => export_glb(scene, path),
        Some("gltf") => export_gltf(scene, path),
        _ => Err(Error::bad_scene(
            path,
            "can only save scenes as .glb or .gltf",
        )),
    }
}

/// Refuses scenes that fail [`Scene::validate`], before anything is written.
fn check_exportable(scene: &Scene, path: &Path) -> Result<()> {
    scene.validate().map_err(|problems| {
        Error::bad_scene(
            path,
            format!(
                "refusing to export an invalid scene: {}",
                problems.join("; ")
            ),
        )
    })
}

/// Writes the scene to `path` as binary glTF, atomically. The scene must pass
/// [`Scene::validate`] (else [`Error::BadScene`], nothing written).
pub fn export_glb(scene: &Scene, path: &Path) -> Result<()> {
    check_exportable(scene, path)?;
    write_atomic(path, &to_glb_bytes(scene))
}

/// Writes the scene to `path` as a self-contained `.gltf` (buffer as a base64 data URI),
/// atomically. The scene must pass [`Scene::validate`] (else [`Error::BadScene`]).
pub fn export_gltf(scene: &Scene, path: &Path) -> Result<()> {
    check_exportable(scene, path)?;
    write_atomic(path, &to_gltf_bytes(scene))
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, flushed to disk,
/// then renamed over `path`. On failure the temporary file is removed.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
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
