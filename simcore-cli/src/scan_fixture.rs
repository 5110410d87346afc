//! A deterministic stand-in for a real scan (`simcore make-scan-fixture`), for benchmarking on
//! real-size meshes without real scans: a generated apartment (floors, walls, ceilings,
//! furniture) with every triangle split until the mesh has at least the asked-for triangle
//! count, its vertices welded and jittered by a few millimetres, and its appearance baked into
//! per-vertex colours (`COLOR_0`) under one white double-sided material, without textures or
//! annotations — the way trimesh / Open3D exports of reconstructed scans look.
//!
//! Everything follows from the apartment index and the settings: the same arguments give the
//! same file on every machine.

use std::collections::HashMap;

use glam::Vec3;
use simcore::procgen::{ProcgenConfig, Split, generate_split_scene};
use simcore::scene::{Material, Mesh, Scene, Segment, SegmentLabel};

/// What to generate.
#[derive(Clone, Debug)]
pub struct ScanFixtureConfig {
    /// Train apartment to start from.
    pub index: u32,
    /// At least this many triangles: the apartment is tessellated `k × k` with the smallest `k`
    /// that reaches it once welding has dropped the triangles it made degenerate.
    pub triangles: usize,
    /// Largest vertex displacement per axis in metres (scan noise).
    pub jitter: f32,
}

impl Default for ScanFixtureConfig {
    fn default() -> Self {
        Self {
            index: 0,
            triangles: 60_000,
            jitter: 0.003,
        }
    }
}

/// Welding grid in metres: vertices closer than this are one vertex. Tessellating two triangles
/// that share an edge puts their new vertices at the same points up to float rounding, far
/// below this.
const WELD: f32 = 0.0005;

/// splitmix64: a well-mixed hash of a 64-bit key.
fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A uniform value in [-1, 1) from a welded vertex's grid cell and a channel number.
fn noise(cell: [i32; 3], channel: u64) -> f32 {
    let key = cell
        .iter()
        .fold(channel, |h, &c| mix(h ^ (c as u32 as u64)));
    (mix(key) >> 40) as f32 / (1u64 << 23) as f32 - 1.0
}

/// Linear colour of a material at a UV (base colour × texture, as the renderer shades it).
fn albedo(scene: &Scene, material: u32, uv: [f32; 2]) -> [f32; 3] {
    let mat = &scene.materials[material as usize];
    let Some(t) = mat.texture else {
        return mat.base_color;
    };
    let tex = &scene.textures[t as usize];
    let x = (uv[0] * tex.width as f32).floor() as i32;
    let y = (uv[1] * tex.height as f32).floor() as i32;
    let texel = tex.texel_wrapped(x, y);
    std::array::from_fn(|k| mat.base_color[k] * srgb_to_linear(texel[k]))
}

fn srgb_to_linear(c: u8) -> f32 {
    let c = c as f32 / 255.0;
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// The scan-like scene (see the module docs).
pub fn scan_fixture(cfg: &ScanFixtureConfig) -> Scene {
    let base = generate_split_scene(Split::Train, cfg.index, &ProcgenConfig::default());
    let n = base.mesh.triangles.len().max(1);
    let mut k = (1u32..)
        .find(|&k| n * (k * k) as usize >= cfg.triangles)
        .expect("some k reaches any usize");
    loop {
        let mesh = welded_scan(&base.tessellated(k), cfg.jitter);
        if mesh.triangles.len() >= cfg.triangles {
            return as_scan(mesh, format!("scan-fixture-{:06}-k{k}", cfg.index));
        }
        k += 1;
    }
}

/// The scene's mesh welded, jittered by up to `jitter` per axis, its albedo baked into vertex
/// colours, every triangle on material 0; triangles that welding collapsed are dropped.
fn welded_scan(fine: &Scene, jitter: f32) -> Mesh {
    let m = &fine.mesh;
    let mut mesh = Mesh::default();
    let mut welded: HashMap<[i32; 3], u32> = HashMap::new();
    for (t, tri) in m.triangles.iter().enumerate() {
        let mat = m.tri_material[t];
        let corners = tri.map(|v| {
            let p = m.positions[v as usize];
            let cell = (p / WELD).round().to_array().map(|c| c as i32);
            *welded.entry(cell).or_insert_with(|| {
                let offset = Vec3::new(noise(cell, 0), noise(cell, 1), noise(cell, 2));
                // Scanned colour: the surface's albedo, a little brighter or darker.
                let shade = 1.0 + 0.06 * noise(cell, 3);
                let c = albedo(fine, mat, m.uvs[v as usize]).map(|c| (c * shade).min(1.0));
                mesh.positions.push(p + offset * jitter);
                mesh.uvs.push([0.0; 2]);
                mesh.colors.push(c);
                mesh.positions.len() as u32 - 1
            })
        });
        if corners[0] != corners[1] && corners[1] != corners[2] && corners[0] != corners[2] {
            mesh.triangles.push(corners);
            mesh.tri_material.push(0);
        }
    }
    mesh
}

/// A mesh as an unannotated scan: one white double-sided material, one structure node.
fn as_scan(mesh: Mesh, id: String) -> Scene {
    let tris = mesh.triangles.len() as u32;
    Scene {
        id,
        mesh,
        materials: vec![Material {
            name: "scan".into(),
            base_color: [1.0; 3],
            texture: None,
            double_sided: true,
        }],
        textures: Vec::new(),
        segments: vec![Segment {
            name: "geometry_0".into(),
            label: SegmentLabel::Structure,
            tris: 0..tris,
        }],
        rooms: Vec::new(),
        objects: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixture_is_a_valid_coloured_double_sided_scan_of_the_size_asked() {
        let cfg = ScanFixtureConfig {
            triangles: 8_000,
            ..Default::default()
        };
        let s = scan_fixture(&cfg);
        s.validate().unwrap();
        assert!(s.mesh.triangles.len() >= cfg.triangles * 99 / 100);
        assert_eq!(s.mesh.colors.len(), s.mesh.positions.len());
        assert!(s.materials.iter().all(|m| m.double_sided));
        assert!(s.textures.is_empty() && s.rooms.is_empty());
        // Welded: far fewer vertices than three per triangle.
        assert!(s.mesh.positions.len() < s.mesh.triangles.len());
        // Deterministic, and it walks like the apartment it came from.
        assert_eq!(scan_fixture(&cfg), s);
        let w = simcore::World::build(s, &Default::default()).unwrap();
        assert!(w.navmesh().area() > 1.0);
    }

    /// The renderer's culling (tight pixel boxes, whole leaves rejected before set-up) is
    /// built for fine meshes whose triangles are smaller than a pixel; on such a mesh, with
    /// every material double-sided so that no back face is culled, it must show what a ray
    /// cast per pixel shows.
    #[test]
    fn renders_of_a_fine_scan_match_per_pixel_ray_casting() {
        use simcore::render::{CameraConfig, reference_triangle_ids};
        let s = scan_fixture(&ScanFixtureConfig {
            triangles: 30_000,
            ..Default::default()
        });
        let w = simcore::World::build(s.clone(), &Default::default()).unwrap();
        let rays = simcore::raycast::RayScene::new(&s);
        let mut rng = <rand_pcg::Pcg64Mcg as rand::SeedableRng>::seed_from_u64(3);
        let (mut same, mut total) = (0usize, 0usize);
        for res in [64, 128] {
            let cam = CameraConfig {
                width: res,
                height: res * 3 / 4,
                ..Default::default()
            };
            for _ in 0..12 {
                let p = w.navmesh().random_navigable_point(&mut rng);
                let yaw =
                    rand::Rng::random_range(&mut rng, -std::f32::consts::PI..std::f32::consts::PI);
                let pose = simcore::Pose::new(p, yaw);
                let fast = w.renderer.triangle_ids(&pose, &cam);
                let slow = reference_triangle_ids(&rays, &pose, &cam);
                same += fast.iter().zip(&slow).filter(|(a, b)| a == b).count();
                total += fast.len();
            }
        }
        let agreement = same as f64 / total as f64;
        assert!(
            agreement > 0.995,
            "agreement {agreement} over {total} pixels"
        );
    }
}
