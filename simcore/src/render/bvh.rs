//! The renderer's bounding-volume hierarchy: a median split over triangle centroids, nodes
//! in depth-first order. The renderer walks it front to back from each pose (nearer child
//! first, ties to the first child), so draw order is a function of the pose alone.

use glam::Vec3A;

use super::raster::LEAF;

#[derive(Clone, Copy, Debug)]
pub(super) struct Node {
    pub(super) lo: Vec3A,
    pub(super) hi: Vec3A,
    /// Leaf: first triangle; inner: index of the second child (the first follows the node).
    pub(super) start: u32,
    /// Leaf: triangle count; inner: 0.
    pub(super) count: u32,
    /// Leaf: index of its corners in `Renderer::leaves`.
    pub(super) leaf: u32,
    /// Triangles under the node.
    pub(super) span: u32,
}

/// Median-split BVH over triangle centroids, leaves of at most 8 triangles, nodes in
/// depth-first order (first child right after its parent).
pub(super) fn build_bvh(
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
        leaf: 0,
        span: idx.len() as u32,
    });
    if idx.len() <= LEAF {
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
