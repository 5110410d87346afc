//! Small hand-built scenes for tests, examples and benchmarks that must not depend on the
//! procedural generator: two rooms joined by a doorway, with one box obstacle.

use glam::Vec3;

use crate::scene::{Material, Mesh, Object, Room, Scene, Segment, SegmentLabel, Texture};

/// Emits an axis-aligned box `[lo, hi]` with outward-facing, counter-clockwise faces.
pub fn push_box(mesh: &mut Mesh, lo: Vec3, hi: Vec3, material: u32) {
    let c = |x: bool, y: bool, z: bool| {
        Vec3::new(
            if x { hi.x } else { lo.x },
            if y { hi.y } else { lo.y },
            if z { hi.z } else { lo.z },
        )
    };
    // Each face as four corners, counter-clockwise seen from outside.
    let faces = [
        [
            c(false, false, true),
            c(true, false, true),
            c(true, true, true),
            c(false, true, true),
        ], // +Z
        [
            c(true, false, false),
            c(false, false, false),
            c(false, true, false),
            c(true, true, false),
        ], // -Z
        [
            c(true, false, true),
            c(true, false, false),
            c(true, true, false),
            c(true, true, true),
        ], // +X
        [
            c(false, false, false),
            c(false, false, true),
            c(false, true, true),
            c(false, true, false),
        ], // -X
        [
            c(false, true, true),
            c(true, true, true),
            c(true, true, false),
            c(false, true, false),
        ], // +Y
        [
            c(false, false, false),
            c(true, false, false),
            c(true, false, true),
            c(false, false, true),
        ], // -Y
    ];
    for f in faces {
        push_quad(mesh, f, material);
    }
}

/// Emits a planar quad (corners counter-clockwise seen from its front) as two triangles, with
/// UVs from the quad's own edge lengths (one repeat per metre).
pub fn push_quad(mesh: &mut Mesh, q: [Vec3; 4], material: u32) {
    let (w, h) = ((q[1] - q[0]).length(), (q[3] - q[0]).length());
    let uv = [[0.0, h], [w, h], [w, 0.0], [0.0, 0.0]];
    mesh.push_triangle([q[0], q[1], q[2]], [uv[0], uv[1], uv[2]], material);
    mesh.push_triangle([q[0], q[2], q[3]], [uv[0], uv[2], uv[3]], material);
}

/// Two 4 m × 4 m rooms side by side along +X (x ∈ [0, 8], z ∈ [0, 4]), split by a wall at
/// x = 4 with a 1 m doorway at z ∈ [1.5, 2.5], and a 0.6 m box in the second room.
pub fn two_rooms() -> Scene {
    let (h, t) = (2.5_f32, 0.05_f32);
    let checker = Texture {
        width: 4,
        height: 4,
        pixels: (0..16)
            .map(|i| {
                if (i % 4 + i / 4) % 2 == 0 {
                    [200, 190, 170]
                } else {
                    [120, 100, 80]
                }
            })
            .collect(),
    };
    let materials = vec![
        Material {
            name: "floor".into(),
            base_color: [1.0; 3],
            texture: Some(0),
            double_sided: false,
        },
        Material {
            name: "wall".into(),
            base_color: [0.8, 0.8, 0.75],
            texture: None,
            double_sided: false,
        },
        Material {
            name: "box".into(),
            base_color: [0.8, 0.1, 0.1],
            texture: None,
            double_sided: false,
        },
    ];
    let mut mesh = Mesh::default();
    // Floors of both rooms, then ceilings (facing down).
    for x0 in [0.0_f32, 4.0] {
        let (a, b) = (x0, x0 + 4.0);
        push_quad(
            &mut mesh,
            [
                Vec3::new(a, 0.0, 4.0),
                Vec3::new(b, 0.0, 4.0),
                Vec3::new(b, 0.0, 0.0),
                Vec3::new(a, 0.0, 0.0),
            ],
            0,
        );
        push_quad(
            &mut mesh,
            [
                Vec3::new(a, h, 0.0),
                Vec3::new(b, h, 0.0),
                Vec3::new(b, h, 4.0),
                Vec3::new(a, h, 4.0),
            ],
            1,
        );
    }
    let rooms_end = mesh.triangles.len() as u32;
    // Outer walls and the dividing wall with its doorway.
    push_box(
        &mut mesh,
        Vec3::new(-t, 0.0, -t),
        Vec3::new(8.0 + t, h, t),
        1,
    );
    push_box(
        &mut mesh,
        Vec3::new(-t, 0.0, 4.0 - t),
        Vec3::new(8.0 + t, h, 4.0 + t),
        1,
    );
    push_box(
        &mut mesh,
        Vec3::new(-t, 0.0, -t),
        Vec3::new(t, h, 4.0 + t),
        1,
    );
    push_box(
        &mut mesh,
        Vec3::new(8.0 - t, 0.0, -t),
        Vec3::new(8.0 + t, h, 4.0 + t),
        1,
    );
    push_box(
        &mut mesh,
        Vec3::new(4.0 - t, 0.0, 0.0),
        Vec3::new(4.0 + t, h, 1.5),
        1,
    );
    push_box(
        &mut mesh,
        Vec3::new(4.0 - t, 0.0, 2.5),
        Vec3::new(4.0 + t, h, 4.0),
        1,
    );
    push_box(
        &mut mesh,
        Vec3::new(4.0 - t, 2.1, 1.5),
        Vec3::new(4.0 + t, h, 2.5),
        1,
    );
    let walls_end = mesh.triangles.len() as u32;
    let (blo, bhi) = (Vec3::new(6.0, 0.0, 1.0), Vec3::new(6.6, 0.8, 1.6));
    push_box(&mut mesh, blo, bhi, 2);
    let end = mesh.triangles.len() as u32;
    let rect = |a: f32, b: f32| vec![[a, 0.0], [b, 0.0], [b, 4.0], [a, 4.0]];
    let mut scene = Scene {
        id: "fixture/two_rooms".into(),
        mesh,
        materials,
        textures: vec![checker],
        segments: vec![],
        rooms: vec![
            Room {
                id: 0,
                room_type: "kitchen".into(),
                footprint: rect(0.0, 4.0),
                floor_y: 0.0,
            },
            Room {
                id: 1,
                room_type: "bedroom".into(),
                footprint: rect(4.0, 8.0),
                floor_y: 0.0,
            },
        ],
        objects: vec![Object {
            id: 0,
            category: "cabinet".into(),
            color: "red".into(),
            room: Some(1),
            aabb_min: blo,
            aabb_max: bhi,
        }],
    };
    let labels = [
        (SegmentLabel::Room(0), 0..rooms_end),
        (SegmentLabel::Structure, rooms_end..walls_end),
        (SegmentLabel::Object(0), walls_end..end),
    ];
    scene.segments = labels
        .into_iter()
        .map(|(label, tris)| Segment {
            name: scene.segment_name(&label),
            label,
            tris,
        })
        .collect();
    scene
}

/// `scene` as a Matterport3D-style binary glTF: rotated into a Z-up frame (the inverse of
/// habitat's load rotation, so habitat — and simcore's `frame.rs` — bring it back exactly) and
/// without simcore's format marker or annotations, as a foreign scan would be.
pub fn habitat_style_glb(scene: &Scene) -> Vec<u8> {
    let mut z_up = scene.clone();
    for p in &mut z_up.mesh.positions {
        // Inverse of (x, y, z) → (x, z, −y).
        *p = Vec3::new(p.x, -p.z, p.y);
    }
    z_up.rooms.clear();
    z_up.objects.clear();
    // Scans carry no semantic node or material names either.
    for (i, s) in z_up.segments.iter_mut().enumerate() {
        s.label = SegmentLabel::Structure;
        s.name = format!("mesh{i}");
    }
    for (i, m) in z_up.materials.iter_mut().enumerate() {
        m.name = format!("material{i}");
    }
    crate::scene_io::to_plain_glb_bytes(&z_up)
}

#[cfg(test)]
mod tests {
    #[test]
    fn two_rooms_is_valid() {
        super::two_rooms().validate().unwrap();
    }
}
