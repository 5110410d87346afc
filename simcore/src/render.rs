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
//! result matches per-pixel ray casting (tested against parry).
//!
//! A frame is rendered by one thread, so output is bit-for-bit identical for any rayon thread
//! count; batches of frames are spread over rayon.

use glam::{Vec3, Vec3A};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::pose::Pose;
use crate::scene::Scene;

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

impl Frame {
    /// Writes the RGB image as a PNG.
    pub fn save_png(&self, path: &std::path::Path) -> crate::Result<()> {
        image::save_buffer(
            path,
            &self.rgb,
            self.width,
            self.height,
            image::ColorType::Rgb8,
        )
        .map_err(|source| crate::Error::Image {
            path: path.to_path_buf(),
            source,
        })
    }
}

const NO_TEX: u32 = u32::MAX;
const NO_HIT: u32 = u32::MAX;
const NEAR: f32 = 0.01;
const LIGHT_DIR: Vec3 = Vec3::new(0.32, 0.89, 0.32);
const AMBIENT: f32 = 0.45;
const DIFFUSE: f32 = 0.55;

/// A triangle prepared for rendering.
#[derive(Clone, Copy, Debug)]
struct Tri {
    v: [Vec3A; 3],
    /// Unnormalised counter-clockwise normal.
    n: Vec3A,
    uv: [[f32; 2]; 3],
    tex: u32,
    double_sided: bool,
    /// Linear albedo × light for the front and the back side.
    shade: [[f32; 3]; 2],
    /// The same, encoded, for untextured materials.
    flat: [[u8; 3]; 2],
}

#[derive(Clone, Copy, Debug)]
struct Node {
    lo: Vec3A,
    hi: Vec3A,
    /// Leaf: first triangle; inner: index of the second child (the first follows the node).
    start: u32,
    /// Leaf: triangle count; inner: 0.
    count: u32,
}

/// Per-frame set-up of a triangle that may be visible: its three ray-hit functions
/// `λ_i(x, y) = a_i·x + b_i·y + c_i` over pixel coordinates (all ≥ 0 where the pixel's ray
/// hits the triangle, their sum the inverse hit depth).
#[derive(Clone, Copy, Debug, Default)]
struct Setup {
    a: [f32; 3],
    b: [f32; 3],
    c: [f32; 3],
    tri: u32,
    back: bool,
    /// Pixel-centre bounds the triangle can cover (`[x0, x1, y0, y1]`, inclusive of the
    /// projected extent; the whole image when a corner is behind the camera).
    bounds: [f32; 4],
}

/// A scene prepared for rendering: triangles in BVH order with shading constants.
pub struct Renderer {
    tris: Vec<Tri>,
    nodes: Vec<Node>,
    textures: Vec<(u32, u32, Vec<[u8; 3]>)>,
    /// Linear vertex colours of each render triangle (empty when the mesh has none); kept
    /// apart from `tris` so that visibility, which never reads them, touches less memory.
    colors: Vec<[[f32; 3]; 3]>,
    /// Scene triangle index of each render triangle (for tests and picking).
    order: Vec<u32>,
}

/// Reusable per-frame buffers.
#[derive(Default)]
pub struct RenderTarget {
    inv_depth: Vec<f32>,
    ids: Vec<u32>,
    setups: Vec<Setup>,
    stack: Vec<u32>,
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
                    v: [a.into(), b.into(), c.into()],
                    n: nrm.into(),
                    uv: [m.uvs[i0 as usize], m.uvs[i1 as usize], m.uvs[i2 as usize]],
                    tex: mat.texture.unwrap_or(NO_TEX),
                    double_sided: mat.double_sided,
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
            textures,
            colors,
            order: idx,
        }
    }

    /// Heap bytes held, for the scene cache's budget.
    pub fn byte_size(&self) -> usize {
        self.tris.len() * std::mem::size_of::<Tri>()
            + self.nodes.len() * std::mem::size_of::<Node>()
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
        while let Some(ni) = t.stack.pop() {
            let node = self.nodes[ni as usize];
            if planes.iter().any(|&(n, d)| {
                let p = Vec3A::select(n.cmpge(Vec3A::ZERO), node.hi, node.lo);
                n.dot(p) < d
            }) {
                continue;
            }
            if node.count == 0 {
                // Visit the first child next (it follows the node), so order is fixed.
                t.stack.push(node.start);
                t.stack.push(ni + 1);
                continue;
            }
            for ti in node.start..node.start + node.count {
                let tri = &self.tris[ti as usize];
                let facing = tri.n.dot(view.eye - tri.v[0]);
                let back = facing < 0.0;
                if (back && !tri.double_sided) || facing == 0.0 {
                    continue;
                }
                if let Some(setup) = view.setup(tri, ti, back) {
                    let id = t.setups.len() as u32;
                    t.setups.push(setup);
                    scan(&setup, &view, w, h, id, &mut t.inv_depth, &mut t.ids);
                }
            }
        }
    }

    fn shade(&self, t: &RenderTarget, rgb: &mut [u8], mut depth: Option<&mut [f32]>, w: usize) {
        let lin = srgb_to_linear_table();
        let colored = !self.colors.is_empty();
        for (i, &id) in t.ids.iter().enumerate() {
            if id == NO_HIT {
                continue;
            }
            let s = &t.setups[id as usize];
            let tri = &self.tris[s.tri as usize];
            let side = s.back as usize;
            if let Some(d) = depth.as_deref_mut() {
                d[i] = 1.0 / t.inv_depth[i];
            }
            let out = &mut rgb[i * 3..i * 3 + 3];
            if tri.tex == NO_TEX && !colored {
                out.copy_from_slice(&tri.flat[side]);
                continue;
            }
            let (x, y) = ((i % w) as f32 + 0.5, (i / w) as f32 + 0.5);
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
                for k in 0..3 {
                    out[k] = encode(sh[k]);
                }
                continue;
            }
            let u = tri.uv[0][0]
                + b1 * (tri.uv[1][0] - tri.uv[0][0])
                + b2 * (tri.uv[2][0] - tri.uv[0][0]);
            let v = tri.uv[0][1]
                + b1 * (tri.uv[1][1] - tri.uv[0][1])
                + b2 * (tri.uv[2][1] - tri.uv[0][1]);
            let (tw, th, px) = &self.textures[tri.tex as usize];
            let tx = ((u * *tw as f32).floor() as i32).rem_euclid(*tw as i32) as usize;
            let ty = ((v * *th as f32).floor() as i32).rem_euclid(*th as i32) as usize;
            let texel = px[ty * *tw as usize + tx];
            for k in 0..3 {
                out[k] = encode(lin[texel[k] as usize] * sh[k]);
            }
        }
    }
}

/// Camera basis and projection of one frame.
struct View {
    eye: Vec3A,
    right: Vec3A,
    up: Vec3A,
    fwd: Vec3A,
    f: f32,
    cx: f32,
    cy: f32,
    tan_h: f32,
    tan_v: f32,
}

impl View {
    fn new(pose: &Pose, cam: &CameraConfig) -> Self {
        let tan_h = (cam.hfov_deg.to_radians() * 0.5).tan();
        let f = cam.width as f32 * 0.5 / tan_h;
        Self {
            eye: Vec3A::from(pose.position + Vec3::Y * cam.camera_height),
            right: pose.right().into(),
            up: Vec3A::Y,
            fwd: pose.forward().into(),
            f,
            cx: cam.width as f32 * 0.5,
            cy: cam.height as f32 * 0.5,
            tan_h,
            tan_v: tan_h * cam.height as f32 / cam.width as f32,
        }
    }

    /// The direction of the ray through pixel coordinates `(x, y)` (not normalised; its
    /// forward component is 1, so hit distance along it is depth).
    fn ray(&self, x: f32, y: f32) -> Vec3A {
        self.fwd + self.right * ((x - self.cx) / self.f) + self.up * ((self.cy - y) / self.f)
    }

    /// Inward-facing frustum planes `(n, d)` with `n·p >= d` inside.
    fn frustum_planes(&self) -> [(Vec3A, f32); 5] {
        let mk = |n: Vec3A| (n, n.dot(self.eye));
        [
            mk(self.fwd * self.tan_h - self.right),
            mk(self.fwd * self.tan_h + self.right),
            mk(self.fwd * self.tan_v - self.up),
            mk(self.fwd * self.tan_v + self.up),
            (self.fwd, self.fwd.dot(self.eye) + NEAR),
        ]
    }

    /// Homogeneous screen coordinates (X, Y, W) of a world point: pixel = (X/W, Y/W).
    #[inline]
    fn project(&self, p: Vec3A) -> Vec3A {
        let q = p - self.eye;
        let (x, y, z) = (q.dot(self.right), q.dot(self.up), q.dot(self.fwd));
        Vec3A::new(self.f * x + self.cx * z, -self.f * y + self.cy * z, z)
    }

    fn setup(&self, tri: &Tri, ti: u32, back: bool) -> Option<Setup> {
        let v = tri.v.map(|p| self.project(p));
        if v.iter().all(|p| p.z < NEAR) {
            return None;
        }
        let e = [v[1].cross(v[2]), v[2].cross(v[0]), v[0].cross(v[1])];
        let det = v[0].dot(e[0]);
        if det.abs() < 1e-20 {
            return None;
        }
        let inv = 1.0 / det;
        // With every corner in front of the camera the projection is a plain 2-D triangle and
        // its bounding box limits the scan; otherwise the hit functions alone decide.
        let bounds = if v.iter().all(|p| p.z >= NEAR) {
            let (mut x0, mut x1, mut y0, mut y1) = (
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::INFINITY,
                f32::NEG_INFINITY,
            );
            for p in &v {
                let (x, y) = (p.x / p.z, p.y / p.z);
                (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
            }
            [x0 - 1.0, x1 + 1.0, y0 - 1.0, y1 + 1.0]
        } else {
            [
                f32::NEG_INFINITY,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::INFINITY,
            ]
        };
        Some(Setup {
            a: [e[0].x * inv, e[1].x * inv, e[2].x * inv],
            b: [e[0].y * inv, e[1].y * inv, e[2].y * inv],
            c: [e[0].z * inv, e[1].z * inv, e[2].z * inv],
            tri: ti,
            back,
            bounds,
        })
    }
}

/// Scans one triangle: per row, the pixel interval where all three hit functions are
/// non-negative, then the nearest-hit test.
#[inline]
fn scan(
    s: &Setup,
    view: &View,
    w: usize,
    h: usize,
    id: u32,
    inv_depth: &mut [f32],
    ids: &mut [u32],
) {
    let _ = view;
    let max_inv = 1.0 / NEAR;
    let sa = s.a[0] + s.a[1] + s.a[2];
    let sb = s.b[0] + s.b[1] + s.b[2];
    let sc = s.c[0] + s.c[1] + s.c[2];
    let [bx0, bx1, by0, by1] = s.bounds;
    let y0 = (by0 - 0.5).ceil().clamp(0.0, h as f32) as usize;
    let y1 = ((by1 - 0.5).floor() + 1.0).clamp(0.0, h as f32) as usize;
    for y in y0..y1 {
        let py = y as f32 + 0.5;
        // Interval [lo, hi] of pixel-centre x where every λ_k(x) = a_k x + r_k >= 0.
        let (mut lo, mut hi) = (bx0.max(0.5), bx1.min(w as f32 - 0.5));
        for k in 0..3 {
            let r = s.b[k] * py + s.c[k];
            let a = s.a[k];
            if a > 0.0 {
                lo = lo.max(-r / a);
            } else if a < 0.0 {
                hi = hi.min(-r / a);
            } else if r < 0.0 {
                hi = -1.0;
            }
        }
        if lo > hi {
            continue;
        }
        let x0 = (lo - 0.5).ceil().max(0.0) as usize;
        let x1 = ((hi - 0.5).floor() as isize).min(w as isize - 1);
        if x1 < x0 as isize {
            continue;
        }
        let row = y * w;
        let rs = sb * py + sc;
        for x in x0..=x1 as usize {
            let px = x as f32 + 0.5;
            // Re-check exactly at the pixel (the interval ends are rounded).
            let l0 = s.a[0] * px + s.b[0] * py + s.c[0];
            let l1 = s.a[1] * px + s.b[1] * py + s.c[1];
            let l2 = s.a[2] * px + s.b[2] * py + s.c[2];
            if l0 < 0.0 || l1 < 0.0 || l2 < 0.0 {
                continue;
            }
            let z = sa * px + rs;
            let i = row + x;
            if z > inv_depth[i] && z <= max_inv {
                inv_depth[i] = z;
                ids[i] = id;
            }
        }
    }
}

/// Median-split BVH over triangle centroids, leaves of at most 8 triangles, nodes in
/// depth-first order (first child right after its parent).
fn build_bvh(
    m: &crate::scene::Mesh,
    centroids: &[Vec3A],
    idx: &mut [u32],
    offset: u32,
    nodes: &mut Vec<Node>,
) {
    let (mut lo, mut hi) = (Vec3A::splat(f32::INFINITY), Vec3A::splat(f32::NEG_INFINITY));
    let (mut clo, mut chi) = (lo, hi);
    for &t in idx.iter() {
        for p in m.corners(t as usize) {
            lo = lo.min(p.into());
            hi = hi.max(p.into());
        }
        clo = clo.min(centroids[t as usize]);
        chi = chi.max(centroids[t as usize]);
    }
    let me = nodes.len();
    nodes.push(Node {
        lo,
        hi,
        start: offset,
        count: idx.len() as u32,
    });
    if idx.len() <= 8 {
        return;
    }
    let ext = chi - clo;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let mid = idx.len() / 2;
    idx.select_nth_unstable_by(mid, |&a, &b| {
        centroids[a as usize][axis]
            .total_cmp(&centroids[b as usize][axis])
            .then(a.cmp(&b))
    });
    let (left, right) = idx.split_at_mut(mid);
    build_bvh(m, centroids, left, offset, nodes);
    let second = nodes.len() as u32;
    build_bvh(m, centroids, right, offset + mid as u32, nodes);
    nodes[me].start = second;
    nodes[me].count = 0;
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
        let d = f.depth.unwrap()[16 * 33 + 16];
        assert!((d - 1.95).abs() < 1e-3, "{d}");
        assert!(f.rgb.iter().any(|&c| c > 0), "image is not black");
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
