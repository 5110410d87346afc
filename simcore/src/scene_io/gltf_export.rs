//! glTF 2.0 export: a [`Scene`] as a glTF document with one node per [`Segment`] (named after
//! it, its label and annotation in the node `extras`), one primitive per run of same-material
//! triangles, u32 indices, `POSITION`, `TEXCOORD_0` and (for meshes with vertex colours) float
//! RGB `COLOR_0`, and materials with embedded PNG
//! textures. The glTF scene's `extras` carry the scene id and the complete room / object lists
//! under a format marker (`"simcore": 1`), so importing a file written here reproduces the scene
//! exactly (given vertices in first-use order per primitive, which
//! [`Mesh::push_triangle`](crate::scene::Mesh::push_triangle) produces).
//!
//! Only bytes are made here; [`export_glb`](super::export_glb) and
//! [`export_gltf`](super::export_gltf) write them (atomically).

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::Cursor;

use glam::Vec3;

use gltf::json as gj;
use gltf::json::validation::{Checked, USize64};

use super::common::{
    AssetExtras, CHUNK_BIN, CHUNK_JSON, FORMAT_VERSION, GLB_MAGIC, NodeExtras, NodeInfo,
    SceneExtras, base64_encode, raw,
};
use crate::scene::{Mesh, Scene, Segment, SegmentLabel, Texture};

/// Accumulates the binary buffer: positions, uvs, indices and colours (when the mesh has them)
/// in their own buffer views, then images.
#[derive(Default)]
struct BinBuilder {
    positions: Vec<u8>,
    uvs: Vec<u8>,
    indices: Vec<u8>,
    colors: Vec<u8>,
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

// Views are numbered 0 positions, 1 uvs, 2 indices, 3 colours (only for meshes with colours);
// images follow. Empty views are dropped at the end (they can only be empty when there are no
// triangles, hence no accessors, or, for colours, when the mesh has none).
const POS_VIEW: u32 = 0;
const UV_VIEW: u32 = 1;
const IDX_VIEW: u32 = 2;
const COLOR_VIEW: u32 = 3;

/// Builds the glTF document and its binary buffer (the buffer's `uri` is left unset).
pub(super) fn build_document(scene: &Scene) -> (gj::Root, Vec<u8>) {
    let mut root = new_root();
    let segments = export_segments(scene);
    let mut geometry = Geometry::new(scene.mesh.positions.len());
    let mut scene_nodes = Vec::new();
    for seg in segments.iter() {
        let primitives = geometry.segment_primitives(&mut root, &scene.mesh, seg);
        scene_nodes.push(push_segment_node(&mut root, scene, seg, primitives));
    }
    push_materials(&mut root, scene);
    let buffer = lay_out_buffer(&mut root, &geometry.bin, scene);
    push_scene(&mut root, scene, scene_nodes);
    (root, buffer)
}

/// An empty document whose asset names simcore as generator and carries the format version.
fn new_root() -> gj::Root {
    gj::Root {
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
    }
}

/// The segments to write: the scene's, or one `structure` segment over every triangle when it
/// has none.
fn export_segments(scene: &Scene) -> Cow<'_, [Segment]> {
    if scene.segments.is_empty() {
        Cow::Owned(vec![Segment {
            name: scene.segment_name(&SegmentLabel::Structure),
            label: SegmentLabel::Structure,
            tris: 0..scene.mesh.triangles.len() as u32,
        }])
    } else {
        Cow::Borrowed(&scene.segments)
    }
}

/// Where one run's data went in the geometry views, how much of it there is, and its bounds.
struct RunSpans {
    pos_start: usize,
    uv_start: usize,
    idx_start: usize,
    /// Where the run's colours start, when the mesh has colours.
    color_start: Option<usize>,
    vertices: usize,
    indices: usize,
    lo: Vec3,
    hi: Vec3,
}

/// The geometry being written, and per scene vertex its index in the current run
/// (`u32::MAX`: not used by the run yet).
struct Geometry {
    bin: BinBuilder,
    slot: Vec<u32>,
}

impl Geometry {
    /// Empty buffers for a mesh of `vertices` vertices.
    fn new(vertices: usize) -> Self {
        Self {
            bin: BinBuilder::default(),
            slot: vec![u32::MAX; vertices],
        }
    }

    /// The segment's primitives, one per run of same-material triangles, their data appended
    /// to the buffers and their accessors to `root`.
    fn segment_primitives(
        &mut self,
        root: &mut gj::Root,
        m: &Mesh,
        seg: &Segment,
    ) -> Vec<gj::mesh::Primitive> {
        let end = (seg.tris.end as usize).min(m.triangles.len());
        let mut t = (seg.tris.start as usize).min(end);
        let mut primitives = Vec::new();
        while t < end {
            let mat = m.tri_material.get(t).copied().unwrap_or(0);
            let mut e = t + 1;
            while e < end && m.tri_material.get(e).copied().unwrap_or(0) == mat {
                e += 1;
            }
            let run = self.write_run(m, t, e);
            primitives.push(run_primitive(root, &run, mat));
            t = e;
        }
        primitives
    }

    /// Writes the indices of triangles `t..e` (their vertices renumbered in first-use order),
    /// then those vertices' positions and UVs; says where they went.
    fn write_run(&mut self, m: &Mesh, t: usize, e: usize) -> RunSpans {
        let idx_start = self.bin.indices.len();
        let used = self.remap(&m.triangles[t..e]);
        let pos_start = self.bin.positions.len();
        let uv_start = self.bin.uvs.len();
        let color_start = (!m.colors.is_empty()).then_some(self.bin.colors.len());
        let (lo, hi) = self.write_vertices(m, &used);
        RunSpans {
            pos_start,
            uv_start,
            idx_start,
            color_start,
            vertices: used.len(),
            indices: (e - t) * 3,
            lo,
            hi,
        }
    }

    /// Appends the triangles' run-local indices and returns the scene vertices they use, in
    /// first-use order.
    fn remap(&mut self, triangles: &[[u32; 3]]) -> Vec<u32> {
        // Remap the run's vertices in first-use order.
        let mut used: Vec<u32> = Vec::new();
        for tri in triangles {
            for &v in tri {
                let local = match self.slot.get_mut(v as usize) {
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
                self.bin.indices.extend_from_slice(&local.to_le_bytes());
            }
        }
        used
    }

    /// Appends the positions, UVs and colours (if any) of the `used` vertices, resets their slots and returns
    /// their bounding box.
    fn write_vertices(&mut self, m: &Mesh, used: &[u32]) -> (Vec3, Vec3) {
        let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
        for &v in used {
            let p = m.positions.get(v as usize).copied().unwrap_or(Vec3::ZERO);
            let uv = m.uvs.get(v as usize).copied().unwrap_or([0.0; 2]);
            lo = lo.min(p);
            hi = hi.max(p);
            for c in p.to_array() {
                self.bin.positions.extend_from_slice(&c.to_le_bytes());
            }
            for c in uv {
                self.bin.uvs.extend_from_slice(&c.to_le_bytes());
            }
            if !m.colors.is_empty() {
                let rgb = m.colors.get(v as usize).copied().unwrap_or([1.0; 3]);
                for c in rgb {
                    self.bin.colors.extend_from_slice(&c.to_le_bytes());
                }
            }
            if let Some(s) = self.slot.get_mut(v as usize) {
                *s = u32::MAX;
            }
        }
        (lo, hi)
    }
}

/// A vector as a JSON array (non-finite components as `null`).
fn vec3_json(v: Vec3) -> gj::Value {
    gj::Value::Array(
        v.to_array()
            .iter()
            .map(|&c| {
                serde_json::Number::from_f64(c as f64).map_or(gj::Value::Null, gj::Value::Number)
            })
            .collect(),
    )
}

/// Pushes the run's position, UV, index and colour accessors and returns its triangle
/// primitive.
fn run_primitive(root: &mut gj::Root, run: &RunSpans, mat: u32) -> gj::mesh::Primitive {
    use gj::accessor::{ComponentType, Type};
    let pos_acc = root.push(accessor(
        POS_VIEW,
        run.pos_start,
        run.vertices,
        Type::Vec3,
        ComponentType::F32,
        Some((vec3_json(run.lo), vec3_json(run.hi))),
    ));
    let uv_acc = root.push(accessor(
        UV_VIEW,
        run.uv_start,
        run.vertices,
        Type::Vec2,
        ComponentType::F32,
        None,
    ));
    let idx_acc = root.push(accessor(
        IDX_VIEW,
        run.idx_start,
        run.indices,
        Type::Scalar,
        ComponentType::U32,
        None,
    ));
    let mut attributes = BTreeMap::new();
    attributes.insert(Checked::Valid(gj::mesh::Semantic::Positions), pos_acc);
    attributes.insert(Checked::Valid(gj::mesh::Semantic::TexCoords(0)), uv_acc);
    if let Some(start) = run.color_start {
        let color_acc = root.push(accessor(
            COLOR_VIEW,
            start,
            run.vertices,
            Type::Vec3,
            ComponentType::F32,
            None,
        ));
        attributes.insert(Checked::Valid(gj::mesh::Semantic::Colors(0)), color_acc);
    }
    gj::mesh::Primitive {
        attributes,
        extensions: None,
        extras: None,
        indices: Some(idx_acc),
        material: Some(gj::Index::new(mat)),
        mode: Checked::Valid(gj::mesh::Mode::Triangles),
        targets: None,
    }
}

/// Pushes the segment's node (and its mesh, when it has primitives), annotated with its label
/// and room or object in the node `extras`.
fn push_segment_node(
    root: &mut gj::Root,
    scene: &Scene,
    seg: &Segment,
    primitives: Vec<gj::mesh::Primitive>,
) -> gj::Index<gj::Node> {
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
    root.push(gj::Node {
        mesh,
        name: Some(seg.name.clone()),
        extras: raw(&NodeExtras { simcore: info }),
        ..Default::default()
    })
}

/// Pushes the texture sampler (when there are textures) and every material.
fn push_materials(root: &mut gj::Root, scene: &Scene) {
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
}

/// The binary buffer being laid out and its views.
#[derive(Default)]
struct BufferLayout {
    buffer: Vec<u8>,
    views: Vec<gj::buffer::View>,
}

impl BufferLayout {
    /// Appends `data` at the next 4-byte boundary as a new view; returns the view's index.
    fn view(
        &mut self,
        data: &[u8],
        stride: Option<usize>,
        target: Option<gj::buffer::Target>,
    ) -> u32 {
        pad4(&mut self.buffer, 0);
        let offset = self.buffer.len();
        self.buffer.extend_from_slice(data);
        self.views.push(gj::buffer::View {
            buffer: gj::Index::new(0),
            byte_length: USize64::from(data.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: stride.map(gj::buffer::Stride),
            name: None,
            target: target.map(Checked::Valid),
            extensions: None,
            extras: None,
        });
        self.views.len() as u32 - 1
    }
}

/// Lays out the buffer (geometry views, then one view per PNG, with its image and texture),
/// sets the document's views and buffer, and returns the buffer.
fn lay_out_buffer(root: &mut gj::Root, bin: &BinBuilder, scene: &Scene) -> Vec<u8> {
    let mut layout = BufferLayout::default();
    if !bin.indices.is_empty() {
        layout.view(
            &bin.positions,
            Some(12),
            Some(gj::buffer::Target::ArrayBuffer),
        );
        layout.view(&bin.uvs, Some(8), Some(gj::buffer::Target::ArrayBuffer));
        layout.view(
            &bin.indices,
            None,
            Some(gj::buffer::Target::ElementArrayBuffer),
        );
        if !bin.colors.is_empty() {
            layout.view(&bin.colors, Some(12), Some(gj::buffer::Target::ArrayBuffer));
        }
    }
    for (i, tex) in scene.textures.iter().enumerate() {
        let png = encode_png(tex);
        let view = layout.view(&png, None, None);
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
    let BufferLayout { mut buffer, views } = layout;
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
    buffer
}

/// Pushes the glTF scene of `scene_nodes`, its `extras` carrying the scene id and the complete
/// room and object lists, and makes it the default scene.
fn push_scene(root: &mut gj::Root, scene: &Scene, scene_nodes: Vec<gj::Index<gj::Node>>) {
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

/// The scene as a GLB without simcore's format marker and annotations (no `extras` anywhere),
/// as another tool would write it: what fixtures of foreign files are made from.
pub fn to_plain_glb_bytes(scene: &Scene) -> Vec<u8> {
    let (mut root, bin) = build_document(scene);
    root.asset.extras = None;
    root.scenes.iter_mut().for_each(|s| s.extras = None);
    root.nodes.iter_mut().for_each(|n| n.extras = None);
    glb_container(&root, &bin)
}

/// Packs a document and its binary buffer into a GLB container (chunks padded to 4 bytes).
pub(super) fn glb_container(root: &gj::Root, bin: &[u8]) -> Vec<u8> {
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
