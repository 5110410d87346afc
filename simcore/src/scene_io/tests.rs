//! Tests of scene files: glTF round trips (exact), the exported structure, foreign and broken
//! files (errors naming the file, never panics), then the `load_scene` / `save_scene` dispatch
//! and atomic writes. `sample_scene` and `foreign_nested_gltf` are fixtures for both.

use std::fs;
use std::path::Path;

use glam::Vec3;

use super::common::{base64_decode, base64_encode};
use super::gltf_export::{build_document, glb_container};
use super::*;
use crate::scene::{Material, Mesh, Object, Room, Segment, SegmentLabel, Texture};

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
fn sample_scene() -> Scene {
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
fn foreign_nested_gltf(mirror: bool) -> Vec<u8> {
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
    let back = import_gltf(&write(dir.path(), "scan.glb", &glb_container(&root, &bin))).unwrap();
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
    let mirrored = import_gltf(&write(dir.path(), "b.gltf", &foreign_nested_gltf(true))).unwrap();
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
            v["meshes"] =
                serde_json::json!([{"primitives": [{"attributes": {"POSITION": 0}, "mode": 1}]}]);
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

// ---------------------------------------------------------------------------------------------
// load_scene / save_scene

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
    let bytes = foreign_nested_gltf(false);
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

// ---------------------------------------------------------------------------------------------
// Vertex colours

/// A GLB container around a JSON document and its binary buffer (padded as the spec asks).
fn glb(json: &serde_json::Value, bin: &[u8]) -> Vec<u8> {
    let mut json = serde_json::to_vec(json).unwrap();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let mut bin = bin.to_vec();
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let mut out = b"glTF".to_vec();
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&((28 + json.len() + bin.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}

/// How a scan writer may store `COLOR_0`.
#[derive(Clone, Copy, Debug)]
enum ColorStore {
    F32Rgb,
    U8RgbaNormalized,
    U16RgbNormalized,
    /// u8 without the `normalized` flag the spec asks for (read as normalized all the same).
    U8RgbPlain,
}

impl ColorStore {
    const ALL: [ColorStore; 4] = [
        ColorStore::F32Rgb,
        ColorStore::U8RgbaNormalized,
        ColorStore::U16RgbNormalized,
        ColorStore::U8RgbPlain,
    ];

    /// The bytes of one colour (components in 0..1) and the accessor fields.
    fn encode(self, rgb: [f32; 3], out: &mut Vec<u8>) -> (u32, &'static str, bool) {
        match self {
            ColorStore::F32Rgb => {
                rgb.iter()
                    .for_each(|c| out.extend_from_slice(&c.to_le_bytes()));
                (5126, "VEC3", false)
            }
            ColorStore::U8RgbaNormalized => {
                out.extend(rgb.map(|c| (c * 255.0).round() as u8));
                out.push(77); // alpha, dropped
                (5121, "VEC4", true)
            }
            ColorStore::U16RgbNormalized => {
                for c in rgb {
                    out.extend_from_slice(&((c * 65535.0).round() as u16).to_le_bytes());
                }
                out.extend_from_slice(&[0, 0]); // keeps each element 4-byte aligned
                (5123, "VEC3", true)
            }
            ColorStore::U8RgbPlain => {
                out.extend(rgb.map(|c| (c * 255.0).round() as u8));
                out.push(0); // padding to a 4-byte stride
                (5121, "VEC3", false)
            }
        }
    }

    /// Bytes per stored element (a multiple of 4, as vertex attributes need).
    fn stride(self) -> usize {
        match self {
            ColorStore::F32Rgb => 12,
            ColorStore::U16RgbNormalized => 8,
            ColorStore::U8RgbaNormalized | ColorStore::U8RgbPlain => 4,
        }
    }
}

/// A foreign scan-like GLB: a 40 m × 40 m floor quad at y = 0 (indexed, 4 vertices) whose
/// vertices are all `rgb`, under a white double-sided material with base colour `factor`.
fn colored_floor_glb(store: ColorStore, rgb: [f32; 3], factor: [f32; 3]) -> Vec<u8> {
    let mut bin = Vec::new();
    for p in [
        [-20.0f32, 0.0, -20.0],
        [-20.0, 0.0, 20.0],
        [20.0, 0.0, 20.0],
        [20.0, 0.0, -20.0],
    ] {
        p.iter()
            .for_each(|c| bin.extend_from_slice(&c.to_le_bytes()));
    }
    for i in [0u16, 1, 2, 0, 2, 3] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    let colors_at = bin.len();
    let mut fields = (0, "", false);
    for _ in 0..4 {
        fields = store.encode(rgb, &mut bin);
    }
    let (component, ty, normalized) = fields;
    let json = serde_json::json!({
        "asset": {"version": "2.0", "generator": "trimesh"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "geometry_0", "mesh": 0}],
        "meshes": [{"primitives": [
            {"attributes": {"POSITION": 0, "COLOR_0": 2}, "indices": 1, "material": 0}
        ]}],
        "materials": [{"doubleSided": true, "pbrMetallicRoughness":
            {"baseColorFactor": [factor[0], factor[1], factor[2], 1.0]}}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
             "min": [-20.0, 0.0, -20.0], "max": [20.0, 0.0, 20.0]},
            {"bufferView": 1, "componentType": 5123, "count": 6, "type": "SCALAR"},
            {"bufferView": 2, "componentType": component, "count": 4, "type": ty,
             "normalized": normalized}
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 48},
            {"buffer": 0, "byteOffset": 48, "byteLength": 12},
            {"buffer": 0, "byteOffset": colors_at, "byteLength": bin.len() - colors_at,
             "byteStride": store.stride()}
        ],
        "buffers": [{"byteLength": bin.len()}]
    });
    glb(&json, &bin)
}

#[test]
fn color_0_is_read_in_every_stored_form_and_renders() {
    use crate::render::{CameraConfig, Renderer};
    let dir = tempfile::tempdir().unwrap();
    let red = [0.8, 0.02, 0.0];
    // Looking ahead from 1.25 m: the lower half of the image is floor.
    let pose = crate::Pose::new(Vec3::ZERO, 0.3);
    let cam = CameraConfig::default();
    for store in ColorStore::ALL {
        let path = write(
            dir.path(),
            &format!("{store:?}.glb"),
            &colored_floor_glb(store, red, [1.0; 3]),
        );
        let s = load_scene(&path).unwrap();
        assert_eq!(s.mesh.colors.len(), 4, "{store:?}");
        for c in &s.mesh.colors {
            for k in 0..3 {
                // Integers quantise: 1/255 is the coarsest step.
                assert!((c[k] - red[k]).abs() <= 0.5 / 255.0, "{store:?}: {c:?}");
            }
        }
        let f = Renderer::new(&s).render(&pose, &cam);
        let bottom = &f.rgb[f.rgb.len() * 3 / 4..];
        for px in bottom.chunks_exact(3) {
            assert!(
                px[0] > 4 * px[1] && px[2] == 0,
                "{store:?}: floor pixel {px:?} is not red"
            );
        }
    }
}

#[test]
fn color_0_multiplies_the_base_colour_factor() {
    use crate::render::{CameraConfig, Renderer};
    let dir = tempfile::tempdir().unwrap();
    let pose = crate::Pose::new(Vec3::ZERO, 0.3);
    let cam = CameraConfig::default();
    let render = |rgb, factor, name: &str| {
        let p = write(
            dir.path(),
            name,
            &colored_floor_glb(ColorStore::F32Rgb, rgb, factor),
        );
        Renderer::new(&load_scene(&p).unwrap()).render(&pose, &cam)
    };
    // factor × COLOR_0 is the same albedo whichever of the two carries the colour.
    let a = render([0.5, 0.25, 1.0], [1.0; 3], "a.glb");
    let b = render([1.0; 3], [0.5, 0.25, 1.0], "b.glb");
    let c = render([0.5, 0.5, 0.5], [1.0, 0.5, 2.0], "c.glb");
    assert_eq!(a, b);
    assert_eq!(a, c);
}

#[test]
fn color_0_round_trips_and_mixes_with_uncoloured_primitives() {
    let dir = tempfile::tempdir().unwrap();
    let mut scene = sample_scene();
    scene.mesh.colors = (0..scene.mesh.positions.len())
        .map(|i| [(i % 7) as f32 / 6.0, 0.25, 1.0 - (i % 3) as f32 / 2.0])
        .collect();
    scene.validate().unwrap();
    for name in ["c.glb", "c.gltf"] {
        let path = dir.path().join(name);
        save_scene(&scene, &path).unwrap();
        assert_eq!(load_scene(&path).unwrap(), scene, "{name}");
    }
    // Without colours nothing is written (files stay as they were).
    let plain = to_glb_bytes(&sample_scene());
    let g = gltf::Gltf::from_slice(&plain).unwrap();
    assert!(
        g.document
            .meshes()
            .flat_map(|m| m.primitives())
            .all(|p| p.get(&gltf::Semantic::Colors(0)).is_none())
    );

    // A foreign file with COLOR_0 on its first primitive only: the other's vertices are white.
    let mut v: serde_json::Value = serde_json::from_slice(&foreign_nested_gltf(false)).unwrap();
    let uri = v["buffers"][0]["uri"].as_str().unwrap().to_string();
    let mut bin = base64_decode(uri.split_once(',').unwrap().1).unwrap();
    bin.resize(44, 0);
    for c in [255u8, 0, 0, 255, 0, 255, 0, 255, 0, 0, 255, 255] {
        bin.push(c);
    }
    v["bufferViews"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!({"buffer": 0, "byteOffset": 44, "byteLength": 12}));
    v["accessors"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!(
            {"bufferView": 2, "componentType": 5121, "normalized": true, "count": 3, "type": "VEC4"}
        ));
    v["meshes"][1]["primitives"][0]["attributes"]["COLOR_0"] = 2.into();
    v["buffers"][0] = serde_json::json!({"byteLength": bin.len(),
        "uri": format!("data:application/octet-stream;base64,{}", base64_encode(&bin))});
    let s = import_gltf(&write(
        dir.path(),
        "mixed.gltf",
        &serde_json::to_vec(&v).unwrap(),
    ))
    .unwrap();
    // Triangle 0 (node room_mesh) has no colours, triangle 1 (the unnamed node) has.
    assert_eq!(s.mesh.colors.len(), s.mesh.positions.len());
    let of = |t: usize| s.mesh.triangles[t].map(|v| s.mesh.colors[v as usize]);
    assert_eq!(of(0), [[1.0; 3]; 3]);
    assert_eq!(of(1), [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);

    // A colour accessor of the wrong shape is an error naming it.
    v["accessors"][2]["type"] = "VEC2".into();
    let p = write(dir.path(), "vec2.gltf", &serde_json::to_vec(&v).unwrap());
    assert_bad(&p, "COLOR_0");
}

/// A scene names its side files (buffers, images, material libraries) relative to itself; one
/// that points outside its folder, at a device, or through `../` is refused by name, while a
/// sibling file (also through `./` or a subfolder) still loads.
#[test]
fn side_files_are_confined_to_the_scenes_folder() {
    let root = tempfile::tempdir().unwrap();
    let scene_dir = root.path().join("scene");
    std::fs::create_dir_all(scene_dir.join("bin")).unwrap();
    // The data the foreign test file carries inline, as a sibling file and one level up.
    let v: serde_json::Value = serde_json::from_slice(&foreign_nested_gltf(false)).unwrap();
    let uri = v["buffers"][0]["uri"].as_str().unwrap();
    let bin = base64_decode(uri.split_once(";base64,").unwrap().1).unwrap();
    std::fs::write(scene_dir.join("bin/mesh.bin"), &bin).unwrap();
    std::fs::write(root.path().join("outside.bin"), &bin).unwrap();
    let with_uri = |name: &str, uri: &str| {
        let mut v = v.clone();
        v["buffers"][0]["uri"] = uri.into();
        write(&scene_dir, name, &serde_json::to_vec(&v).unwrap())
    };
    for (name, uri) in [
        ("ok.gltf", "bin/mesh.bin"),
        ("dot.gltf", "./bin/../bin/mesh.bin"),
    ] {
        let s = import_gltf(&with_uri(name, uri)).unwrap();
        let inline = import_gltf(&write(
            &scene_dir,
            "inline.gltf",
            &foreign_nested_gltf(false),
        ));
        assert_eq!(s.mesh.positions, inline.unwrap().mesh.positions, "{uri}");
    }
    let outside = root.path().join("outside.bin");
    let file_uri = format!("file://{}", outside.display());
    for (name, uri, needle) in [
        ("up.gltf", "../outside.bin", "outside the scene's folder"),
        ("abs.gltf", file_uri.as_str(), "outside the scene's folder"),
        (
            "passwd.gltf",
            "file:///etc/passwd",
            "outside the scene's folder",
        ),
        (
            "zero.gltf",
            "file:///dev/zero",
            "outside the scene's folder",
        ),
        ("dir.gltf", "bin", "not a regular file"),
    ] {
        assert_bad(&with_uri(name, uri), needle);
    }
    // OBJ: a texture outside the folder is refused; the material library's is only skipped.
    std::fs::write(root.path().join("outside.png"), b"not even a png").unwrap();
    std::fs::write(
        scene_dir.join("m.mtl"),
        "newmtl wall\nKd 1 1 1\nmap_Kd ../outside.png\n",
    )
    .unwrap();
    let obj = write(
        &scene_dir,
        "room.obj",
        b"mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 0 1\nusemtl wall\nf 1 2 3\n",
    );
    let err = crate::scene_io::import_obj(&obj).unwrap_err().to_string();
    assert!(
        err.contains("outside the scene's folder") && err.contains("room.obj"),
        "{err}"
    );
}
