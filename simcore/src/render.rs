//! Forward RGB (u8) and depth (f32) observations by CPU ray casting.
//!
//! Every pixel shows what the ray through its centre hits first, shaded with ambient + Lambert
//! light and the material's texture. Finding that first hit one BVH traversal per pixel is what
//! makes naive ray casters slow (~900 frames/CPU-s at 64×64 with parry), so primary visibility
//! is resolved for all rays of a frame at once: triangles that survive BVH frustum culling and
//! back-face culling are scanned in homogeneous screen space (Olano–Greer, no near-plane
//! clipping), where each triangle's ray-hit test and inverse hit distance are affine functions
//! of the pixel position, and a per-pixel nearest-hit buffer keeps the closest. The shading
//! pass then evaluates the exact hit (perspective-correct barycentrics) of the winning triangle
//! on each pixel's ray, which also interpolates vertex colours where the mesh has them. The
//! result matches per-pixel ray casting (tested against parry, here and on a fine scan-like
//! mesh in `simcore-cli`).
//!
//! Real meshes have far more triangles than a 64×64 image has pixels, so the per-triangle cost
//! decides the speed: the BVH is walked front to back and nodes hidden behind what is already
//! drawn are skipped whole (`render/occlusion.rs`), a BVH leaf's eight triangles are projected
//! and tested together in SIMD lanes (`render/raster.rs`), and a triangle whose projected box
//! holds no pixel centre is dropped before its hit functions are set up.
//!
//! A frame is rendered by one thread, so output is bit-for-bit identical for any rayon thread
//! count; batches of frames are spread over rayon.

mod bvh;
mod occlusion;
mod raster;

use glam::{Vec3, Vec3A};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::pose::Pose;
use crate::scene::Scene;
use bvh::{Node, build_bvh};
use occlusion::Tiles;
use raster::{LeafLanes, Setup, View, scan};

/// Camera intrinsics and placement; defaults are VLN-CE's RGB sensor at our quickstart size.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Image width in pixels (default 64).
    pub width: u32,
    /// Image height in pixels (default 64).
    pub height: u32,
    /// Horizontal field of view in degrees (default 90).
    pub hfov_deg: f32,
    /// Camera height above the agent's base in metres (default 1.25).
    pub camera_height: f32,
    /// Also produce a depth image (default false).
    pub depth: bool,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: 64,
            height: 64,
            hfov_deg: 90.0,
            camera_height: 1.25,
            depth: false,
        }
    }
}

impl CameraConfig {
    /// Lists every out-of-range field.
    pub fn validate(&self) -> Result<(), Vec<String>> {
        let mut p = Vec::new();
        if !(1..=4096).contains(&self.width) {
            p.push(format!("width {} is outside [1, 4096]", self.width));
        }
        if !(1..=4096).contains(&self.height) {
            p.push(format!("height {} is outside [1, 4096]", self.height));
        }
        if !(self.hfov_deg > 1.0 && self.hfov_deg < 170.0) {
            p.push(format!("hfov_deg {} is outside (1, 170)", self.hfov_deg));
        }
        if !(0.0..=3.0).contains(&self.camera_height) {
            p.push(format!(
                "camera_height {} is outside [0, 3] m",
                self.camera_height
            ));
        }
        if p.is_empty() { Ok(()) } else { Err(p) }
    }
}

/// One observation.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Interleaved sRGB bytes, row-major, top row first (`3 * width * height`).
    pub rgb: Vec<u8>,
    /// Depth along the camera's forward axis in metres (0 where nothing is hit), when asked.
    pub depth: Option<Vec<f32>>,
}

/// Depth in an observation's fourth channel: metres × 255 / this, clamped; beyond it (or
/// where nothing was hit) 255. VLN-CE's depth sensor clips at 10 m the same way.
pub const OBSERVATION_MAX_DEPTH_M: f32 = 10.0;

impl Frame {
    /// What an agent observes: the RGB bytes, or with `depth` each pixel's RGB followed by its
    /// depth byte (see [`OBSERVATION_MAX_DEPTH_M`]). `None` when depth is asked of a frame
    /// rendered without it.
    pub fn observation(&self, depth: bool) -> Option<std::borrow::Cow<'_, [u8]>> {
        use std::borrow::Cow;
        if !depth {
            return Some(Cow::Borrowed(&self.rgb));
        }
        let d = self.depth.as_ref()?;
        let byte = |m: f32| {
            if m > 0.0 && m < OBSERVATION_MAX_DEPTH_M {
                (m * (255.0 / OBSERVATION_MAX_DEPTH_M)).round() as u8
            } else {
                255
            }
        };
        let mut out = Vec::with_capacity(self.rgb.len() / 3 * 4);
        for (px, &m) in self.rgb.chunks_exact(3).zip(d) {
            out.extend_from_slice(px);
            out.push(byte(m));
        }
        Some(Cow::Owned(out))
    }

    /// Writes the RGB image as a PNG.
    pub fn save_png(&self, path: &std::path::Path) -> crate::Result<()> {
        image::save_buffer(
            path,
            &self.rgb,
            self.width,
            self.height,
            image::ColorType::Rgb8,
        )
        .map_err(|cause| crate::Error::Image {
            path: path.to_path_buf(),
            cause,
        })
    }
}

const NO_TEX: u32 = u32::MAX;
/// Only nodes over at least this many triangles are tested for occlusion: for smaller ones the
/// test costs about what it saves (measured on a 60k-triangle scan; 16–128 were alike).
const OCCLUSION_MIN_TRIANGLES: u32 = 64;
const NO_HIT: u32 = u32::MAX;
const NEAR: f32 = 0.01;
const LIGHT_DIR: Vec3 = Vec3::new(0.32, 0.89, 0.32);
const AMBIENT: f32 = 0.45;
const DIFFUSE: f32 = 0.55;

/// A triangle prepared for rendering.
#[derive(Clone, Copy, Debug)]
struct Tri {
    uv: [[f32; 2]; 3],
    tex: u32,
    /// Linear albedo × light for the front and the back side.
    shade: [[f32; 3]; 2],
    /// The same, encoded, for untextured materials.
    flat: [[u8; 3]; 2],
}

/// A scene prepared for rendering: triangles in BVH order with shading constants.
pub struct Renderer {
    tris: Vec<Tri>,
    nodes: Vec<Node>,
    leaves: Vec<LeafLanes>,
    textures: Vec<(u32, u32, Vec<[u8; 3]>)>,
    /// Linear vertex colours of each render triangle (empty when the mesh has none); kept
    /// apart from `tris` so that visibility, which never reads them, touches less memory.
    colors: Vec<[[f32; 3]; 3]>,
    /// Scene triangle index of each render triangle (for tests and picking).
    order: Vec<u32>,
    /// Skip BVH nodes hidden behind what is drawn (on; the tests turn it off to check that it
    /// changes no pixel).
    occlusion: bool,
}

/// Reusable per-frame buffers.
#[derive(Default)]
pub struct RenderTarget {
    inv_depth: Vec<f32>,
    ids: Vec<u32>,
    setups: Vec<Setup>,
    stack: Vec<u32>,
    tiles: Tiles,
}

impl RenderTarget {
    /// Scans the set-ups from `first` on, marking the tiles they may have drawn into.
    fn scan_from(&mut self, first: usize, w: usize) {
        for id in first..self.setups.len() {
            let s = &self.setups[id];
            scan(s, w, id as u32, &mut self.inv_depth, &mut self.ids);
            self.tiles.touch(s.rect());
        }
    }
}

/// sRGB byte → linear.
fn srgb_to_linear_table() -> &'static [f32; 256] {
    static T: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        std::array::from_fn(|i| {
            let c = i as f32 / 255.0;
            if c <= 0.04045 {
                c / 12.92
            } else {
                ((c + 0.055) / 1.055).powf(2.4)
            }
        })
    })
}

const ENC_STEPS: usize = 4096;

/// Linear (quantised to 1/4095) → sRGB byte.
fn linear_to_srgb_table() -> &'static [u8; ENC_STEPS] {
    static T: std::sync::OnceLock<[u8; ENC_STEPS]> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        std::array::from_fn(|i| {
            let c = i as f32 / (ENC_STEPS - 1) as f32;
            let s = if c <= 0.003_130_8 {
                c * 12.92
            } else {
                1.055 * c.powf(1.0 / 2.4) - 0.055
            };
            (s * 255.0 + 0.5).clamp(0.0, 255.0) as u8
        })
    })
}

#[inline]
fn encode(c: f32) -> u8 {
    let i = (c.clamp(0.0, 1.0) * (ENC_STEPS - 1) as f32 + 0.5) as usize;
    linear_to_srgb_table()[i.min(ENC_STEPS - 1)]
}

impl Renderer {
    /// Prepares `scene` (BVH over triangles, shading constants). Cost is linear-logarithmic
    /// in the triangle count; do it once per scene.
    pub fn new(scene: &Scene) -> Self {
        let m = &scene.mesh;
        let n = m.triangles.len();
        let mut idx: Vec<u32> = (0..n as u32).collect();
        let centroids: Vec<Vec3A> = (0..n)
            .map(|t| {
                let [a, b, c] = m.corners(t);
                Vec3A::from((a + b + c) / 3.0)
            })
            .collect();
        let mut nodes = Vec::new();
        build_bvh(m, &centroids, &mut idx, 0, &mut nodes);
        let mut leaves = Vec::new();
        for node in nodes.iter_mut().filter(|n| n.count > 0) {
            let tris = &idx[node.start as usize..(node.start + node.count) as usize];
            node.leaf = leaves.len() as u32;
            leaves.push(LeafLanes::new(scene, tris));
        }
        let light = LIGHT_DIR.normalize();
        let tris = idx
            .iter()
            .map(|&t| {
                let [a, b, c] = m.corners(t as usize);
                let mat = &scene.materials[m.tri_material[t as usize] as usize];
                let nrm = (b - a).cross(c - a);
                let unit = nrm.normalize_or_zero();
                let side = |s: f32| {
                    let l = AMBIENT + DIFFUSE * (s * unit.dot(light)).max(0.0);
                    [
                        mat.base_color[0] * l,
                        mat.base_color[1] * l,
                        mat.base_color[2] * l,
                    ]
                };
                let shade = [side(1.0), side(-1.0)];
                let flat = shade.map(|s| s.map(encode));
                let [i0, i1, i2] = m.triangles[t as usize];
                Tri {
                    uv: [m.uvs[i0 as usize], m.uvs[i1 as usize], m.uvs[i2 as usize]],
                    tex: mat.texture.unwrap_or(NO_TEX),
                    shade,
                    flat,
                }
            })
            .collect();
        let textures = scene
            .textures
            .iter()
            .map(|t| (t.width, t.height, t.pixels.clone()))
            .collect();
        let colors = if m.colors.len() == m.positions.len() {
            idx.iter()
                .map(|&t| m.triangles[t as usize].map(|v| m.colors[v as usize]))
                .collect()
        } else {
            Vec::new()
        };
        Self {
            tris,
            nodes,
            leaves,
            textures,
            colors,
            order: idx,
            occlusion: true,
        }
    }

    /// Heap bytes held, for the scene cache's budget.
    pub fn byte_size(&self) -> usize {
        self.tris.len() * std::mem::size_of::<Tri>()
            + self.nodes.len() * std::mem::size_of::<Node>()
            + self.leaves.len() * std::mem::size_of::<LeafLanes>()
            + self.order.len() * 4
            + self.colors.len() * std::mem::size_of::<[[f32; 3]; 3]>()
            + self.textures.iter().map(|t| t.2.len() * 3).sum::<usize>()
    }

    /// Renders the view from `pose` into a new frame.
    pub fn render(&self, pose: &Pose, cam: &CameraConfig) -> Frame {
        let mut target = RenderTarget::default();
        self.render_with(pose, cam, &mut target)
    }

    /// Renders many poses, in parallel over rayon; the result does not depend on the pool size.
    pub fn render_batch(&self, poses: &[Pose], cam: &CameraConfig) -> Vec<Frame> {
        poses
            .par_iter()
            .map_init(RenderTarget::default, |target, p| {
                self.render_with(p, cam, target)
            })
            .collect()
    }

    /// Renders reusing `target`'s buffers.
    pub fn render_with(&self, pose: &Pose, cam: &CameraConfig, target: &mut RenderTarget) -> Frame {
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut rgb = vec![0u8; w * h * 3];
        let mut depth = cam.depth.then(|| vec![0f32; w * h]);
        self.resolve_visibility(pose, cam, target);
        self.shade(target, &mut rgb, depth.as_deref_mut(), w);
        Frame {
            width: cam.width,
            height: cam.height,
            rgb,
            depth,
        }
    }

    /// The scene triangle seen through each pixel (`u32::MAX` where nothing is hit).
    pub fn triangle_ids(&self, pose: &Pose, cam: &CameraConfig) -> Vec<u32> {
        let mut target = RenderTarget::default();
        self.resolve_visibility(pose, cam, &mut target);
        target
            .ids
            .iter()
            .map(|&i| {
                if i == NO_HIT {
                    NO_HIT
                } else {
                    self.order[target.setups[i as usize].tri as usize]
                }
            })
            .collect()
    }

    /// Fills `target.ids` with, per pixel, the set-up index of the nearest triangle hit.
    fn resolve_visibility(&self, pose: &Pose, cam: &CameraConfig, t: &mut RenderTarget) {
        let (w, h) = (cam.width as usize, cam.height as usize);
        t.inv_depth.clear();
        t.inv_depth.resize(w * h, 0.0);
        t.ids.clear();
        t.ids.resize(w * h, NO_HIT);
        t.setups.clear();
        let view = View::new(pose, cam);
        let planes = view.frustum_planes();
        t.stack.clear();
        if !self.nodes.is_empty() {
            t.stack.push(0);
        }
        t.tiles.reset(w, h);
        // Front to back, each leaf scanned as soon as it is set up, so that what is drawn hides
        // what lies behind it (`render/occlusion.rs`).
        while let Some(ni) = t.stack.pop() {
            let node = self.nodes[ni as usize];
            if planes.iter().any(|&(n, d)| {
                let p = Vec3A::select(n.cmpge(Vec3A::ZERO), node.hi, node.lo);
                n.dot(p) < d
            }) {
                continue;
            }
            if self.occlusion
                && node.span >= OCCLUSION_MIN_TRIANGLES
                && let Some((rect, near_inv)) = view.box_screen(node.lo, node.hi, (w, h))
                && t.tiles.hide(rect, near_inv, &t.inv_depth)
            {
                continue;
            }
            if node.count == 0 {
                // The nearer child is visited first (pushed last); the first child wins ties,
                // so the order is fixed by the pose.
                let (a, b) = (ni + 1, node.start);
                let dist = |i: u32| {
                    let c = &self.nodes[i as usize];
                    ((c.lo + c.hi) * 0.5 - view.eye).length_squared()
                };
                let (near, far) = if dist(b) < dist(a) { (b, a) } else { (a, b) };
                t.stack.push(far);
                t.stack.push(near);
                continue;
            }
            let (leaf, first) = (&self.leaves[node.leaf as usize], t.setups.len());
            view.setup_leaf(leaf, node.start, node.count, (w, h), &mut t.setups);
            t.scan_from(first, w);
        }
    }

    /// Colour (and depth) of every pixel from its nearest hit.
    fn shade(&self, t: &RenderTarget, rgb: &mut [u8], mut depth: Option<&mut [f32]>, w: usize) {
        let tables = (srgb_to_linear_table(), linear_to_srgb_table());
        // Rows and columns are counted, not divided out of the pixel index: two integer
        // divisions per pixel cost a tenth of a 64×64 frame of a 60k-triangle scan.
        for (row, ids) in t.ids.chunks_exact(w).enumerate() {
            let y = row as f32 + 0.5;
            for (col, &id) in ids.iter().enumerate() {
                if id == NO_HIT {
                    continue;
                }
                let i = row * w + col;
                if let Some(d) = depth.as_deref_mut() {
                    d[i] = 1.0 / t.inv_depth[i];
                }
                let s = &t.setups[id as usize];
                let px = self.pixel_colour(s, col as f32 + 0.5, y, tables);
                rgb[i * 3..i * 3 + 3].copy_from_slice(&px);
            }
        }
    }

    /// The sRGB colour of set-up `s` at pixel coordinates `(x, y)`: its lit albedo, times its
    /// vertex colours and texture where it has them, at the exact hit on the pixel's ray.
    #[inline(always)]
    fn pixel_colour(
        &self,
        s: &Setup,
        x: f32,
        y: f32,
        (lin, enc): (&[f32; 256], &[u8; ENC_STEPS]),
    ) -> [u8; 3] {
        let encode = |c: f32| {
            let i = (c.clamp(0.0, 1.0) * (ENC_STEPS - 1) as f32 + 0.5) as usize;
            enc[i.min(ENC_STEPS - 1)]
        };
        let tri = &self.tris[s.tri as usize];
        let side = s.back as usize;
        let colored = !self.colors.is_empty();
        if tri.tex == NO_TEX && !colored {
            return tri.flat[side];
        }
        let l = [0, 1, 2].map(|k| s.a[k] * x + s.b[k] * y + s.c[k]);
        let inv = 1.0 / (l[0] + l[1] + l[2]);
        let (b1, b2) = (l[1] * inv, l[2] * inv);
        let sh = tri.shade[side];
        // Vertex colours multiply the lit albedo (glTF: factor × texture × COLOR_0). Meshes
        // without them take the paths below unchanged, so their pixels stay bit-identical.
        let sh = if colored {
            let c = &self.colors[s.tri as usize];
            std::array::from_fn(|k| {
                sh[k] * (c[0][k] + b1 * (c[1][k] - c[0][k]) + b2 * (c[2][k] - c[0][k]))
            })
        } else {
            sh
        };
        if tri.tex == NO_TEX {
            return sh.map(encode);
        }
        let u =
            tri.uv[0][0] + b1 * (tri.uv[1][0] - tri.uv[0][0]) + b2 * (tri.uv[2][0] - tri.uv[0][0]);
        let v =
            tri.uv[0][1] + b1 * (tri.uv[1][1] - tri.uv[0][1]) + b2 * (tri.uv[2][1] - tri.uv[0][1]);
        let (tw, th, px) = &self.textures[tri.tex as usize];
        let tx = ((u * *tw as f32).floor() as i32).rem_euclid(*tw as i32) as usize;
        let ty = ((v * *th as f32).floor() as i32).rem_euclid(*th as i32) as usize;
        let texel = px[ty * *tw as usize + tx];
        std::array::from_fn(|k| encode(lin[texel[k] as usize] * sh[k]))
    }
}

/// Reference renderer: one parry ray cast per pixel, nearest hit's triangle id. Slow; used to
/// check the fast path.
pub fn reference_triangle_ids(
    rays: &crate::raycast::RayScene,
    pose: &Pose,
    cam: &CameraConfig,
) -> Vec<u32> {
    let view = View::new(pose, cam);
    let (w, h) = (cam.width as usize, cam.height as usize);
    (0..w * h)
        .map(|i| {
            let d = view.ray((i % w) as f32 + 0.5, (i / w) as f32 + 0.5);
            rays.cast(view.eye.into(), d.into(), 1e4)
                .map_or(NO_HIT, |hit| hit.tri)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::two_rooms;
    use crate::raycast::RayScene;

    fn agreement(scene: &Scene, pose: Pose, cam: &CameraConfig) -> f32 {
        let r = Renderer::new(scene);
        let fast = r.triangle_ids(&pose, cam);
        let slow = reference_triangle_ids(&RayScene::new(scene), &pose, cam);
        // Back faces are culled by the fast path but hit by parry: compare front hits only.
        let same = fast.iter().zip(&slow).filter(|(a, b)| a == b).count();
        same as f32 / fast.len() as f32
    }

    #[test]
    fn matches_per_pixel_ray_casting() {
        let s = two_rooms();
        let cam = CameraConfig {
            width: 96,
            height: 72,
            ..Default::default()
        };
        for (x, z, yaw) in [
            (1.0, 2.0, -1.57),
            (2.0, 3.0, 0.4),
            (6.0, 3.0, 2.5),
            (3.5, 0.5, -2.0),
        ] {
            let a = agreement(&s, Pose::new(Vec3::new(x, 0.0, z), yaw), &cam);
            assert!(a > 0.995, "agreement {a} at ({x}, {z}, {yaw})");
        }
    }

    #[test]
    fn depth_is_distance_along_forward() {
        let s = two_rooms();
        let cam = CameraConfig {
            width: 33,
            height: 33,
            depth: true,
            ..Default::default()
        };
        // Facing -X from x = 2: the west wall's inner face is at x = 0.05.
        let f = Renderer::new(&s).render(
            &Pose::new(Vec3::new(2.0, 0.0, 2.0), std::f32::consts::FRAC_PI_2),
            &cam,
        );
        let d = f.depth.as_ref().unwrap()[16 * 33 + 16];
        assert!((d - 1.95).abs() < 1e-3, "{d}");
        assert!(f.rgb.iter().any(|&c| c > 0), "image is not black");
        // The RGB-D observation: each pixel's RGB, then 1.95 m as 1.95 × 25.5 ≈ 50.
        let obs = f.observation(true).unwrap();
        assert_eq!(obs.len(), 33 * 33 * 4);
        let centre = 16 * 33 + 16;
        assert_eq!(
            &obs[centre * 4..centre * 4 + 3],
            &f.rgb[centre * 3..centre * 3 + 3]
        );
        assert_eq!(obs[centre * 4 + 3], 50);
        assert_eq!(&*f.observation(false).unwrap(), &f.rgb[..]);
        let rgb_only =
            Renderer::new(&s).render(&Pose::new(Vec3::ZERO, 0.0), &CameraConfig::default());
        assert!(
            rgb_only.observation(true).is_none(),
            "no depth was rendered"
        );
    }

    /// Views of the two-room fixture that see floors, walls, the box and the ceiling.
    fn views() -> Vec<Pose> {
        [
            (1.0, 2.0, -1.57),
            (2.0, 3.0, 0.4),
            (6.0, 3.0, 2.5),
            (3.5, 0.5, -2.0),
        ]
        .iter()
        .map(|&(x, z, yaw)| Pose::new(Vec3::new(x, 0.0, z), yaw))
        .collect()
    }

    #[test]
    fn white_vertex_colours_render_bit_identically() {
        let plain = two_rooms();
        let mut white = plain.clone();
        white.mesh.colors = vec![[1.0; 3]; white.mesh.positions.len()];
        let cam = CameraConfig {
            depth: true,
            ..Default::default()
        };
        let (a, b) = (Renderer::new(&plain), Renderer::new(&white));
        for p in views() {
            assert_eq!(a.render(&p, &cam), b.render(&p, &cam), "{p:?}");
        }
    }

    #[test]
    fn vertex_colours_tint_what_they_colour() {
        let mut s = two_rooms();
        // Red floor vertices (the floors' y is 0), white elsewhere.
        s.mesh.colors = s
            .mesh
            .positions
            .iter()
            .map(|p| {
                if p.y == 0.0 {
                    [1.0, 0.0, 0.0]
                } else {
                    [1.0; 3]
                }
            })
            .collect();
        let cam = CameraConfig::default();
        let r = Renderer::new(&s);
        let plain = Renderer::new(&two_rooms());
        let pose = Pose::new(Vec3::new(1.0, 0.0, 2.0), -1.57);
        let (f, g) = (r.render(&pose, &cam), plain.render(&pose, &cam));
        let ids = r.triangle_ids(&pose, &cam);
        let mut floor_pixels = 0;
        for (i, &t) in ids.iter().enumerate() {
            let (px, qx) = (&f.rgb[i * 3..i * 3 + 3], &g.rgb[i * 3..i * 3 + 3]);
            if t == NO_HIT {
                continue;
            }
            let [a, b, c] = s.mesh.triangles[t as usize].map(|v| s.mesh.positions[v as usize].y);
            if a == 0.0 && b == 0.0 && c == 0.0 {
                floor_pixels += 1;
                assert!(
                    px[0] > 0 && px[1] == 0 && px[2] == 0,
                    "floor pixel {i}: {px:?}"
                );
            } else if a > 0.0 && b > 0.0 && c > 0.0 {
                assert_eq!(px, qx, "pixel {i} away from the floor");
            }
        }
        assert!(floor_pixels > 100, "{floor_pixels} floor pixels");
    }

    /// Occlusion culling only skips work: frames (RGB and depth) and the triangle seen per
    /// pixel are the same without it, on the fixture, a generated apartment and the apartment
    /// tessellated to scan-like triangle counts, where it must also have set up fewer triangles.
    #[test]
    fn occlusion_culling_changes_no_pixel() {
        use crate::procgen::{ProcgenConfig, Split, generate_split_scene};
        use rand::{Rng, SeedableRng};
        let apartment = generate_split_scene(Split::Train, 0, &ProcgenConfig::default());
        let fine = apartment.tessellated(6);
        assert!(
            fine.mesh.triangles.len() > 20_000,
            "{}",
            fine.mesh.triangles.len()
        );
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
        let mut set_up = [0usize; 2];
        for (k, scene) in [two_rooms(), apartment, fine].into_iter().enumerate() {
            let world = crate::World::build(scene, &Default::default()).unwrap();
            let on = Renderer::new(&world.scene);
            let mut off = Renderer::new(&world.scene);
            off.occlusion = false;
            for (w, h) in [(64, 64), (96, 72)] {
                let cam = CameraConfig {
                    width: w,
                    height: h,
                    depth: true,
                    ..Default::default()
                };
                for _ in 0..16 {
                    let p = world.navmesh().random_navigable_point(&mut rng);
                    let pose = Pose::new(p, rng.random_range(-3.1..3.1));
                    let (mut a, mut b) = (RenderTarget::default(), RenderTarget::default());
                    let fa = on.render_with(&pose, &cam, &mut a);
                    let fb = off.render_with(&pose, &cam, &mut b);
                    assert_eq!(fa, fb, "scene {k} at {pose:?}, {w}x{h}");
                    assert_eq!(on.triangle_ids(&pose, &cam), off.triangle_ids(&pose, &cam));
                    if k == 2 {
                        set_up[0] += a.setups.len();
                        set_up[1] += b.setups.len();
                    }
                }
            }
        }
        assert!(
            (set_up[0] as f64) < 0.9 * set_up[1] as f64,
            "triangles set up with / without culling: {set_up:?}"
        );
    }

    #[test]
    fn batch_is_identical_across_thread_counts() {
        let s = two_rooms();
        let r = Renderer::new(&s);
        let cam = CameraConfig::default();
        let poses: Vec<Pose> = (0..16)
            .map(|i| Pose::new(Vec3::new(1.0 + 0.4 * i as f32, 0.0, 2.0), i as f32 * 0.7))
            .collect();
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| r.render_batch(&poses, &cam));
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap()
            .install(|| r.render_batch(&poses, &cam));
        assert_eq!(one, two);
    }
}
