//! glTF 2.0 import of any file (`.glb` or `.gltf` with embedded, data-URI or sibling-file
//! buffers and images): it walks the node hierarchy composing transforms, bakes triangles into
//! world space (flipping the winding under mirroring transforms), converts materials and
//! base-colour textures to RGB8, reads per-vertex `COLOR_0` (which multiplies the material's
//! colour and texture, as the spec says), and makes one segment per node with geometry. Files simcore
//! wrote come back exactly (rooms and objects from the `extras`); foreign files (Matterport /
//! HM3D / Replica exports, metres, Y up) become unannotated scenes. Every accessor read is
//! bounds-checked here rather than in the `gltf` crate, so bad input gives
//! [`Error::BadScene`] instead of a panic.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use glam::{Mat4, Vec3};
use gltf::json as gj;

use super::common::{
    CHUNK_BIN, CHUNK_JSON, GLB_MAGIC, NodeExtras, NodeInfo, SceneExtras, base64_decode, confined,
    default_material, extension, parse_extras, stem_id,
};
use crate::error::{Error, Result};
use crate::scene::{Material, Mesh, Object, Room, Scene, Segment, SegmentLabel, Texture};

/// Required extensions the importer accepts: quantised attributes are decoded by our accessor
/// reader; unlit shading and texture transforms only change appearance (the latter is ignored).
const TOLERATED_REQUIRED: &[&str] = &[
    "KHR_mesh_quantization",
    "KHR_materials_unlit",
    "KHR_texture_transform",
];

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
        std::path::PathBuf::from(percent_decode(uri))
    };
    let file = confined(base, &file).map_err(|e| format!("URI '{uri}': {e}"))?;
    std::fs::read(&file).map_err(|e| format!("cannot read {}: {e}", file.display()))
}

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
    import_gltf_marked(path).map(|(scene, _)| scene)
}

/// [`import_gltf`], also telling whether the file carries simcore's format marker (which
/// decides its up axis, `frame.rs`).
pub(crate) fn import_gltf_marked(path: &Path) -> Result<(Scene, bool)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let base = path.parent().unwrap_or(Path::new("."));
    let is_glb = extension(path).as_deref() == Some("glb");
    let stem = stem_id(path);
    // The reader checks bounds itself; the unwind guard only turns a bug in a dependency into
    // an error for this file rather than a crashed simulator.
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        import_bytes(&bytes, base, is_glb, &stem)
    }))
    .unwrap_or_else(|_| Err("internal error while reading (panic in the glTF reader)".into()));
    result.map_err(|problem| Error::bad_scene(path, problem))
}

/// Reads a glTF from its bytes: container, document and buffers, textures and materials, then
/// the node walk into one mesh; an error is the problem, to be prefixed with the path.
fn import_bytes(
    bytes: &[u8],
    base: &Path,
    expect_glb: bool,
    stem: &str,
) -> std::result::Result<(Scene, bool), String> {
    let (json, blob) = split_container(bytes, expect_glb)?;
    let doc = parse_document(json)?;
    let buffers = load_buffers(&doc, blob, base)?;

    // Scene-level extras: ours, or not.
    let gscene = doc.default_scene().or_else(|| doc.scenes().next());
    let ours = our_scene_extras(gscene.as_ref());
    let marked = ours.is_some();

    // Materials (all, in glTF order) and the images they use.
    let (textures, image_slot) = load_textures(&doc, &buffers, base, ours.is_some())?;
    let (mut materials, uv_set) = convert_materials(&doc, &image_slot);
    let sources = Sources {
        buffers: &buffers,
        uv_set: &uv_set,
        default_index: materials.len() as u32,
    };

    // Walk the node tree, depth first, children in order.
    let roots = root_nodes(&doc, gscene.as_ref());
    let baked = Baked::walk(&doc, &roots, &sources)?;
    if baked.mesh.triangles.is_empty() {
        return Err(no_triangles(baked.skipped_modes));
    }
    if baked.default_used {
        materials.push(default_material());
    }
    let (id, rooms, objects) = annotations(ours, stem, baked.node_rooms, baked.node_objects);
    let scene = Scene {
        id,
        mesh: baked.mesh,
        materials,
        textures,
        segments: baked.segments,
        rooms,
        objects,
    };
    scene
        .validate()
        .map_err(|p| format!("imported scene is inconsistent: {}", p.join("; ")))?;
    Ok((scene, marked))
}

/// Tells GLB from JSON glTF by the magic and returns the JSON text and the GLB BIN chunk.
fn split_container(
    bytes: &[u8],
    expect_glb: bool,
) -> std::result::Result<(&[u8], Option<Vec<u8>>), String> {
    if bytes.starts_with(GLB_MAGIC) {
        split_glb(bytes)
    } else if expect_glb {
        Err(if bytes.is_empty() {
            "empty file, not a binary glTF (GLB)".to_string()
        } else {
            "not a binary glTF (GLB) file: missing 'glTF' magic".to_string()
        })
    } else {
        Ok((bytes, None))
    }
}

/// Parses and validates the glTF JSON, letting tolerated required extensions through.
fn parse_document(json: &[u8]) -> std::result::Result<gltf::Document, String> {
    let mut root = gj::Root::from_slice(json).map_err(|e| format!("malformed glTF JSON: {e}"))?;
    tolerate_extensions(&mut root);
    if !root.asset.version.starts_with("2.") {
        return Err(format!("unsupported glTF version {}", root.asset.version));
    }
    gltf::Document::from_json(root).map_err(|e| match e {
        gltf::Error::Validation(errs) => {
            let list: Vec<String> = errs
                .iter()
                .take(8)
                .map(|(p, e)| format!("{p}: {e}"))
                .collect();
            format!("invalid glTF: {}", list.join("; "))
        }
        other => format!("invalid glTF: {other}"),
    })
}

/// Drops the [`TOLERATED_REQUIRED`] extensions from `extensionsRequired`, with a warning each.
fn tolerate_extensions(root: &mut gj::Root) {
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
}

/// Reads every buffer (GLB BIN chunk or URI), checking lengths and that every view fits.
fn load_buffers(
    doc: &gltf::Document,
    mut blob: Option<Vec<u8>>,
    base: &Path,
) -> std::result::Result<Vec<Vec<u8>>, String> {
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
    Ok(buffers)
}

/// The scene-level `extras` simcore writes, when the scene has them (format 1 or later).
fn our_scene_extras(gscene: Option<&gltf::Scene>) -> Option<SceneExtras> {
    gscene
        .and_then(|s| parse_extras::<SceneExtras>(s.extras()))
        .filter(|e| e.simcore >= 1)
}

/// Decodes the images the materials use (all of them in files simcore wrote), in index order,
/// and maps each image index to its texture slot.
fn load_textures(
    doc: &gltf::Document,
    buffers: &[Vec<u8>],
    base: &Path,
    ours: bool,
) -> std::result::Result<(Vec<Texture>, BTreeMap<usize, u32>), String> {
    let mut image_set: BTreeSet<usize> = BTreeSet::new();
    if ours {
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
        textures.push(load_image(doc, img, buffers, base)?);
    }
    Ok((textures, image_slot))
}

/// Converts every material (in glTF order) and notes the UV set its base-colour texture reads.
fn convert_materials(
    doc: &gltf::Document,
    image_slot: &BTreeMap<usize, u32>,
) -> (Vec<Material>, Vec<u32>) {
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
    (materials, uv_set)
}

/// The nodes the walk starts from: the scene's, or (without a scene) every node that is no
/// other node's child.
fn root_nodes(doc: &gltf::Document, gscene: Option<&gltf::Scene>) -> Vec<usize> {
    match gscene {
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
    }
}

/// The error for a file that gave no triangles, counting the non-triangle primitives skipped.
fn no_triangles(skipped_modes: usize) -> String {
    if skipped_modes > 0 {
        format!("no triangle primitives ({skipped_modes} non-triangle primitives skipped)")
    } else {
        "no triangle primitives".to_string()
    }
}

/// The scene id, rooms and objects: from simcore's scene extras when present (room / object
/// lists falling back to those found on nodes), else the file stem and the nodes' annotations.
fn annotations(
    ours: Option<SceneExtras>,
    stem: &str,
    node_rooms: BTreeMap<u32, Room>,
    node_objects: BTreeMap<u32, Object>,
) -> (String, Vec<Room>, Vec<Object>) {
    match ours {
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
    }
}

/// What baking primitives reads: the buffers, each material's UV set and the index the default
/// material gets when a primitive has none.
struct Sources<'a> {
    buffers: &'a [Vec<u8>],
    uv_set: &'a [u32],
    default_index: u32,
}

/// A node's world transform and what it implies for baking: mirrored (flip the winding) or the
/// identity (copy positions as they are).
struct Placement {
    world: Mat4,
    flip: bool,
    identity: bool,
}

/// One triangle primitive, decoded: positions (xyz), UVs (uv), linear RGB colours (when it has
/// `COLOR_0`), vertex indices, vertex count and material.
struct PrimitiveData {
    pos: Vec<f64>,
    uvs: Vec<f64>,
    colors: Option<Vec<f64>>,
    indices: Vec<u32>,
    nv: usize,
    mat: u32,
}

/// What the node walk accumulates: the world-space mesh, one segment per node with geometry or
/// annotation, the rooms and objects annotated on nodes, and what was skipped or defaulted.
#[derive(Default)]
struct Baked {
    mesh: Mesh,
    segments: Vec<Segment>,
    node_rooms: BTreeMap<u32, Room>,
    node_objects: BTreeMap<u32, Object>,
    skipped_modes: usize,
    default_used: bool,
}

impl Baked {
    /// Walks the node tree depth first from `roots` (children in order), composing transforms,
    /// baking each node once (a node reached again is skipped with a warning).
    fn walk(
        doc: &gltf::Document,
        roots: &[usize],
        src: &Sources,
    ) -> std::result::Result<Self, String> {
        let nodes: Vec<gltf::Node> = doc.nodes().collect();
        let mut visited = vec![false; nodes.len()];
        let mut stack: Vec<(usize, Mat4)> =
            roots.iter().rev().map(|&i| (i, Mat4::IDENTITY)).collect();
        let mut baked = Baked::default();
        while let Some((ni, parent)) = stack.pop() {
            if visited[ni] {
                tracing::warn!(
                    "glTF node {ni} is reachable twice (a cycle or shared child); skipped"
                );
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
            baked.add_node(ni, node, world, src)?;
        }
        Ok(baked)
    }

    /// Bakes node `ni`'s mesh, if any, and records its segment when it has triangles or an
    /// annotation.
    fn add_node(
        &mut self,
        ni: usize,
        node: &gltf::Node,
        world: Mat4,
        src: &Sources,
    ) -> std::result::Result<(), String> {
        let info = parse_extras::<NodeExtras>(node.extras()).map(|e| e.simcore);
        let start = self.mesh.triangles.len() as u32;
        if let Some(gmesh) = node.mesh() {
            let place = Placement {
                world,
                flip: world.determinant() < 0.0,
                identity: world == Mat4::IDENTITY,
            };
            for prim in gmesh.primitives() {
                let what = || format!("mesh {} primitive {}", gmesh.index(), prim.index());
                self.add_primitive(&prim, &what, &place, src)?;
            }
        }
        let end = self.mesh.triangles.len() as u32;
        if end > start || info.is_some() {
            self.push_segment(ni, node, info, start..end);
        }
        Ok(())
    }

    /// Decodes one primitive and appends its triangles; non-triangle primitives and primitives
    /// without positions are skipped with a warning.
    fn add_primitive(
        &mut self,
        prim: &gltf::Primitive,
        what: &dyn Fn() -> String,
        place: &Placement,
        src: &Sources,
    ) -> std::result::Result<(), String> {
        if prim.mode() != gltf::mesh::Mode::Triangles {
            self.skipped_modes += 1;
            tracing::warn!(
                "{}: mode {:?} skipped (only triangles)",
                what(),
                prim.mode()
            );
            return Ok(());
        }
        let Some(pos_acc) = prim.get(&gltf::Semantic::Positions) else {
            tracing::warn!("{}: no POSITION attribute; skipped", what());
            return Ok(());
        };
        let pos = read_accessor(
            &pos_acc,
            src.buffers,
            gltf::accessor::Dimensions::Vec3,
            false,
        )
        .map_err(|e| format!("{}: POSITION {e}", what()))?;
        let nv = pos_acc.count();
        let mat = match prim.material().index() {
            Some(i) => i as u32,
            None => {
                self.default_used = true;
                src.default_index
            }
        };
        let set = src.uv_set.get(mat as usize).copied().unwrap_or(0);
        let uvs = read_uvs(prim, set, nv, src.buffers, what)?;
        let colors = read_colors(prim, nv, src.buffers, what)?;
        let indices = read_indices(prim, nv, src.buffers, what)?;
        if !indices.len().is_multiple_of(3) {
            tracing::warn!(
                "{}: {} indices is not a multiple of 3; the remainder is dropped",
                what(),
                indices.len()
            );
        }
        let data = PrimitiveData {
            pos,
            uvs,
            colors,
            indices,
            nv,
            mat,
        };
        self.append(&data, place, what)
    }

    /// Appends a decoded primitive's vertices (to world space) and triangles (winding flipped
    /// under mirroring). Once any primitive has colours the mesh has them for every vertex:
    /// white (no change to the material) for primitives without.
    fn append(
        &mut self,
        data: &PrimitiveData,
        place: &Placement,
        what: &dyn Fn() -> String,
    ) -> std::result::Result<(), String> {
        let mesh = &mut self.mesh;
        let base = mesh.positions.len();
        if base + data.nv > u32::MAX as usize {
            return Err("more than 2^32 vertices".to_string());
        }
        for (v, p) in data.pos.chunks_exact(3).enumerate() {
            let p = Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32);
            let w = if place.identity {
                p
            } else {
                place.world.transform_point3(p)
            };
            if !w.is_finite() {
                return Err(format!("{}: vertex {v} has a non-finite position", what()));
            }
            mesh.positions.push(w);
        }
        mesh.uvs.extend(
            data.uvs
                .chunks_exact(2)
                .map(|uv| [uv[0] as f32, uv[1] as f32]),
        );
        match &data.colors {
            Some(c) => {
                mesh.colors.resize(base, [1.0; 3]);
                mesh.colors.extend(
                    c.chunks_exact(3)
                        .map(|c| [c[0] as f32, c[1] as f32, c[2] as f32]),
                );
            }
            None if !mesh.colors.is_empty() => mesh.colors.resize(base + data.nv, [1.0; 3]),
            None => {}
        }
        let base = base as u32;
        for t in data.indices.chunks_exact(3) {
            let (a, b, c) = (base + t[0], base + t[1], base + t[2]);
            mesh.triangles
                .push(if place.flip { [a, c, b] } else { [a, b, c] });
            mesh.tri_material.push(data.mat);
        }
        Ok(())
    }

    /// Records node `ni`'s segment over `tris`, labelled (and its room / object kept) from its
    /// simcore annotation, else as structure.
    fn push_segment(
        &mut self,
        ni: usize,
        node: &gltf::Node,
        info: Option<NodeInfo>,
        tris: std::ops::Range<u32>,
    ) {
        let name = node
            .name()
            .map_or_else(|| format!("node{ni}"), str::to_string);
        let label = match info {
            Some(info) => {
                if let Some(r) = info.room {
                    self.node_rooms.insert(r.id, r);
                }
                if let Some(o) = info.object {
                    self.node_objects.insert(o.id, o);
                }
                info.label
            }
            None => SegmentLabel::Structure,
        };
        self.segments.push(Segment { name, label, tris });
    }
}

/// The primitive's UVs from its `TEXCOORD_<set>` (zeros without one), one pair per vertex.
fn read_uvs(
    prim: &gltf::Primitive,
    set: u32,
    nv: usize,
    buffers: &[Vec<u8>],
    what: &dyn Fn() -> String,
) -> std::result::Result<Vec<f64>, String> {
    match prim.get(&gltf::Semantic::TexCoords(set)) {
        Some(acc) => {
            let uv = read_accessor(&acc, buffers, gltf::accessor::Dimensions::Vec2, false)
                .map_err(|e| format!("{}: TEXCOORD_{set} {e}", what()))?;
            if acc.count() != nv {
                return Err(format!(
                    "{}: TEXCOORD_{set} has {} elements for {nv} vertices",
                    what(),
                    acc.count()
                ));
            }
            Ok(uv)
        }
        None => Ok(vec![0.0; nv * 2]),
    }
}

/// The primitive's `COLOR_0` as linear RGB triples (alpha dropped), or `None` without one.
/// The spec allows float, normalized u8 and normalized u16, RGB or RGBA; integers without the
/// `normalized` flag (a writer's slip) are read as normalized all the same.
fn read_colors(
    prim: &gltf::Primitive,
    nv: usize,
    buffers: &[Vec<u8>],
    what: &dyn Fn() -> String,
) -> std::result::Result<Option<Vec<f64>>, String> {
    use gltf::accessor::{DataType as D, Dimensions};
    let Some(acc) = prim.get(&gltf::Semantic::Colors(0)) else {
        return Ok(None);
    };
    let n = match acc.dimensions() {
        Dimensions::Vec3 => 3,
        Dimensions::Vec4 => 4,
        other => {
            return Err(format!(
                "{}: COLOR_0 has type {other:?}, expected Vec3 or Vec4",
                what()
            ));
        }
    };
    let scale = match (acc.data_type(), acc.normalized()) {
        (D::F32, _) | (D::U8 | D::U16, true) => 1.0,
        (D::U8, false) => 1.0 / 255.0,
        (D::U16, false) => 1.0 / 65535.0,
        (other, _) => {
            return Err(format!(
                "{}: COLOR_0 holds {other:?}, expected F32, U8 or U16",
                what()
            ));
        }
    };
    let raw = read_accessor(&acc, buffers, acc.dimensions(), false)
        .map_err(|e| format!("{}: COLOR_0 {e}", what()))?;
    if acc.count() != nv {
        return Err(format!(
            "{}: COLOR_0 has {} elements for {nv} vertices",
            what(),
            acc.count()
        ));
    }
    let mut out = Vec::with_capacity(nv * 3);
    for (v, c) in raw.chunks_exact(n).enumerate() {
        let rgb = [c[0] * scale, c[1] * scale, c[2] * scale];
        if !rgb.iter().all(|x| x.is_finite()) {
            return Err(format!("{}: vertex {v} has a non-finite colour", what()));
        }
        out.extend_from_slice(&rgb);
    }
    Ok(Some(out))
}

/// The primitive's vertex indices, each checked against its `nv` vertices (`0..nv` when it has
/// no index accessor).
fn read_indices(
    prim: &gltf::Primitive,
    nv: usize,
    buffers: &[Vec<u8>],
    what: &dyn Fn() -> String,
) -> std::result::Result<Vec<u32>, String> {
    match prim.indices() {
        Some(acc) => {
            let raw = read_accessor(&acc, buffers, gltf::accessor::Dimensions::Scalar, true)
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
            Ok(out)
        }
        None => Ok((0..nv as u32).collect()),
    }
}
