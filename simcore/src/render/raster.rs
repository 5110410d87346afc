//! Primary visibility in homogeneous screen space: the camera of one frame, the per-leaf
//! set-up of triangles (in SIMD lanes) and the per-row scan that keeps each pixel's nearest
//! hit.
//!
//! A triangle's three ray-hit functions are affine in the pixel position (Olano–Greer), so no
//! near-plane clipping is needed; a triangle with every corner in front of the camera is limited
//! to the pixel centres of its projected box, which rejects most triangles of a fine mesh before
//! anything is set up. The hit functions alone decide coverage, so the result is what a ray
//! cast per pixel shows (tested against parry).

use glam::{Vec3, Vec3A};
use wide::{f32x4, f32x8, u32x4};

use super::NEAR;
use super::occlusion::PixelRect;
use crate::pose::Pose;
use crate::render::CameraConfig;
use crate::scene::Scene;

/// Triangles per BVH leaf, at most; also the lane count of [`LeafLanes`].
pub(super) const LEAF: usize = 8;

/// A leaf's triangles, one SIMD lane per triangle, so that their per-frame set-up
/// ([`View::setup_leaf`]) runs over all of them at once.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct LeafLanes {
    /// Corners, `[corner][axis]`.
    pub(super) p: [[f32x8; 3]; 3],
    /// Unnormalised counter-clockwise normals, per axis.
    pub(super) n: [f32x8; 3],
    /// 1.0 where the triangle's material is double-sided.
    pub(super) double_sided: f32x8,
}

impl LeafLanes {
    /// The lanes of `tris` (scene triangle indices, at most [`LEAF`]).
    pub(super) fn new(scene: &Scene, tris: &[u32]) -> Self {
        let m = &scene.mesh;
        let (mut p, mut n, mut ds) = ([[[0f32; LEAF]; 3]; 3], [[0f32; LEAF]; 3], [0f32; LEAF]);
        for (lane, &t) in tris.iter().enumerate() {
            let corners = m.corners(t as usize);
            let nrm = (corners[1] - corners[0]).cross(corners[2] - corners[0]);
            for axis in 0..3 {
                for (c, q) in corners.iter().enumerate() {
                    p[c][axis][lane] = q[axis];
                }
                n[axis][lane] = nrm[axis];
            }
            let mat = &scene.materials[m.tri_material[t as usize] as usize];
            ds[lane] = if mat.double_sided { 1.0 } else { 0.0 };
        }
        Self {
            p: p.map(|c| c.map(f32x8::from)),
            n: n.map(f32x8::from),
            double_sided: f32x8::from(ds),
        }
    }
}

/// Per-frame set-up of a triangle that may be visible: its three ray-hit functions
/// `λ_i(x, y) = a_i·x + b_i·y + c_i` over pixel coordinates (all ≥ 0 where the pixel's ray
/// hits the triangle, their sum the inverse hit depth).
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Setup {
    pub(super) a: [f32; 3],
    pub(super) b: [f32; 3],
    pub(super) c: [f32; 3],
    pub(super) tri: u32,
    pub(super) back: bool,
    /// Inverse depth of the nearest corner (infinite when a corner is behind the camera): no
    /// point of the triangle is nearer, so the scan clamps to it. Only ill-conditioned hit
    /// functions (sub-pixel or edge-on triangles) exceed it, and the clamp keeps them from
    /// winning a pixel in front of a nearer surface, which occlusion culling relies on.
    pub(super) max_inv: f32,
    /// Pixels whose centres the triangle can cover (the whole image when a corner is behind
    /// the camera).
    bounds: PixelBox,
}

impl Setup {
    /// The pixels the triangle can cover.
    pub(super) fn rect(&self) -> PixelRect {
        let b = self.bounds;
        PixelRect {
            x0: b.x0 as usize,
            x1: b.x1 as usize,
            y0: b.y0 as usize,
            y1: b.y1 as usize,
        }
    }
}

/// Camera basis and projection of one frame.
pub(super) struct View {
    pub(super) eye: Vec3A,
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
    pub(super) fn new(pose: &Pose, cam: &CameraConfig) -> Self {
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
    pub(super) fn ray(&self, x: f32, y: f32) -> Vec3A {
        self.fwd + self.right * ((x - self.cx) / self.f) + self.up * ((self.cy - y) / self.f)
    }

    /// Inward-facing frustum planes `(n, d)` with `n·p >= d` inside.
    pub(super) fn frustum_planes(&self) -> [(Vec3A, f32); 5] {
        let mk = |n: Vec3A| (n, n.dot(self.eye));
        [
            mk(self.fwd * self.tan_h - self.right),
            mk(self.fwd * self.tan_h + self.right),
            mk(self.fwd * self.tan_v - self.up),
            mk(self.fwd * self.tan_v + self.up),
            (self.fwd, self.fwd.dot(self.eye) + NEAR),
        ]
    }

    /// The pixels an axis-aligned box can cover and the inverse depth of its nearest point,
    /// when the whole box is in front of the near plane and its rectangle meets the image. The
    /// rectangle is a superset (each camera coordinate's range over the box, divided by the
    /// depth range's ends) padded by a pixel against rounding: cheap, and culling stays exact.
    pub(super) fn box_screen(
        &self,
        lo: Vec3A,
        hi: Vec3A,
        (w, h): (usize, usize),
    ) -> Option<(PixelRect, f32)> {
        let (q, d) = (lo - self.eye, hi - lo);
        // The range of `a · (p - eye)` over the box.
        let range = |a: Vec3A| {
            let (base, span) = (a.dot(q), a * d);
            (
                base + span.min(Vec3A::ZERO).element_sum(),
                base + span.max(Vec3A::ZERO).element_sum(),
            )
        };
        let (z0, z1) = range(self.fwd);
        if z0.is_nan() || z0 < NEAR {
            return None;
        }
        let (x0, x1) = range(self.right);
        let (y0, y1) = range(self.up);
        let (n0, n1) = (1.0 / z0, 1.0 / z1);
        // t / z over the box lies between the extreme ratios of t's and z's ends.
        let lowest = |t: f32| (t * n0).min(t * n1);
        let highest = |t: f32| (t * n0).max(t * n1);
        let (sx0, sx1) = (
            self.cx + self.f * lowest(x0),
            self.cx + self.f * highest(x1),
        );
        let (sy0, sy1) = (
            self.cy - self.f * highest(y1),
            self.cy - self.f * lowest(y0),
        );
        // Pixel i's centre is i + 0.5; a pixel of slack either way. Truncation of values
        // clamped to [-1, n] is floor (or above it for negatives, which clamp to 0 anyway).
        let first = |v: f32, n: usize| ((v - 1.5).clamp(-1.0, n as f32) as i64).max(0);
        let last = |v: f32, n: usize| ((v + 1.5).clamp(-1.0, n as f32) as i64).min(n as i64 - 1);
        let (i0, i1) = (first(sx0, w), last(sx1, w));
        let (j0, j1) = (first(sy0, h), last(sy1, h));
        if i0 > i1 || j0 > j1 {
            // Off the image (frustum culling's business; its planes are not padded).
            return None;
        }
        let rect = PixelRect {
            x0: i0 as usize,
            x1: i1 as usize,
            y0: j0 as usize,
            y1: j1 as usize,
        };
        Some((rect, n0))
    }

    /// Sets up the leaf's triangles (`count` lanes, scene order from `start`) that may cover a
    /// pixel centre, appending them to `out` in lane order. A triangle is dropped when it is
    /// edge-on or a culled back face, when every corner is behind the near plane, or when all
    /// corners are in front and its projected box holds no pixel centre (most triangles of a
    /// fine mesh end here, before anything is stored).
    pub(super) fn setup_leaf(
        &self,
        l: &LeafLanes,
        start: u32,
        count: u32,
        (w, h): (usize, usize),
        out: &mut Vec<Setup>,
    ) {
        let sp = |v: f32| f32x8::splat(v);
        let (e, r, u, f) = (self.eye, self.right, self.up, self.fwd);
        let (zero, one, near) = (sp(0.0), sp(1.0), sp(NEAR));
        // Homogeneous screen coordinates of the corners, [corner][X, Y, W].
        let v = l.p.map(|pc| {
            let q = [pc[0] - sp(e.x), pc[1] - sp(e.y), pc[2] - sp(e.z)];
            let x = q[0] * sp(r.x) + q[1] * sp(r.y) + q[2] * sp(r.z);
            let y = q[0] * sp(u.x) + q[1] * sp(u.y) + q[2] * sp(u.z);
            let z = q[0] * sp(f.x) + q[1] * sp(f.y) + q[2] * sp(f.z);
            [
                sp(self.f) * x + sp(self.cx) * z,
                sp(-self.f) * y + sp(self.cy) * z,
                z,
            ]
        });
        let p0 = &l.p[0];
        let facing =
            l.n[0] * (sp(e.x) - p0[0]) + l.n[1] * (sp(e.y) - p0[1]) + l.n[2] * (sp(e.z) - p0[2]);
        let in_front = v.map(|c| c[2].simd_ge(near));
        let all_front = in_front[0] & in_front[1] & in_front[2];
        let any_front = in_front[0] | in_front[1] | in_front[2];
        let (mut x0, mut x1) = (sp(f32::MAX), sp(f32::MIN));
        let (mut y0, mut y1) = (x0, x1);
        for c in &v {
            let inv_z = one / c[2];
            let (x, y) = (c[0] * inv_z, c[1] * inv_z);
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
        // Pixels whose centres lie in the padded box; the whole image unless all three
        // corners are in front (then the hit functions alone decide).
        let (wl, hl) = (sp((w - 1) as f32), sp((h - 1) as f32));
        let pad = sp(BOX_PAD + 0.5);
        let bx = [
            all_front.select(ceil_clamped(x0 - pad, w), zero),
            all_front.select(floor_clamped(x1 + sp(BOX_PAD - 0.5), w), wl),
            all_front.select(ceil_clamped(y0 - pad, h), zero),
            all_front.select(floor_clamped(y1 + sp(BOX_PAD - 0.5), h), hl),
        ];
        let sided = facing.simd_gt(zero) | (facing.simd_lt(zero) & l.double_sided.simd_eq(one));
        let ok = sided & any_front & bx[0].simd_le(bx[1]) & bx[2].simd_le(bx[3]);
        let keep = ok.to_bitmask() & ((1u32 << count) - 1);
        if keep == 0 {
            return;
        }
        // Hit functions: λ_k's coefficients are the cross products of the other two corners
        // over the determinant (Olano–Greer).
        let cross = |a: &[f32x8; 3], b: &[f32x8; 3]| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        let ed = [
            cross(&v[1], &v[2]),
            cross(&v[2], &v[0]),
            cross(&v[0], &v[1]),
        ];
        let det = v[0][0] * ed[0][0] + v[0][1] * ed[0][1] + v[0][2] * ed[0][2];
        let nearest = v[0][2].min(v[1][2]).min(v[2][2]);
        let max_inv = all_front
            .select(one / nearest, sp(f32::INFINITY))
            .to_array();
        let inv = one / det;
        let ed = ed.map(|ek| ek.map(|c| (c * inv).to_array()));
        let (det, back) = (det.abs().to_array(), facing.to_array());
        let bx = bx.map(|b| b.to_array());
        let mut keep = keep;
        while keep != 0 {
            let i = keep.trailing_zeros() as usize;
            keep &= keep - 1;
            if det[i] < 1e-20 {
                continue;
            }
            out.push(Setup {
                a: [ed[0][0][i], ed[1][0][i], ed[2][0][i]],
                b: [ed[0][1][i], ed[1][1][i], ed[2][1][i]],
                c: [ed[0][2][i], ed[1][2][i], ed[2][2][i]],
                tri: start + i as u32,
                back: back[i] < 0.0,
                max_inv: max_inv[i],
                bounds: PixelBox {
                    x0: bx[0][i] as u16,
                    x1: bx[1][i] as u16,
                    y0: bx[2][i] as u16,
                    y1: bx[3][i] as u16,
                },
            });
        }
    }
}

/// Slack (pixels) around a projected triangle's box. The hit functions, not the box, decide
/// coverage; the box only has to contain every pixel centre they accept, which differs from
/// the exact projected triangle by rounding alone (a few ulps of coordinates below 4096).
const BOX_PAD: f32 = 1e-3;

/// Inclusive ranges of pixel indices whose centres (`x + 0.5`, `y + 0.5`) a triangle can cover.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct PixelBox {
    x0: u16,
    x1: u16,
    y0: u16,
    y1: u16,
}

/// Adding and removing 1.5·2²³ rounds an `f32` below 2²² in magnitude to an integer in plain
/// SSE2 arithmetic (x86-64's baseline has no rounding instruction; `floor` would go lane by
/// lane through libm).
const ROUNDER: f32 = 12_582_912.0;

/// `floor(v)` per lane, clamped to `[-1, n - 1]` (`-1`: before the first index).
#[inline(always)]
fn floor_clamped(v: f32x8, n: usize) -> f32x8 {
    let v = v.max(f32x8::splat(-1.0)).min(f32x8::splat(n as f32));
    let r = (v + f32x8::splat(ROUNDER)) - f32x8::splat(ROUNDER);
    let r = r - r.simd_gt(v).select(f32x8::ONE, f32x8::ZERO);
    r.min(f32x8::splat((n - 1) as f32))
}

/// `ceil(v)` per lane, clamped to `[0, n]` (`n`: after the last index).
#[inline(always)]
fn ceil_clamped(v: f32x8, n: usize) -> f32x8 {
    let v = v.max(f32x8::splat(-1.0)).min(f32x8::splat(n as f32));
    let r = (v + f32x8::splat(ROUNDER)) - f32x8::splat(ROUNDER);
    let r = r + r.simd_lt(v).select(f32x8::ONE, f32x8::ZERO);
    r.max(f32x8::ZERO)
}

/// Scalar [`floor_clamped`].
#[inline(always)]
fn floor_small(v: f32, n: usize) -> f32 {
    floor_clamped(f32x8::splat(v), n).to_array()[0]
}

/// Scalar [`ceil_clamped`].
#[inline(always)]
fn ceil_small(v: f32, n: usize) -> f32 {
    ceil_clamped(f32x8::splat(v), n).to_array()[0]
}

/// Pixels tested as one group: four lanes of an SSE register.
const GROUP: usize = 4;

/// Scans one triangle: per row of its box, the pixels where all three hit functions are
/// non-negative, then the nearest-hit test (strictly nearer wins, so draw order breaks ties).
/// Boxes at most [`GROUP`] wide test their rows whole; wider ones first solve each row's
/// covered interval (three divisions).
#[inline]
pub(super) fn scan(s: &Setup, w: usize, id: u32, inv_depth: &mut [f32], ids: &mut [u32]) {
    let sum = [
        s.a[0] + s.a[1] + s.a[2],
        s.b[0] + s.b[1] + s.b[2],
        s.c[0] + s.c[1] + s.c[2],
    ];
    let bx = s.bounds;
    let narrow = ((bx.x1 - bx.x0) as usize) < GROUP;
    for y in bx.y0..=bx.y1 {
        let py = y as f32 + 0.5;
        let (x0, x1) = if narrow {
            (bx.x0, bx.x1)
        } else {
            match row_interval(s, py, bx) {
                Some(r) => r,
                None => continue,
            }
        };
        let mut row = RowScan {
            s,
            sum,
            py,
            id,
            depth: &mut inv_depth[y as usize * w..(y as usize + 1) * w],
            ids: &mut ids[y as usize * w..(y as usize + 1) * w],
        };
        for first in (x0 as usize..=x1 as usize).step_by(GROUP) {
            row.group(first, x1 as usize);
        }
    }
}

/// One row of one triangle's scan.
struct RowScan<'a> {
    s: &'a Setup,
    /// Coefficients of the hit functions' sum, the inverse depth.
    sum: [f32; 3],
    py: f32,
    id: u32,
    depth: &'a mut [f32],
    ids: &'a mut [u32],
}

impl RowScan<'_> {
    /// Tests and writes the pixels `first..=min(first + GROUP - 1, last)` as one SIMD group.
    /// The group's lanes start at `first`, or further left at the image's right border (those
    /// extra lanes are masked off); images narrower than a group go pixel by pixel.
    #[inline(always)]
    fn group(&mut self, first: usize, last: usize) {
        let w = self.depth.len();
        if w < GROUP {
            for x in first..=last.min(w - 1) {
                self.pixel(x);
            }
            return;
        }
        let start = first.min(w - GROUP);
        let (s, sum, py) = (self.s, self.sum, self.py);
        let sp = |v: f32| f32x4::splat(v);
        let xs: [f32; GROUP] = std::array::from_fn(|j| (start + j) as f32);
        let x = f32x4::from(xs);
        let px = x + sp(0.5);
        let l = [0, 1, 2].map(|k| sp(s.a[k]) * px + sp(s.b[k] * py) + sp(s.c[k]));
        let z = sp(sum[0]) * px + sp(sum[1] * py + sum[2]);
        let in_front = z.simd_le(sp(MAX_INV));
        let z = z.min(sp(s.max_inv));
        let depth: [f32; GROUP] = self.depth[start..start + GROUP].try_into().unwrap();
        let depth = f32x4::from(depth);
        let zero = f32x4::ZERO;
        let wins = x.simd_ge(sp(first as f32))
            & x.simd_le(sp(last as f32))
            & l[0].simd_ge(zero)
            & l[1].simd_ge(zero)
            & l[2].simd_ge(zero)
            & z.simd_gt(depth)
            & in_front;
        if wins.to_bitmask() == 0 {
            return;
        }
        self.depth[start..start + GROUP].copy_from_slice(&wins.select(z, depth).to_array());
        let ids: [u32; GROUP] = self.ids[start..start + GROUP].try_into().unwrap();
        let mask = wins.to_bits();
        let ids = (mask & u32x4::splat(self.id)) | (!mask & u32x4::from(ids));
        self.ids[start..start + GROUP].copy_from_slice(&ids.to_array());
    }

    /// The same test for one pixel.
    #[inline(always)]
    fn pixel(&mut self, x: usize) {
        let (s, sum, py) = (self.s, self.sum, self.py);
        let px = x as f32 + 0.5;
        let l = [0, 1, 2].map(|k| s.a[k] * px + s.b[k] * py + s.c[k]);
        let z = sum[0] * px + (sum[1] * py + sum[2]);
        let (in_front, z) = (z <= MAX_INV, z.min(s.max_inv));
        if l.iter().all(|&v| v >= 0.0) && z > self.depth[x] && in_front {
            self.depth[x] = z;
            self.ids[x] = self.id;
        }
    }
}

/// Inverse depth of the near plane: nothing nearer is drawn.
const MAX_INV: f32 = 1.0 / NEAR;

/// The pixels of row `py` (centre) within `bx` where every `λ_k = a_k x + r_k >= 0`, widened
/// by rounding only (the caller re-tests each pixel).
#[inline]
fn row_interval(s: &Setup, py: f32, bx: PixelBox) -> Option<(u16, u16)> {
    let (mut lo, mut hi) = (bx.x0 as f32 + 0.5, bx.x1 as f32 + 0.5);
    for k in 0..3 {
        let r = s.b[k] * py + s.c[k];
        let a = s.a[k];
        if a > 0.0 {
            lo = lo.max(-r / a);
        } else if a < 0.0 {
            hi = hi.min(-r / a);
        } else if r < 0.0 {
            return None;
        }
    }
    // Half a pixel of slack either way: the re-test decides, the interval only narrows.
    let n = bx.x1 as usize + 1;
    let (x0, x1) = (ceil_small(lo - 1.0, n), floor_small(hi, n));
    let x0 = x0.max(bx.x0 as f32);
    (x0 <= x1).then_some((x0 as u16, x1 as u16))
}
