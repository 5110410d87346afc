//! Occlusion culling of BVH nodes against a coarse depth of what is already drawn.
//!
//! The BVH is walked front to back and each leaf is scanned as soon as it is set up, so by the
//! time a node far behind a wall is reached the wall's pixels hold their hits. The image is cut
//! into [`TILE`]×[`TILE`] tiles that keep the farthest hit over their pixels (as inverse depth,
//! 0 while a pixel is empty); a node whose projected box only covers tiles whose farthest hit is
//! strictly nearer than the box's nearest point cannot win a pixel and is skipped with all its
//! triangles. On a fine scan most triangles in the view frustum are hidden, and setting up each
//! of them was most of a frame's cost.
//!
//! The test is conservative, so culling never changes a pixel: triangles clamp their inverse
//! depth to their nearest corner's ([`super::raster::Setup`]), which no point of their node's box
//! exceeds, and the box's screen rectangle is padded by a pixel against rounding. The renderer's
//! tests compare frames with and without culling pixel for pixel.

use wide::f32x8;

/// Tile side in pixels (one SIMD register of inverse depths per tile row).
pub(super) const TILE: usize = 8;

/// Margin on a box's nearest inverse depth before it counts as hidden: triangle and box depths
/// are computed by different float operations, so equal values may differ by rounding.
const MARGIN: f32 = 1e-4;

/// Rectangles up to this many pixels are tested pixel by pixel: a distant node's few pixels
/// are then not judged by the farthest hit of the whole tiles around them.
const EXACT_MAX_PIXELS: usize = 64;

/// Inclusive pixel index ranges.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct PixelRect {
    pub(super) x0: usize,
    pub(super) x1: usize,
    pub(super) y0: usize,
    pub(super) y1: usize,
}

/// The farthest hit per tile of one frame, recomputed lazily from the inverse-depth buffer for
/// tiles drawn into since it was last known.
#[derive(Default)]
pub(super) struct Tiles {
    w: usize,
    h: usize,
    cols: usize,
    /// Per tile, the smallest inverse depth over its pixels (valid where not `dirty`).
    far: Vec<f32>,
    dirty: Vec<bool>,
}

impl Tiles {
    /// An empty `w`×`h` image.
    pub(super) fn reset(&mut self, w: usize, h: usize) {
        let (cols, rows) = (w.div_ceil(TILE), h.div_ceil(TILE));
        (self.w, self.h, self.cols) = (w, h, cols);
        self.far.clear();
        self.far.resize(cols * rows, 0.0);
        self.dirty.clear();
        self.dirty.resize(cols * rows, false);
    }

    /// Marks the tiles of `r` as drawn into.
    pub(super) fn touch(&mut self, r: PixelRect) {
        for ty in r.y0 / TILE..=r.y1 / TILE {
            let row = ty * self.cols;
            self.dirty[row + r.x0 / TILE..=row + r.x1 / TILE].fill(true);
        }
    }

    /// Whether every pixel of `r` holds a hit strictly nearer than inverse depth `near_inv`.
    /// Small rectangles read their own pixels, larger ones the tiles they touch.
    pub(super) fn hide(&mut self, r: PixelRect, near_inv: f32, inv_depth: &[f32]) -> bool {
        let bound = near_inv * (1.0 + MARGIN);
        if (r.x1 - r.x0 + 1) * (r.y1 - r.y0 + 1) <= EXACT_MAX_PIXELS {
            return (r.y0..=r.y1).all(|y| {
                let row = y * self.w;
                inv_depth[row + r.x0..=row + r.x1]
                    .iter()
                    .all(|&v| v > bound)
            });
        }
        for ty in r.y0 / TILE..=r.y1 / TILE {
            for tx in r.x0 / TILE..=r.x1 / TILE {
                if self.farthest(tx, ty, inv_depth) <= bound {
                    return false;
                }
            }
        }
        true
    }

    /// The tile's farthest hit, recomputed when it was drawn into.
    fn farthest(&mut self, tx: usize, ty: usize, inv_depth: &[f32]) -> f32 {
        let i = ty * self.cols + tx;
        if self.dirty[i] {
            self.dirty[i] = false;
            let (x0, x1) = (tx * TILE, ((tx + 1) * TILE).min(self.w));
            let rows = ty * TILE..((ty + 1) * TILE).min(self.h);
            self.far[i] = if x1 - x0 == TILE {
                // A whole row of the tile is one SIMD register.
                let m = rows.fold(f32x8::splat(f32::INFINITY), |m, y| {
                    let row: [f32; TILE] = inv_depth[y * self.w + x0..][..TILE].try_into().unwrap();
                    m.min(f32x8::from(row))
                });
                m.to_array().into_iter().fold(f32::INFINITY, f32::min)
            } else {
                rows.flat_map(|y| &inv_depth[y * self.w + x0..y * self.w + x1])
                    .fold(f32::INFINITY, |m, &v| m.min(v))
            };
        }
        self.far[i]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(x0: usize, x1: usize, y0: usize, y1: usize) -> PixelRect {
        PixelRect { x0, x1, y0, y1 }
    }

    /// The tiles and inverse depths of an empty `w`×`h` image.
    fn empty(w: usize, h: usize) -> (Tiles, Vec<f32>) {
        let mut tiles = Tiles::default();
        tiles.reset(w, h);
        (tiles, vec![0.0; w * h])
    }

    /// Draws inverse depth `v` into the pixels of `r` of a `w`-wide buffer.
    fn fill(inv: &mut [f32], w: usize, r: PixelRect, v: f32) {
        for y in r.y0..=r.y1 {
            inv[y * w + r.x0..=y * w + r.x1].fill(v);
        }
    }

    #[test]
    fn a_small_box_is_hidden_by_its_own_pixels() {
        let w = 20;
        let (mut tiles, mut inv) = empty(w, 12);
        let small = rect(0, 3, 0, 3);
        assert!(!tiles.hide(small, 0.1, &inv), "nothing drawn");
        // The box's pixels drawn at inverse depth 1 (depth 1 m) but one; the rest of its tile
        // stays empty, which a box this small does not look at.
        fill(&mut inv, w, small, 1.0);
        inv[2 * w + 2] = 0.0;
        tiles.touch(small);
        assert!(!tiles.hide(small, 0.1, &inv), "a pixel is empty");
        inv[2 * w + 2] = 0.5;
        assert!(tiles.hide(small, 0.4, &inv), "everything nearer");
        assert!(!tiles.hide(small, 0.5, &inv), "a tie is not hidden");
        assert!(!tiles.hide(small, 0.6, &inv), "the box reaches nearer");
    }

    #[test]
    fn a_large_box_is_hidden_only_behind_tiles_drawn_whole_and_nearer() {
        let w = 20;
        let (mut tiles, mut inv) = empty(w, 12);
        // 9 x 8 pixels: more than a box tested pixel by pixel, so judged by its two tiles.
        let large = rect(0, TILE, 0, TILE - 1);
        assert!(!tiles.hide(large, 0.1, &inv), "nothing drawn");
        let two_tiles = rect(0, 2 * TILE - 1, 0, TILE - 1);
        fill(&mut inv, w, two_tiles, 1.0);
        // Empty: a pixel of the second tile outside the box.
        inv[3 * w + 12] = 0.0;
        tiles.touch(two_tiles);
        assert!(
            !tiles.hide(large, 0.1, &inv),
            "a pixel of its tiles is empty"
        );
        inv[3 * w + 12] = 0.5;
        tiles.touch(rect(12, 12, 3, 3));
        assert!(tiles.hide(large, 0.4, &inv), "everything nearer");
        assert!(!tiles.hide(large, 0.5, &inv), "a tie is not hidden");
        assert!(!tiles.hide(large, 0.6, &inv), "the box reaches nearer");
        assert!(
            !tiles.hide(rect(0, 2 * TILE, 0, TILE - 1), 0.4, &inv),
            "the third tile is empty"
        );
    }

    #[test]
    fn partial_tiles_at_the_border_count_their_pixels_only() {
        let w = 10;
        let (mut tiles, mut inv) = empty(w, 10);
        let all = rect(0, 9, 0, 9);
        fill(&mut inv, w, all, 2.0);
        tiles.touch(all);
        assert!(tiles.hide(all, 1.0, &inv));
    }
}
