//! glTF 2.0 import and export of [`Scene`]s.
//!
//! Export writes one node per [`Segment`] (named after it, its label and annotation in the node
//! `extras`), one primitive per run of same-material triangles, u32 indices, `POSITION` and
//! `TEXCOORD_0`, and materials with embedded PNG textures. The glTF scene's `extras` carry the
//! scene id and the complete room / object lists under a format marker (`"simcore": 1`), so
//! importing a file written here reproduces the scene exactly (given vertices in first-use order
//! per primitive, which [`Mesh::push_triangle`](crate::scene::Mesh::push_triangle) produces).
//!
//! Import reads any glTF 2.0 file (`.glb` or `.gltf` with embedded, data-URI or sibling-file
//! buffers and images): it walks the node hierarchy composing transforms, bakes triangles into
//! world space (flipping the winding under mirroring transforms), converts materials and
//! base-colour textures to RGB8, and makes one segment per node with geometry. Foreign files
//! (Matterport / HM3D / Replica exports, metres, Y up) become unannotated scenes. Every accessor
//! read is bounds-checked here rather than in the `gltf` crate, so bad input gives
//! [`Error::BadScene`] instead of a panic.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Cursor;
use std::path::Path;

use glam::{Mat4, Vec3};
use gltf::json as gj;
use gltf::json::validation::{Checked, USize64};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::scene::{Material, Mesh, Object, Room, Scene, Segment, SegmentLabel, Texture};
use crate::scene_io::{stem_id, write_atomic};

/// The format version written under the `"simcore"` key of the scene / asset `extras`.
pub const FORMAT_VERSION: u32 = 1;

/// Name of the material given to primitives that have none.
pub const DEFAULT_MATERIAL_NAME: &str = "default";

/// Base colour of the default material (a mid grey).
pub const DEFAULT_GREY: [f32; 3] = [0.6, 0.6, 0.6];

const GLB_MAGIC: &[u8; 4] = b"glTF";

/// Required extensions the importer accepts: quantised attributes are decoded by our accessor
/// reader; unlit shading and texture transforms only change appearance (the latter is ignored).
const TOLERATED_REQUIRED: &[&str] = &[
    "KHR_mesh_quantization",
    "KHR_materials_unlit",
    "KHR_texture_transform",
];
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;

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
// extras

/// What we store in a node's `extras`.
#[derive(Serialize, Deserialize)]
struct NodeExtras {
    simcore: NodeInfo,
}

#[derive(Serialize, Deserialize)]
struct NodeInfo {
    label: SegmentLabel,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    room: Option<Room>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    object: Option<Object>,
}

/// What we store in the glTF scene's `extras`.
#[derive(Serialize, Deserialize)]
struct SceneExtras {
    simcore: u32,
    scene_id: String,
    #[serde(default)]
    rooms: Option<Vec<Room>>,
    #[serde(default)]
    objects: Option<Vec<Object>>,
}

/// The asset-level format marker.
#[derive(Serialize, Deserialize)]
struct AssetExtras {
    simcore: u32,
}

fn raw<T: Serialize>(value: &T) -> gj::Extras {
    // Serialising these plain structs cannot fail (no maps with non-string keys); a failure
    // would only drop the annotation, never corrupt the file.
    serde_json::value::to_raw_value(value).ok()
}

fn parse_extras<T: for<'de> Deserialize<'de>>(extras: &gj::Extras) -> Option<T> {
    serde_json::from_str(extras.as_ref()?.get()).ok()
}

// ---------------------------------------------------------------------------------------------
// export

/// Accumulates the binary buffer: positions, uvs and indices in three buffer views, then images.
#[derive(Default)]
struct BinBuilder {
    positions: Vec<u8>,
    uvs: Vec<u8>,
    indices: Vec<u8>,
}

fn pad4(v: &mut Vec<u8>, byte: u8) {
    while !v.len().is_multiple_of(4) {
        v.push(byte);
    }
}

fn encode_png(tex: &Texture) -> Vec<u8> {
    let (w, h) = (tex.width.max(1), tex.height.max(1));
    let mut raw: Vec<u8> = tex.pixels.iter().flatten().copied().collect();
    // A texture of the wrong size (an invalid scene) still encodes, padded or cut.
    raw.resize(w as usize * h as usize * 3, 128);
    let mut out = Vec::new();
    let img = image::RgbImage::from_raw(w, h, raw).unwrap_or_else(|| image::RgbImage::new(1, 1));
    if img
        .write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
        .is_err()
    {
        out.clear();
    }
    out
}

fn accessor(
    view: u32,
    offset: usize,
    count: usize,
    ty: gj::accessor::Type,
    component: gj::accessor::ComponentType,
    min_max: Option<(gj::Value, gj::Value)>,
) -> gj::Accessor {
    let (min, max) = match min_max {
        Some((a, b)) => (Some(a), Some(b)),
        None => (None, None),
    };
    gj::Accessor {
        buffer_view: Some(gj::Index::new(view)),
        byte_offset: Some(USize64::from(offset)),
        count: USize64::from(count),
        component_type: Checked::Valid(gj::accessor::GenericComponentType(component)),
        extensions: None,
        extras: None,
        type_: Checked::Valid(ty),
        min,
        max,
        name: None,
        normalized: false,
        sparse: None,
    }
}

/// Builds the glTF document and its binary buffer (the buffer's `uri` is left unset).
fn build_document(scene: &Scene) -> (gj::Root, Vec<u8>) {
    use gj::accessor::{ComponentType, Type};

    let mut root = gj::Root {
        asset: gj::Asset {
            copyright: None,
            extensions: None,
            extras: raw(&AssetExtras {
                simcore: FORMAT_VERSION,
            }),
            generator: Some(format!("simcore {}", env!("CARGO_PKG_VERSION"))),
            min_version: None,
            version: "2.0".to_string(),
        },
        ..Default::default()
    };
    let m = &scene.mesh;
    let mut bin = BinBuilder::default();

    // Views are numbered 0 positions, 1 uvs, 2 indices; images follow. Empty views are dropped
    // at the end (they can only be empty when there are no triangles, hence no accessors).
    const POS_VIEW: u32 = 0;
    const UV_VIEW: u32 = 1;
    const IDX_VIEW: u32 = 2;

    let whole;
    let segments: &[Segment] = if scene.segments.is_empty() {
        whole = [Segment {
            name: scene.segment_name(&SegmentLabel::Structure),
            label: SegmentLabel::Structure,
            tris: 0..m.triangles.len() as u32,
        }];
        &whole
    } else {
        &scene.segments
    };

    let mut slot = vec![u32::MAX; m.positions.len()];
    let mut scene_nodes = Vec::new();
    for seg in segments {
        let end = (seg.tris.end as usize).min(m.triangles.len());
        let mut t = (seg.tris.start as usize).min(end);
        let mut primitives = Vec::new();
        while t < end {
            let mat = m.tri_material.get(t).copied().unwrap_or(0);
            let mut e = t + 1;
            while e < end && m.tri_material.get(e).copied().unwrap_or(0) == mat {
                e += 1;
            }
            // Remap the run's vertices in first-use order.
            let mut used: Vec<u32> = Vec::new();
            let idx_start = bin.indices.len();
            for tri in &m.triangles[t..e] {
                for &v in tri {
                    let local = match slot.get_mut(v as usize) {
                        Some(s) => {
                            if *s == u32::MAX {
                                *s = used.len() as u32;
                                used.push(v);
                            }
                            *s
                        }
                        // Out-of-range vertex (invalid scene): map it to a zero vertex.
                        None => {
                            used.push(v);
                            used.len() as u32 - 1
                        }
                    };
                    bin.indices.extend_from_slice(&local.to_le_bytes());
                }
            }
            let pos_start = bin.positions.len();
            let uv_start = bin.uvs.len();
            let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
            for &v in &used {
                let p = m.positions.get(v as usize).copied().unwrap_or(Vec3::ZERO);
                let uv = m.uvs.get(v as usize).copied().unwrap_or([0.0; 2]);
                lo = lo.min(p);
                hi = hi.max(p);
                for c in p.to_array() {
                    bin.positions.extend_from_slice(&c.to_le_bytes());
                }
                for c in uv {
                    bin.uvs.extend_from_slice(&c.to_le_bytes());
                }
                if let Some(s) = slot.get_mut(v as usize) {
                    *s = u32::MAX;
                }
            }
            let to_json = |v: Vec3| {
                gj::Value::Array(
                    v.to_array()
                        .iter()
                        .map(|&c| {
                            serde_json::Number::from_f64(c as f64)
                                .map_or(gj::Value::Null, gj::Value::Number)
                        })
                        .collect(),
                )
            };
            let pos_acc = root.push(accessor(
                POS_VIEW,
                pos_start,
                used.len(),
                Type::Vec3,
                ComponentType::F32,
                Some((to_json(lo), to_json(hi))),
            ));
            let uv_acc = root.push(accessor(
                UV_VIEW,
                uv_start,
                used.len(),
                Type::Vec2,
                ComponentType::F32,
                None,
            ));
            let idx_acc = root.push(accessor(
                IDX_VIEW,
                idx_start,
                (e - t) * 3,
                Type::Scalar,
                ComponentType::U32,
                None,
            ));
            let mut attributes = BTreeMap::new();
            attributes.insert(Checked::Valid(gj::mesh::Semantic::Positions), pos_acc);
            attributes.insert(Checked::Valid(gj::mesh::Semantic::TexCoords(0)), uv_acc);
            primitives.push(gj::mesh::Primitive {
                attributes,
                extensions: None,
                extras: None,
                indices: Some(idx_acc),
                material: Some(gj::Index::new(mat)),
                mode: Checked::Valid(gj::mesh::Mode::Triangles),
                targets: None,
            });
            t = e;
        }
        let mesh = if primitives.is_empty() {
            None
        } else {
            Some(root.push(gj::Mesh {
                extensions: None,
                extras: None,
                name: Some(seg.name.clone()),
                primitives,
                weights: None,
            }))
        };
        let info = NodeInfo {
            label: seg.label.clone(),
            room: match seg.label {
                SegmentLabel::Room(i) => scene.rooms.get(i as usize).cloned(),
                _ => None,
            },
            object: match seg.label {
                SegmentLabel::Object(i) => scene.objects.get(i as usize).cloned(),
                _ => None,
            },
        };
        scene_nodes.push(root.push(gj::Node {
            mesh,
            name: Some(seg.name.clone()),
            extras: raw(&NodeExtras { simcore: info }),
            ..Default::default()
        }));
    }

    // Materials, textures, images.
    if !scene.textures.is_empty() {
        root.push(gj::texture::Sampler {
            mag_filter: Some(Checked::Valid(gj::texture::MagFilter::Nearest)),
            min_filter: Some(Checked::Valid(gj::texture::MinFilter::Nearest)),
            wrap_s: Checked::Valid(gj::texture::WrappingMode::Repeat),
            wrap_t: Checked::Valid(gj::texture::WrappingMode::Repeat),
            ..Default::default()
        });
    }
    for mat in &scene.materials {
        let [r, g, b] = mat.base_color;
        root.push(gj::Material {
            name: Some(mat.name.clone()),
            double_sided: mat.double_sided,
            pbr_metallic_roughness: gj::material::PbrMetallicRoughness {
                base_color_factor: gj::material::PbrBaseColorFactor([r, g, b, 1.0]),
                base_color_texture: mat.texture.map(|t| gj::texture::Info {
                    index: gj::Index::new(t),
                    tex_coord: 0,
                    extensions: None,
                    extras: None,
                }),
                metallic_factor: gj::material::StrengthFactor(0.0),
                roughness_factor: gj::material::StrengthFactor(1.0),
                ..Default::default()
            },
            ..Default::default()
        });
    }

    // Lay out the buffer: geometry views, then one view per PNG.
    let mut buffer = Vec::new();
    let mut views: Vec<gj::buffer::View> = Vec::new();
    let mut view_of = |buffer: &mut Vec<u8>,
                       data: &[u8],
                       stride: Option<usize>,
                       target: Option<gj::buffer::Target>| {
        pad4(buffer, 0);
        let offset = buffer.len();
        buffer.extend_from_slice(data);
        views.push(gj::buffer::View {
            buffer: gj::Index::new(0),
            byte_length: USize64::from(data.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: stride.map(gj::buffer::Stride),
            name: None,
            target: target.map(Checked::Valid),
            extensions: None,
            extras: None,
        });
        views.len() as u32 - 1
    };
    if !bin.indices.is_empty() {
        view_of(
            &mut buffer,
            &bin.positions,
            Some(12),
            Some(gj::buffer::Target::ArrayBuffer),
        );
        view_of(
            &mut buffer,
            &bin.uvs,
            Some(8),
            Some(gj::buffer::Target::ArrayBuffer),
        );
        view_of(
            &mut buffer,
            &bin.indices,
            None,
            Some(gj::buffer::Target::ElementArrayBuffer),
        );
    }
    for (i, tex) in scene.textures.iter().enumerate() {
        let png = encode_png(tex);
        let view = view_of(&mut buffer, &png, None, None);
        root.push(gj::Image {
            buffer_view: Some(gj::Index::new(view)),
            mime_type: Some(gj::image::MimeType("image/png".to_string())),
            name: Some(format!("texture{i}")),
            uri: None,
            extensions: None,
            extras: None,
        });
        root.push(gj::Texture {
            name: None,
            sampler: Some(gj::Index::new(0)),
            source: gj::Index::new(i as u32),
            extensions: None,
            extras: None,
        });
    }
    pad4(&mut buffer, 0);
    root.buffer_views = views;
    if !buffer.is_empty() {
        root.push(gj::Buffer {
            byte_length: USize64::from(buffer.len()),
            name: None,
            uri: None,
            extensions: None,
            extras: None,
        });
    }

    let gscene = root.push(gj::Scene {
        extensions: None,
        extras: raw(&SceneExtras {
            simcore: FORMAT_VERSION,
            scene_id: scene.id.clone(),
            rooms: Some(scene.rooms.clone()),
            objects: Some(scene.objects.clone()),
        }),
        name: Some(scene.id.clone()),
        nodes: scene_nodes,
    });
    root.scene = Some(gscene);
    (root, buffer)
}

fn to_json_bytes(root: &gj::Root) -> Vec<u8> {
    // The document holds only strings, numbers and raw JSON: serialisation cannot fail.
    gj::serialize::to_vec(root).unwrap_or_default()
}

/// The scene as a binary glTF (GLB) file.
///
/// Meant for scenes that pass [`Scene::validate`]; an invalid scene does not panic but may give
/// an invalid file. A scene without segments is written as one `structure` node.
pub fn to_glb_bytes(scene: &Scene) -> Vec<u8> {
    let (root, bin) = build_document(scene);
    glb_container(&root, &bin)
}

/// Packs a document and its binary buffer into a GLB container (chunks padded to 4 bytes).
fn glb_container(root: &gj::Root, bin: &[u8]) -> Vec<u8> {
    let mut json = to_json_bytes(root);
    pad4(&mut json, b' ');
    let bin_len = if bin.is_empty() { 0 } else { 8 + bin.len() };
    let total = 12 + 8 + json.len() + bin_len;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(GLB_MAGIC);
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    out.extend_from_slice(&json);
    if !bin.is_empty() {
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
        out.extend_from_slice(bin);
    }
    out
}

/// The scene as a self-contained `.gltf` JSON file, the buffer embedded as a base64 data URI.
///
/// Same caveats as [`to_glb_bytes`].
pub fn to_gltf_bytes(scene: &Scene) -> Vec<u8> {
    let (mut root, bin) = build_document(scene);
    if let Some(b) = root.buffers.first_mut() {
        b.uri = Some(format!(
            "data:application/octet-stream;base64,{}",
            base64_encode(&bin)
        ));
    }
    to_json_bytes(&root)
}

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

// ---------------------------------------------------------------------------------------------
// base64 and URIs

/// Standard alphabet, padding optional on decode (writers differ).
const BASE64: base64::engine::GeneralPurpose = base64::engine::GeneralPurpose::new(
    &base64::alphabet::STANDARD,
    base64::engine::GeneralPurposeConfig::new()
        .with_decode_padding_mode(base64::engine::DecodePaddingMode::Indifferent),
);

fn base64_encode(data: &[u8]) -> String {
    use base64::Engine;
    BASE64.encode(data)
}

fn base64_decode(text: &str) -> std::result::Result<Vec<u8>, String> {
    use base64::Engine;
    let compact: String = text.chars().filter(|c| !c.is_ascii_whitespace()).collect();
    BASE64
        .decode(compact.as_bytes())
        .map_err(|e| format!("bad base64 data: {e}"))
}

fn percent_decode(s: &str) -> String {
    percent_encoding::percent_decode_str(s)
        .decode_utf8_lossy()
        .into_owned()
}

fn read_uri(uri: &str, base: &Path) -> std::result::Result<Vec<u8>, String> {
    if let Some(rest) = uri.strip_prefix("data:") {
        let (_, data) = rest
            .split_once(";base64,")
            .ok_or_else(|| "data URI is not base64".to_string())?;
        return base64_decode(data);
    }
    let file = if let Some(p) = uri.strip_prefix("file://") {
        std::path::PathBuf::from(percent_decode(p))
    } else if let Some(p) = uri.strip_prefix("file:") {
        std::path::PathBuf::from(percent_decode(p))
    } else if uri.contains("://") {
        return Err(format!("unsupported URI scheme in '{uri}'"));
    } else {
        base.join(percent_decode(uri))
    };
    std::fs::read(&file).map_err(|e| format!("cannot read {}: {e}", file.display()))
}

// ---------------------------------------------------------------------------------------------
// import

/// Splits a GLB file into its JSON chunk and optional BIN chunk, checking every length.
fn split_glb(bytes: &[u8]) -> std::result::Result<(&[u8], Option<Vec<u8>>), String> {
    let u32_at = |o: usize| -> Option<u32> {
        bytes
            .get(o..o + 4)
            .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    };
    let (Some(version), Some(length)) = (u32_at(4), u32_at(8)) else {
        return Err(format!(
            "truncated GLB: {} bytes, no complete header",
            bytes.len()
        ));
    };
    if version != 2 {
        return Err(format!("unsupported GLB version {version} (only glTF 2.0)"));
    }
    if (length as usize) > bytes.len() {
        return Err(format!(
            "truncated GLB: header says {length} bytes, file has {}",
            bytes.len()
        ));
    }
    let bytes = &bytes[..length as usize];
    let mut json = None;
    let mut bin = None;
    let mut o = 12usize;
    while o < bytes.len() {
        let (Some(len), Some(ty)) = (u32_at(o), u32_at(o + 4)) else {
            return Err(format!(
                "truncated GLB: incomplete chunk header at byte {o}"
            ));
        };
        let start = o + 8;
        let end = start
            .checked_add(len as usize)
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| {
                format!("truncated GLB: chunk at byte {o} claims {len} bytes past the end")
            })?;
        match ty {
            CHUNK_JSON if json.is_none() => json = Some(&bytes[start..end]),
            CHUNK_BIN if bin.is_none() && json.is_some() => bin = Some(bytes[start..end].to_vec()),
            _ => {} // unknown chunks are skipped, as the spec asks
        }
        o = end.next_multiple_of(4);
    }
    let json = json.ok_or_else(|| "GLB has no JSON chunk".to_string())?;
    Ok((json, bin))
}

fn slice_of<'a>(
    buffers: &'a [Vec<u8>],
    view: &gltf::buffer::View,
) -> std::result::Result<&'a [u8], String> {
    let b = buffers
        .get(view.buffer().index())
        .ok_or_else(|| format!("bufferView {} names a missing buffer", view.index()))?;
    view.offset()
        .checked_add(view.length())
        .and_then(|end| b.get(view.offset()..end))
        .ok_or_else(|| {
            format!(
                "bufferView {} (bytes {}+{}) runs past the end of buffer {} ({} bytes)",
                view.index(),
                view.offset(),
                view.length(),
                view.buffer().index(),
                b.len()
            )
        })
}

fn component(ty: gltf::accessor::DataType, normalized: bool, s: &[u8]) -> f64 {
    use gltf::accessor::DataType as D;
    match ty {
        D::I8 => {
            let v = f64::from(s[0] as i8);
            if normalized { (v / 127.0).max(-1.0) } else { v }
        }
        D::U8 => {
            let v = f64::from(s[0]);
            if normalized { v / 255.0 } else { v }
        }
        D::I16 => {
            let v = f64::from(i16::from_le_bytes([s[0], s[1]]));
            if normalized {
                (v / 32767.0).max(-1.0)
            } else {
                v
            }
        }
        D::U16 => {
            let v = f64::from(u16::from_le_bytes([s[0], s[1]]));
            if normalized { v / 65535.0 } else { v }
        }
        D::U32 => f64::from(u32::from_le_bytes([s[0], s[1], s[2], s[3]])),
        D::F32 => f64::from(f32::from_le_bytes([s[0], s[1], s[2], s[3]])),
    }
}

/// Reads `count` elements of `stride`-spaced, `elem`-sized items from `data` at `offset`,
/// checking bounds first.
fn strided<'a>(
    data: &'a [u8],
    offset: usize,
    stride: usize,
    elem: usize,
    count: usize,
    what: &dyn Fn() -> String,
) -> std::result::Result<impl Iterator<Item = &'a [u8]> + use<'a>, String> {
    if count > 0 {
        let need = (count - 1)
            .checked_mul(stride)
            .and_then(|x| x.checked_add(offset))
            .and_then(|x| x.checked_add(elem));
        if need.is_none_or(|n| n > data.len()) {
            return Err(format!("{} reads past the end of its bufferView", what()));
        }
    }
    Ok((0..count).map(move |i| &data[offset + i * stride..offset + i * stride + elem]))
}

/// Reads every component of an accessor of the expected shape as f64, with sparse
/// substitution, bounds-checked.
fn read_accessor(
    acc: &gltf::Accessor,
    buffers: &[Vec<u8>],
    dims: gltf::accessor::Dimensions,
    integer_only: bool,
) -> std::result::Result<Vec<f64>, String> {
    use gltf::accessor::DataType as D;
    let name = || format!("accessor {}", acc.index());
    if acc.dimensions() != dims {
        return Err(format!(
            "{} has type {:?}, expected {:?}",
            name(),
            acc.dimensions(),
            dims
        ));
    }
    let ty = acc.data_type();
    if integer_only && !matches!(ty, D::U8 | D::U16 | D::U32) {
        return Err(format!(
            "{} holds {ty:?} indices, expected unsigned integers",
            name()
        ));
    }
    let n = dims.multiplicity();
    let csize = ty.size();
    let elem = csize * n;
    let count = acc.count();
    let total = count
        .checked_mul(n)
        .filter(|&t| t <= 1 << 32)
        .ok_or_else(|| format!("{} has an absurd count {count}", name()))?;
    let mut out = Vec::new();
    if let Some(view) = acc.view() {
        let data = slice_of(buffers, &view)?;
        let stride = view.stride().unwrap_or(elem);
        if stride < elem {
            return Err(format!(
                "{}: byteStride {stride} below element size {elem}",
                name()
            ));
        }
        let items = strided(data, acc.offset(), stride, elem, count, &name)?;
        out.reserve(total); // bounded by the buffer size, checked just above
        for item in items {
            for c in 0..n {
                out.push(component(ty, acc.normalized(), &item[c * csize..]));
            }
        }
    } else {
        // No data of its own (all zeros, or sparse): its size is bounded by nothing, so cap it.
        if total > 1 << 27 {
            return Err(format!(
                "{} without a bufferView has an absurd count {count}",
                name()
            ));
        }
        out.resize(total, 0.0);
    }
    if let Some(sparse) = acc.sparse() {
        let k = sparse.count();
        let idx = sparse.indices();
        let isize = match idx.index_type() {
            gltf::accessor::sparse::IndexType::U8 => 1,
            gltf::accessor::sparse::IndexType::U16 => 2,
            gltf::accessor::sparse::IndexType::U32 => 4,
        };
        let idata = slice_of(buffers, &idx.view())?;
        let vals = sparse.values();
        let vdata = slice_of(buffers, &vals.view())?;
        let sname = || format!("sparse part of {}", name());
        let indices = strided(idata, idx.offset(), isize, isize, k, &sname)?;
        let values = strided(vdata, vals.offset(), elem, elem, k, &sname)?;
        for (i, v) in indices.zip(values) {
            let mut b = [0u8; 4];
            b[..isize].copy_from_slice(i);
            let at = u32::from_le_bytes(b) as usize;
            if at >= count {
                return Err(format!("{}: index {at} out of range", sname()));
            }
            for c in 0..n {
                out[at * n + c] = component(ty, acc.normalized(), &v[c * csize..]);
            }
        }
    }
    Ok(out)
}

fn to_rgb8(img: image::DynamicImage) -> Texture {
    let rgb = img.to_rgb8();
    let (width, height) = rgb.dimensions();
    let pixels = rgb.pixels().map(|p| p.0).collect();
    Texture {
        width,
        height,
        pixels,
    }
}

/// Decodes glTF image `index` to RGB8.
fn load_image(
    doc: &gltf::Document,
    index: usize,
    buffers: &[Vec<u8>],
    base: &Path,
) -> std::result::Result<Texture, String> {
    let json = &doc.as_json().images[index];
    let label = match (&json.name, &json.uri) {
        (Some(n), _) => format!("image {index} ({n})"),
        (None, Some(u)) if !u.starts_with("data:") => format!("image {index} ({u})"),
        _ => format!("image {index}"),
    };
    let bytes: Vec<u8> = if let Some(v) = json.buffer_view {
        let view = doc
            .views()
            .nth(v.value())
            .ok_or_else(|| format!("{label} names a missing bufferView"))?;
        slice_of(buffers, &view)
            .map_err(|e| format!("{label}: {e}"))?
            .to_vec()
    } else if let Some(uri) = &json.uri {
        read_uri(uri, base).map_err(|e| format!("{label}: {e}"))?
    } else {
        return Err(format!("{label} has neither a bufferView nor a uri"));
    };
    let img = image::load_from_memory(&bytes).map_err(|e| {
        let mime = json.mime_type.as_ref().map_or("unknown", |m| m.0.as_str());
        format!("{label} (mime type {mime}) cannot be decoded: {e}")
    })?;
    let tex = to_rgb8(img);
    if tex.width == 0 || tex.height == 0 {
        return Err(format!("{label} is empty"));
    }
    Ok(tex)
}

/// Imports a `.glb` or `.gltf` file (format told by content, not extension) as a [`Scene`].
///
/// The scene id is the file stem unless the file is one simcore wrote. A missing file gives
/// [`Error::Io`]; anything malformed, unsupported or inconsistent gives [`Error::BadScene`]
/// naming the path and the problem.
pub fn import_gltf(path: &Path) -> Result<Scene> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let base = path.parent().unwrap_or(Path::new("."));
    let is_glb = crate::scene_io::extension(path).as_deref() == Some("glb");
    let stem = stem_id(path);
    // The reader checks bounds itself; the unwind guard only turns a bug in a dependency into
    // an error for this file rather than a crashed simulator.
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        import_bytes(&bytes, base, is_glb, &stem)
    }))
    .unwrap_or_else(|_| Err("internal error while reading (panic in the glTF reader)".into()));
    result.map_err(|problem| Error::bad_scene(path, problem))
}

fn import_bytes(
    bytes: &[u8],
    base: &Path,
    expect_glb: bool,
    stem: &str,
) -> std::result::Result<Scene, String> {
    let (json, blob) = if bytes.starts_with(GLB_MAGIC) {
        split_glb(bytes)?
    } else if expect_glb {
        return Err(if bytes.is_empty() {
            "empty file, not a binary glTF (GLB)".to_string()
        } else {
            "not a binary glTF (GLB) file: missing 'glTF' magic".to_string()
        });
    } else {
        (bytes, None)
    };
    let mut root = gj::Root::from_slice(json).map_err(|e| format!("malformed glTF JSON: {e}"))?;
    // Required extensions we can read without (or that our own accessor reader handles) are
    // let through with a warning; any other required extension fails validation by name.
    root.extensions_required.retain(|ext| {
        let tolerated = TOLERATED_REQUIRED.contains(&ext.as_str());
        if tolerated {
            tracing::warn!("glTF requires extension {ext}; read without it");
        }
        !tolerated
    });
    if !root.extensions_used.is_empty() {
        tracing::debug!("glTF uses extensions {:?} (ignored)", root.extensions_used);
    }
    if !root.asset.version.starts_with("2.") {
        return Err(format!("unsupported glTF version {}", root.asset.version));
    }
    let doc = gltf::Document::from_json(root).map_err(|e| match e {
        gltf::Error::Validation(errs) => {
            let list: Vec<String> = errs
                .iter()
                .take(8)
                .map(|(p, e)| format!("{p}: {e}"))
                .collect();
            format!("invalid glTF: {}", list.join("; "))
        }
        other => format!("invalid glTF: {other}"),
    })?;
    // Buffers.
    let mut blob = blob;
    let mut buffers = Vec::new();
    for b in doc.buffers() {
        let data = match b.source() {
            gltf::buffer::Source::Bin => blob
                .take()
                .ok_or_else(|| format!("buffer {} refers to a missing GLB BIN chunk", b.index()))?,
            gltf::buffer::Source::Uri(uri) => {
                read_uri(uri, base).map_err(|e| format!("buffer {}: {e}", b.index()))?
            }
        };
        if data.len() < b.length() {
            return Err(format!(
                "buffer {} is truncated: {} bytes, expected {}",
                b.index(),
                data.len(),
                b.length()
            ));
        }
        buffers.push(data);
    }
    for v in doc.views() {
        slice_of(&buffers, &v)?;
    }

    // Scene-level extras: ours, or not.
    let gscene = doc.default_scene().or_else(|| doc.scenes().next());
    let ours: Option<SceneExtras> = gscene
        .as_ref()
        .and_then(|s| parse_extras::<SceneExtras>(s.extras()))
        .filter(|e| e.simcore >= 1);

    // Materials (all, in glTF order) and the images they use.
    let mut image_set: BTreeSet<usize> = BTreeSet::new();
    if ours.is_some() {
        image_set.extend(0..doc.images().len());
    }
    for m in doc.materials() {
        if let Some(info) = m.pbr_metallic_roughness().base_color_texture() {
            image_set.insert(info.texture().source().index());
        }
    }
    let image_slot: BTreeMap<usize, u32> = image_set
        .iter()
        .enumerate()
        .map(|(slot, &img)| (img, slot as u32))
        .collect();
    let mut textures = Vec::with_capacity(image_set.len());
    for &img in &image_set {
        textures.push(load_image(&doc, img, &buffers, base)?);
    }
    let mut materials = Vec::new();
    let mut uv_set = Vec::new();
    for m in doc.materials() {
        let pbr = m.pbr_metallic_roughness();
        let [r, g, b, _] = pbr.base_color_factor();
        let info = pbr.base_color_texture();
        uv_set.push(info.as_ref().map_or(0, |i| i.tex_coord()));
        materials.push(Material {
            name: m
                .name()
                .map_or_else(|| format!("material{}", materials.len()), str::to_string),
            base_color: [r, g, b],
            texture: info.and_then(|i| image_slot.get(&i.texture().source().index()).copied()),
            double_sided: m.double_sided(),
        });
    }
    let default_index = materials.len() as u32;
    let mut default_used = false;

    // Walk the node tree, depth first, children in order.
    let roots: Vec<usize> = match &gscene {
        Some(s) => s.nodes().map(|n| n.index()).collect(),
        None => {
            let mut is_child = vec![false; doc.nodes().len()];
            for n in doc.nodes() {
                for c in n.children() {
                    is_child[c.index()] = true;
                }
            }
            (0..is_child.len()).filter(|&i| !is_child[i]).collect()
        }
    };
    let nodes: Vec<gltf::Node> = doc.nodes().collect();
    let mut visited = vec![false; nodes.len()];
    let mut stack: Vec<(usize, Mat4)> = roots.iter().rev().map(|&i| (i, Mat4::IDENTITY)).collect();
    let mut mesh = Mesh::default();
    let mut segments = Vec::new();
    let mut node_rooms: BTreeMap<u32, Room> = BTreeMap::new();
    let mut node_objects: BTreeMap<u32, Object> = BTreeMap::new();
    let mut skipped_modes = 0usize;
    while let Some((ni, parent)) = stack.pop() {
        if visited[ni] {
            tracing::warn!("glTF node {ni} is reachable twice (a cycle or shared child); skipped");
            continue;
        }
        visited[ni] = true;
        let node = &nodes[ni];
        let local = Mat4::from_cols_array_2d(&node.transform().matrix());
        let world = parent * local;
        if !world.is_finite() {
            return Err(format!("node {ni} has a non-finite transform"));
        }
        for c in node.children().collect::<Vec<_>>().into_iter().rev() {
            stack.push((c.index(), world));
        }
        let info = parse_extras::<NodeExtras>(node.extras()).map(|e| e.simcore);
        let start = mesh.triangles.len() as u32;
        if let Some(gmesh) = node.mesh() {
            let flip = world.determinant() < 0.0;
            let identity = world == Mat4::IDENTITY;
            for prim in gmesh.primitives() {
                let what = || format!("mesh {} primitive {}", gmesh.index(), prim.index());
                if prim.mode() != gltf::mesh::Mode::Triangles {
                    skipped_modes += 1;
                    tracing::warn!(
                        "{}: mode {:?} skipped (only triangles)",
                        what(),
                        prim.mode()
                    );
                    continue;
                }
                let Some(pos_acc) = prim.get(&gltf::Semantic::Positions) else {
                    tracing::warn!("{}: no POSITION attribute; skipped", what());
                    continue;
                };
                let pos =
                    read_accessor(&pos_acc, &buffers, gltf::accessor::Dimensions::Vec3, false)
                        .map_err(|e| format!("{}: POSITION {e}", what()))?;
                let nv = pos_acc.count();
                let mat = match prim.material().index() {
                    Some(i) => i as u32,
                    None => {
                        default_used = true;
                        default_index
                    }
                };
                let set = uv_set.get(mat as usize).copied().unwrap_or(0);
                let uvs = match prim.get(&gltf::Semantic::TexCoords(set)) {
                    Some(acc) => {
                        let uv =
                            read_accessor(&acc, &buffers, gltf::accessor::Dimensions::Vec2, false)
                                .map_err(|e| format!("{}: TEXCOORD_{set} {e}", what()))?;
                        if acc.count() != nv {
                            return Err(format!(
                                "{}: TEXCOORD_{set} has {} elements for {nv} vertices",
                                what(),
                                acc.count()
                            ));
                        }
                        uv
                    }
                    None => vec![0.0; nv * 2],
                };
                let indices: Vec<u32> = match prim.indices() {
                    Some(acc) => {
                        let raw =
                            read_accessor(&acc, &buffers, gltf::accessor::Dimensions::Scalar, true)
                                .map_err(|e| format!("{}: indices {e}", what()))?;
                        let mut out = Vec::with_capacity(raw.len());
                        for v in raw {
                            if v >= nv as f64 {
                                return Err(format!(
                                    "{}: vertex index {v} out of range ({nv} vertices)",
                                    what()
                                ));
                            }
                            out.push(v as u32);
                        }
                        out
                    }
                    None => (0..nv as u32).collect(),
                };
                if !indices.len().is_multiple_of(3) {
                    tracing::warn!(
                        "{}: {} indices is not a multiple of 3; the remainder is dropped",
                        what(),
                        indices.len()
                    );
                }
                let base = mesh.positions.len();
                if base + nv > u32::MAX as usize {
                    return Err("more than 2^32 vertices".to_string());
                }
                for (v, p) in pos.chunks_exact(3).enumerate() {
                    let p = Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32);
                    let w = if identity {
                        p
                    } else {
                        world.transform_point3(p)
                    };
                    if !w.is_finite() {
                        return Err(format!("{}: vertex {v} has a non-finite position", what()));
                    }
                    mesh.positions.push(w);
                }
                mesh.uvs
                    .extend(uvs.chunks_exact(2).map(|uv| [uv[0] as f32, uv[1] as f32]));
                let base = base as u32;
                for t in indices.chunks_exact(3) {
                    let (a, b, c) = (base + t[0], base + t[1], base + t[2]);
                    mesh.triangles
                        .push(if flip { [a, c, b] } else { [a, b, c] });
                    mesh.tri_material.push(mat);
                }
            }
        }
        let end = mesh.triangles.len() as u32;
        if end > start || info.is_some() {
            let name = node
                .name()
                .map_or_else(|| format!("node{ni}"), str::to_string);
            let label = match info {
                Some(info) => {
                    if let Some(r) = info.room {
                        node_rooms.insert(r.id, r);
                    }
                    if let Some(o) = info.object {
                        node_objects.insert(o.id, o);
                    }
                    info.label
                }
                None => SegmentLabel::Structure,
            };
            segments.push(Segment {
                name,
                label,
                tris: start..end,
            });
        }
    }
    if mesh.triangles.is_empty() {
        return Err(if skipped_modes > 0 {
            format!("no triangle primitives ({skipped_modes} non-triangle primitives skipped)")
        } else {
            "no triangle primitives".to_string()
        });
    }
    if default_used {
        materials.push(default_material());
    }
    let (id, rooms, objects) = match ours {
        Some(e) => (
            e.scene_id,
            e.rooms
                .unwrap_or_else(|| node_rooms.into_values().collect()),
            e.objects
                .unwrap_or_else(|| node_objects.into_values().collect()),
        ),
        None => (
            stem.to_string(),
            node_rooms.into_values().collect(),
            node_objects.into_values().collect(),
        ),
    };
    let scene = Scene {
        id,
        mesh,
        materials,
        textures,
        segments,
        rooms,
        objects,
    };
    scene
        .validate()
        .map_err(|p| format!("imported scene is inconsistent: {}", p.join("; ")))?;
    Ok(scene)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A textured box's 12 triangles (own vertices each), with material `mat`.
    fn push_box(mesh: &mut Mesh, lo: Vec3, hi: Vec3, mat: u32) {
        let c = |i: u32| {
            Vec3::new(
                if i & 1 == 0 { lo.x } else { hi.x },
                if i & 2 == 0 { lo.y } else { hi.y },
                if i & 4 == 0 { lo.z } else { hi.z },
            )
        };
        let faces = [
            [0, 2, 3, 1],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 4, 6, 2],
            [1, 3, 7, 5],
        ];
        let uv = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        for f in faces {
            mesh.push_triangle([c(f[0]), c(f[1]), c(f[2])], [uv[0], uv[1], uv[2]], mat);
            mesh.push_triangle([c(f[0]), c(f[2]), c(f[3])], [uv[0], uv[2], uv[3]], mat);
        }
    }

    /// Two textured boxes, a floor quad, a room and two objects, 3 materials, one 8x8 texture.
    pub(crate) fn sample_scene() -> Scene {
        let mut mesh = Mesh::default();
        // Structure: floor quad (material 0, untextured, single-sided) in one segment.
        let q = [
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(0.0, 0.0, 3.5),
            Vec3::new(4.25, 0.0, 3.5),
            Vec3::new(4.25, 0.0, 0.0),
        ];
        mesh.push_triangle([q[0], q[1], q[2]], [[0.0; 2]; 3], 0);
        mesh.push_triangle([q[0], q[2], q[3]], [[0.0; 2]; 3], 0);
        // Room segment: floor quad copy with the wall material 2 too (two primitives).
        mesh.push_triangle([q[0], q[1], q[2]], [[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]], 2);
        mesh.push_triangle([q[0], q[2], q[3]], [[0.0; 2]; 3], 0);
        // Objects: two textured boxes, material 1.
        push_box(
            &mut mesh,
            Vec3::new(0.5, 0.0, 0.5),
            Vec3::new(1.5, 0.8, 1.1),
            1,
        );
        push_box(
            &mut mesh,
            Vec3::new(2.0, 0.0, 2.0),
            Vec3::new(2.7, 1.9, 2.4),
            1,
        );
        let texture = Texture {
            width: 8,
            height: 8,
            pixels: (0..64)
                .map(|i| [(i * 4) as u8, (255 - i * 3) as u8, ((i * 37) % 256) as u8])
                .collect(),
        };
        let materials = vec![
            Material {
                name: "floor".into(),
                base_color: [0.8, 0.7, 0.55],
                texture: None,
                double_sided: false,
            },
            Material {
                name: "wood".into(),
                base_color: [1.0, 0.9, 0.8],
                texture: Some(0),
                double_sided: false,
            },
            Material {
                name: "wall paint".into(),
                base_color: [0.1, 0.2, 0.3],
                texture: None,
                double_sided: true,
            },
        ];
        let rooms = vec![Room {
            id: 0,
            room_type: "living room".into(),
            footprint: vec![[0.0, 0.0], [4.25, 0.0], [4.25, 3.5], [0.0, 3.5]],
            floor_y: 0.0,
        }];
        let objects = vec![
            Object {
                id: 0,
                category: "dining table".into(),
                color: "brown".into(),
                room: Some(0),
                aabb_min: Vec3::new(0.5, 0.0, 0.5),
                aabb_max: Vec3::new(1.5, 0.8, 1.1),
            },
            Object {
                id: 1,
                category: "bookshelf".into(),
                color: "white".into(),
                room: None,
                aabb_min: Vec3::new(2.0, 0.0, 2.0),
                aabb_max: Vec3::new(2.7, 1.9, 2.4),
            },
        ];
        let mut scene = Scene {
            id: "procgen/test/000003".into(),
            mesh,
            materials,
            textures: vec![texture],
            segments: vec![],
            rooms,
            objects,
        };
        let labels = [
            (SegmentLabel::Structure, 0..2),
            (SegmentLabel::Room(0), 2..4),
            (SegmentLabel::Object(0), 4..16),
            (SegmentLabel::Object(1), 16..28),
        ];
        scene.segments = labels
            .into_iter()
            .map(|(label, tris)| Segment {
                name: scene.segment_name(&label),
                label,
                tris,
            })
            .collect();
        scene.validate().unwrap();
        scene
    }

    /// A foreign `.gltf` (no simcore extras): a parent node translated by (10, 0, 0) and scaled
    /// by 2 (or mirrored in X by -2), whose child (translated by (0, 1, 0)) holds one triangle
    /// (0,0,0), (1,0,0), (0,0,-1) with an untextured material; an unnamed node with a
    /// non-indexed triangle and no material; and a points primitive that must be skipped.
    pub(crate) fn foreign_nested_gltf(mirror: bool) -> Vec<u8> {
        let mut bin = Vec::new();
        for v in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0] {
            bin.extend_from_slice(&v.to_le_bytes());
        }
        for i in [0u16, 1, 2, 0] {
            bin.extend_from_slice(&i.to_le_bytes());
        }
        let sx = if mirror { -2.0 } else { 2.0 };
        let json = serde_json::json!({
            "asset": {"version": "2.0", "generator": "test"},
            "scene": 0,
            "scenes": [{"nodes": [0, 2]}],
            "nodes": [
                {"name": "house", "translation": [10.0, 0.0, 0.0], "scale": [sx, 2.0, 2.0], "children": [1]},
                {"name": "room_mesh", "translation": [0.0, 1.0, 0.0], "mesh": 0},
                {"mesh": 1}
            ],
            "meshes": [
                {"primitives": [
                    {"attributes": {"POSITION": 0}, "indices": 1, "material": 0},
                    {"attributes": {"POSITION": 0}, "mode": 0}
                ]},
                {"primitives": [{"attributes": {"POSITION": 0}}]}
            ],
            "materials": [{"name": "plaster", "pbrMetallicRoughness": {"baseColorFactor": [0.5, 0.25, 1.0, 1.0]}}],
            "accessors": [
                {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                 "min": [0.0, 0.0, -1.0], "max": [1.0, 0.0, 0.0]},
                {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}
            ],
            "bufferViews": [
                {"buffer": 0, "byteOffset": 0, "byteLength": 36},
                {"buffer": 0, "byteOffset": 36, "byteLength": 6}
            ],
            "buffers": [{"byteLength": bin.len(),
                         "uri": format!("data:application/octet-stream;base64,{}", base64_encode(&bin))}]
        });
        serde_json::to_vec_pretty(&json).unwrap()
    }

    fn write(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }

    #[test]
    fn base64_round_trips() {
        for n in 0..20 {
            let data: Vec<u8> = (0..n).map(|i| (i * 91 + 7) as u8).collect();
            let text = base64_encode(&data);
            assert_eq!(text.len() % 4, 0);
            assert_eq!(base64_decode(&text).unwrap(), data);
        }
        assert_eq!(base64_encode(b"Man"), "TWFu");
        assert_eq!(base64_encode(b"Ma"), "TWE=");
        assert!(base64_decode("TW!u").is_err());
    }

    #[test]
    fn glb_round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let scene = sample_scene();
        let path = dir.path().join("house.glb");
        export_glb(&scene, &path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..4], b"glTF");
        assert_eq!(bytes.len() % 4, 0);
        assert_eq!(
            u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize,
            bytes.len()
        );
        let back = import_gltf(&path).unwrap();
        assert_eq!(back, scene);
    }

    #[test]
    fn gltf_round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let scene = sample_scene();
        let path = dir.path().join("house.gltf");
        export_gltf(&scene, &path).unwrap();
        assert_eq!(import_gltf(&path).unwrap(), scene);
    }

    #[test]
    fn export_is_valid_gltf_with_expected_structure() {
        let scene = sample_scene();
        let bytes = to_glb_bytes(&scene);
        let g = gltf::Gltf::from_slice(&bytes).unwrap();
        let doc = &g.document;
        assert_eq!(doc.as_json().asset.version, "2.0");
        // one node per segment, named after it
        let names: Vec<_> = doc.nodes().map(|n| n.name().unwrap().to_string()).collect();
        let seg_names: Vec<_> = scene.segments.iter().map(|s| s.name.clone()).collect();
        assert_eq!(names, seg_names);
        // the room segment has two materials, hence two primitives
        let prims: Vec<usize> = doc.meshes().map(|m| m.primitives().len()).collect();
        assert_eq!(prims, [1, 2, 1, 1]);
        let wood = doc.materials().nth(1).unwrap();
        let pbr = wood.pbr_metallic_roughness();
        assert_eq!(pbr.metallic_factor(), 0.0);
        assert_eq!(pbr.roughness_factor(), 1.0);
        let tex = pbr.base_color_texture().unwrap().texture();
        assert_eq!(tex.sampler().wrap_s(), gltf::texture::WrappingMode::Repeat);
        assert_eq!(
            tex.sampler().mag_filter(),
            Some(gltf::texture::MagFilter::Nearest)
        );
        assert_eq!(
            doc.as_json().images[0].mime_type.as_ref().unwrap().0,
            "image/png"
        );
        for v in doc.views() {
            assert_eq!(v.offset() % 4, 0);
        }
        for a in doc.accessors() {
            assert_eq!(a.offset() % 4, 0);
        }
        let pos = doc.meshes().next().unwrap().primitives().next().unwrap();
        let acc = pos.get(&gltf::Semantic::Positions).unwrap();
        assert!(acc.min().is_some() && acc.max().is_some());
        // the .gltf flavour parses too
        gltf::Gltf::from_slice(&to_gltf_bytes(&scene)).unwrap();
    }

    #[test]
    fn node_extras_alone_rebuild_annotations() {
        // A tool that drops scene extras but keeps node extras (e.g. a round trip through an
        // editor) still gives back rooms and objects, with the file stem as id.
        let scene = sample_scene();
        let (mut root, bin) = build_document(&scene);
        root.scenes[0].extras = None;
        let glb = glb_container(&root, &bin);
        let dir = tempfile::tempdir().unwrap();
        let back = import_gltf(&write(dir.path(), "edited.glb", &glb)).unwrap();
        assert_eq!(back.id, "edited");
        assert_eq!(back.rooms, scene.rooms);
        assert_eq!(back.objects, scene.objects);
        assert_eq!(back.segments, scene.segments);
        assert_eq!(back.mesh, scene.mesh);
    }

    #[test]
    fn foreign_glb_without_extras_is_structure_only() {
        let scene = sample_scene();
        let (mut root, bin) = build_document(&scene);
        root.scenes[0].extras = None;
        root.asset.extras = None;
        for n in &mut root.nodes {
            n.extras = None;
        }
        root.nodes[3].name = None;
        root.extensions_used.push("KHR_mesh_quantization".into());
        root.extensions_required
            .push("KHR_mesh_quantization".into());
        let dir = tempfile::tempdir().unwrap();
        let back =
            import_gltf(&write(dir.path(), "scan.glb", &glb_container(&root, &bin))).unwrap();
        assert_eq!(back.id, "scan");
        assert!(back.rooms.is_empty() && back.objects.is_empty());
        assert_eq!(back.mesh, scene.mesh);
        assert_eq!(back.materials, scene.materials);
        assert_eq!(back.textures, scene.textures);
        let names: Vec<_> = back.segments.iter().map(|g| g.name.as_str()).collect();
        assert_eq!(names[3], "node3");
        assert_eq!(
            names[..3],
            [
                scene.segments[0].name.as_str(),
                &scene.segments[1].name,
                &scene.segments[2].name
            ]
        );
        assert!(
            back.segments
                .iter()
                .all(|g| g.label == SegmentLabel::Structure)
        );

        // An extension we cannot do without is refused by name.
        root.extensions_required
            .push("KHR_draco_mesh_compression".into());
        let p = write(dir.path(), "draco.glb", &glb_container(&root, &bin));
        assert_bad(&p, "KHR_draco_mesh_compression");
    }

    #[test]
    fn nested_transforms_bake_to_world_space() {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), "foreign.gltf", &foreign_nested_gltf(false));
        let s = import_gltf(&path).unwrap();
        assert_eq!(s.id, "foreign");
        assert!(s.rooms.is_empty() && s.objects.is_empty());
        // world = T(10,0,0) S(2) T(0,1,0) p
        assert_eq!(
            s.mesh.corners(0),
            [
                Vec3::new(10.0, 2.0, 0.0),
                Vec3::new(12.0, 2.0, 0.0),
                Vec3::new(10.0, 2.0, -2.0)
            ]
        );
        // the untransformed non-indexed triangle in the second node, default material
        assert_eq!(s.mesh.corners(1), [Vec3::ZERO, Vec3::X, -Vec3::Z]);
        assert_eq!(s.mesh.triangles.len(), 2, "points primitive skipped");
        assert_eq!(s.mesh.uvs, vec![[0.0; 2]; s.mesh.positions.len()]);
        assert_eq!(s.mesh.tri_material, [0, 1]);
        assert_eq!(
            s.materials[0],
            Material {
                name: "plaster".into(),
                base_color: [0.5, 0.25, 1.0],
                texture: None,
                double_sided: false
            }
        );
        assert_eq!(s.materials[1], default_material());
        let segs: Vec<_> = s
            .segments
            .iter()
            .map(|g| (g.name.as_str(), g.tris.clone()))
            .collect();
        assert_eq!(segs, [("room_mesh", 0..1), ("node2", 1..2)]);
        assert!(
            s.segments
                .iter()
                .all(|g| g.label == SegmentLabel::Structure)
        );
    }

    fn normal(s: &Scene, t: usize) -> Vec3 {
        let [a, b, c] = s.mesh.corners(t);
        (b - a).cross(c - a).normalize()
    }

    #[test]
    fn mirrored_transform_flips_winding() {
        let dir = tempfile::tempdir().unwrap();
        let plain = import_gltf(&write(dir.path(), "a.gltf", &foreign_nested_gltf(false))).unwrap();
        let mirrored =
            import_gltf(&write(dir.path(), "b.gltf", &foreign_nested_gltf(true))).unwrap();
        // Local (0,0,0),(1,0,0),(0,0,-1) winds CCW seen from +Y: the normal is +Y.
        assert!(normal(&plain, 0).abs_diff_eq(Vec3::Y, 1e-6));
        // Mirrored in X the geometry is the mirror image, and the face must still point up.
        assert!(
            normal(&mirrored, 0).abs_diff_eq(Vec3::Y, 1e-6),
            "{}",
            normal(&mirrored, 0)
        );
        let xs: Vec<f32> = mirrored.mesh.corners(0).iter().map(|p| p.x).collect();
        assert!(xs.contains(&8.0));
    }

    fn assert_bad(path: &Path, needle: &str) {
        let err = import_gltf(path).unwrap_err();
        assert!(matches!(err, Error::BadScene { .. }), "{err:?}");
        let msg = err.to_string();
        assert!(msg.contains(&*path.to_string_lossy()), "{msg}");
        assert!(msg.contains(needle), "{msg} should mention {needle}");
    }

    #[test]
    fn bad_inputs_give_errors_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nope.glb");
        let err = import_gltf(&missing).unwrap_err();
        assert!(matches!(err, Error::Io { .. }));
        assert!(err.to_string().contains("nope.glb"), "{err}");

        assert_bad(
            &write(dir.path(), "garbage.glb", b"\x00\x01garbage bytes"),
            "magic",
        );
        assert_bad(&write(dir.path(), "empty.glb", b""), "empty");
        assert_bad(
            &write(dir.path(), "garbage.gltf", b"{not json"),
            "malformed glTF JSON",
        );

        let glb = to_glb_bytes(&sample_scene());
        for cut in [6, 20, glb.len() / 2, glb.len() - 4] {
            let p = write(dir.path(), &format!("cut{cut}.glb"), &glb[..cut]);
            assert_bad(&p, "truncated");
        }
        // A header that lies about a shorter file, so the BIN chunk is cut.
        let mut lying = glb.clone();
        let short = (glb.len() - 100) as u32;
        lying[8..12].copy_from_slice(&short.to_le_bytes());
        assert_bad(
            &write(dir.path(), "lying.glb", &lying[..short as usize]),
            "truncated",
        );
    }

    /// Edits the foreign test file's JSON and expects an error mentioning `needle`.
    fn bad_edit(edit: impl FnOnce(&mut serde_json::Value), name: &str, needle: &str) {
        let mut v: serde_json::Value = serde_json::from_slice(&foreign_nested_gltf(false)).unwrap();
        edit(&mut v);
        let dir = tempfile::tempdir().unwrap();
        assert_bad(
            &write(dir.path(), name, &serde_json::to_vec(&v).unwrap()),
            needle,
        );
    }

    #[test]
    fn bad_accessors_are_errors_not_panics() {
        bad_edit(
            |v| v["accessors"][0]["count"] = 1000.into(),
            "count.gltf",
            "past the end",
        );
        bad_edit(
            |v| v["accessors"][1]["byteOffset"] = 4.into(),
            "off.gltf",
            "past the end",
        );
        bad_edit(
            |v| v["bufferViews"][0]["byteLength"] = 400.into(),
            "view.gltf",
            "bufferView 0",
        );
        bad_edit(
            |v| v["accessors"][0]["type"] = "VEC2".into(),
            "type.gltf",
            "expected Vec3",
        );
        bad_edit(
            |v| v["accessors"][1]["componentType"] = 5126.into(),
            "fidx.gltf",
            "expected unsigned integers",
        );
        bad_edit(
            |v| v["accessors"][1]["componentType"] = 1.into(),
            "ct.gltf",
            "invalid glTF",
        );
        bad_edit(
            |v| v["meshes"][0]["primitives"][0]["indices"] = 7.into(),
            "ref.gltf",
            "invalid glTF",
        );
        bad_edit(
            |v| v["buffers"][0]["uri"] = "missing.bin".into(),
            "bin.gltf",
            "missing.bin",
        );
        bad_edit(
            |v| {
                v["meshes"] = serde_json::json!([{"primitives": [{"attributes": {"POSITION": 0}, "mode": 1}]}]);
                v["nodes"][2] = serde_json::json!({});
            },
            "lines.gltf",
            "no triangle primitives",
        );
        // Index out of range: index 3 into 3 vertices.
        bad_edit(
            |v| {
                let bin = [0u16, 1, 3]
                    .iter()
                    .flat_map(|i| i.to_le_bytes())
                    .collect::<Vec<u8>>();
                let mut all = base64_decode(
                    v["buffers"][0]["uri"]
                        .as_str()
                        .unwrap()
                        .split_once(",")
                        .unwrap()
                        .1,
                )
                .unwrap();
                all[36..42].copy_from_slice(&bin);
                v["buffers"][0]["uri"] = format!(
                    "data:application/octet-stream;base64,{}",
                    base64_encode(&all)
                )
                .into();
            },
            "range.gltf",
            "out of range",
        );
        // Non-finite position.
        bad_edit(
            |v| {
                let mut all = base64_decode(
                    v["buffers"][0]["uri"]
                        .as_str()
                        .unwrap()
                        .split_once(",")
                        .unwrap()
                        .1,
                )
                .unwrap();
                all[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
                v["buffers"][0]["uri"] = format!(
                    "data:application/octet-stream;base64,{}",
                    base64_encode(&all)
                )
                .into();
            },
            "nan.gltf",
            "non-finite",
        );
        // A texture that is not an image.
        bad_edit(
            |v| {
                v["images"] =
                    serde_json::json!([{"uri": "data:image/png;base64,AAAA", "name": "wallpaper"}]);
                v["textures"] = serde_json::json!([{"source": 0}]);
                v["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] =
                    serde_json::json!({"index": 0});
            },
            "img.gltf",
            "wallpaper",
        );
    }

    #[test]
    fn foreign_textures_convert_to_rgb8() {
        // An RGBA PNG and a grey PNG, as separate files next to the .gltf.
        let dir = tempfile::tempdir().unwrap();
        let rgba = image::RgbaImage::from_fn(2, 1, |x, _| image::Rgba([10 + x as u8, 20, 30, 40]));
        rgba.save(dir.path().join("rgba tex.png")).unwrap();
        let grey = image::GrayImage::from_fn(1, 2, |_, y| image::Luma([100 + y as u8]));
        grey.save(dir.path().join("grey.png")).unwrap();
        let mut v: serde_json::Value = serde_json::from_slice(&foreign_nested_gltf(false)).unwrap();
        v["images"] = serde_json::json!([{"uri": "rgba%20tex.png"}, {"uri": "grey.png"}]);
        v["textures"] = serde_json::json!([{"source": 0}, {"source": 1}]);
        v["materials"] = serde_json::json!([
            {"pbrMetallicRoughness": {"baseColorTexture": {"index": 1}}, "doubleSided": true},
            {"name": "b", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}
        ]);
        let s = import_gltf(&write(
            dir.path(),
            "t.gltf",
            &serde_json::to_vec(&v).unwrap(),
        ))
        .unwrap();
        assert_eq!(s.textures.len(), 2);
        assert_eq!(s.textures[0].pixels, [[10, 20, 30], [11, 20, 30]]);
        assert_eq!(s.textures[1].pixels, [[100; 3], [101; 3]]);
        assert_eq!(s.materials[0].texture, Some(1));
        assert_eq!(s.materials[0].name, "material0");
        assert!(s.materials[0].double_sided);
        assert_eq!(s.materials[0].base_color, [1.0; 3]);
        assert_eq!(s.materials[1].texture, Some(0));
    }
}
