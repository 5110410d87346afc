//! What the scene formats share: file-name helpers, the default material, and the glTF
//! container tags, `extras` schema and base64 engine that export and import must agree on.

use std::path::Path;

use gltf::json as gj;
use serde::{Deserialize, Serialize};

use crate::scene::{Material, Object, Room, SegmentLabel};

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

/// The format version written under the `"simcore"` key of the scene / asset `extras`.
pub const FORMAT_VERSION: u32 = 1;

/// Name of the material given to primitives that have none.
pub const DEFAULT_MATERIAL_NAME: &str = "default";

/// Base colour of the default material (a mid grey).
pub const DEFAULT_GREY: [f32; 3] = [0.6, 0.6, 0.6];

/// The default material: grey, double-sided (used for primitives without a material).
pub fn default_material() -> Material {
    Material {
        name: DEFAULT_MATERIAL_NAME.to_string(),
        base_color: DEFAULT_GREY,
        texture: None,
        double_sided: true,
    }
}

// ---------------------------------------------------------------------------------------------
// glTF container and extras

pub(super) const GLB_MAGIC: &[u8; 4] = b"glTF";
pub(super) const CHUNK_JSON: u32 = 0x4E4F_534A;
pub(super) const CHUNK_BIN: u32 = 0x004E_4942;

/// What we store in a node's `extras`.
#[derive(Serialize, Deserialize)]
pub(super) struct NodeExtras {
    pub(super) simcore: NodeInfo,
}

#[derive(Serialize, Deserialize)]
pub(super) struct NodeInfo {
    pub(super) label: SegmentLabel,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) room: Option<Room>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) object: Option<Object>,
}

/// What we store in the glTF scene's `extras`.
#[derive(Serialize, Deserialize)]
pub(super) struct SceneExtras {
    pub(super) simcore: u32,
    pub(super) scene_id: String,
    #[serde(default)]
    pub(super) rooms: Option<Vec<Room>>,
    #[serde(default)]
    pub(super) objects: Option<Vec<Object>>,
}

/// The asset-level format marker.
#[derive(Serialize, Deserialize)]
pub(super) struct AssetExtras {
    pub(super) simcore: u32,
}

pub(super) fn raw<T: Serialize>(value: &T) -> gj::Extras {
    // Serialising these plain structs cannot fail (no maps with non-string keys); a failure
    // would only drop the annotation, never corrupt the file.
    serde_json::value::to_raw_value(value).ok()
}

pub(super) fn parse_extras<T: for<'de> Deserialize<'de>>(extras: &gj::Extras) -> Option<T> {
    serde_json::from_str(extras.as_ref()?.get()).ok()
}

/// Standard alphabet, padding optional on decode (writers differ).
const BASE64: base64::engine::GeneralPurpose = base64::engine::GeneralPurpose::new(
    &base64::alphabet::STANDARD,
    base64::engine::GeneralPurposeConfig::new()
        .with_decode_padding_mode(base64::engine::DecodePaddingMode::Indifferent),
);

pub(super) fn base64_encode(data: &[u8]) -> String {
    use base64::Engine;
    BASE64.encode(data)
}

pub(super) fn base64_decode(text: &str) -> std::result::Result<Vec<u8>, String> {
    use base64::Engine;
    let compact: String = text.chars().filter(|c| !c.is_ascii_whitespace()).collect();
    BASE64
        .decode(compact.as_bytes())
        .map_err(|e| format!("bad base64 data: {e}"))
}

/// The largest file a scene may pull in beside itself (a buffer, an image, a material
/// library): 4 GiB, far above any real scan's, far below what a device file would stream.
pub(super) const MAX_SIDE_FILE_BYTES: u64 = 4 << 30;

/// `path` (relative to `dir`, or absolute) if it names a regular file inside `dir` of at most
/// [`MAX_SIDE_FILE_BYTES`], else why not. A scene file names its buffers, images and material
/// libraries; following `../` or an absolute path out of the scene's folder would let a
/// downloaded scene read any file the user can (`/etc/passwd`), or never stop (`/dev/zero`).
pub(super) fn confined(dir: &Path, path: &Path) -> std::result::Result<std::path::PathBuf, String> {
    // The parent of a bare file name is the empty path: the current directory.
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let joined = dir.join(path);
    let root = dir
        .canonicalize()
        .map_err(|e| format!("cannot resolve the scene's folder {}: {e}", dir.display()))?;
    let real = joined
        .canonicalize()
        .map_err(|e| format!("cannot read {}: {e}", joined.display()))?;
    if !real.starts_with(&root) {
        return Err(format!(
            "{} is outside the scene's folder {} (refused)",
            path.display(),
            root.display()
        ));
    }
    let meta =
        std::fs::metadata(&real).map_err(|e| format!("cannot read {}: {e}", real.display()))?;
    if !meta.is_file() {
        return Err(format!(
            "{} is not a regular file (refused)",
            path.display()
        ));
    }
    if meta.len() > MAX_SIDE_FILE_BYTES {
        return Err(format!(
            "{} is {} bytes, more than the {MAX_SIDE_FILE_BYTES} a scene's file may have",
            path.display(),
            meta.len()
        ));
    }
    Ok(real)
}
