//! Deterministic procedural textures for the procedural apartments (floors, walls, ceilings and
//! a neutral furniture grain).
//!
//! Every texel comes from integer arithmetic only (an integer hash, integer value noise and
//! integer shading), so a texture is bit-identical on every machine and thread count. Textures
//! tile seamlessly (all patterns and noise lattices are periodic in the texture size) because
//! the renderer samples with glTF's `REPEAT` wrapping, and the procedural generator maps one
//! repeat onto one metre. Contrast is moderate on purpose: at 64x64 render resolution the agent
//! must still see floor and wall structure move as it turns and walks, while large-scale
//! brightness stays close to the base colour so rooms keep their identity.

use crate::scene::Texture;

/// The procedural patterns on offer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum TextureKind {
    /// Four wooden planks per repeat, with dark gaps, staggered end joints and streaky grain.
    WoodPlanks,
    /// A 2x2 checker of large floor tiles with grout lines.
    FloorTiles,
    /// A 4x4 grid of small bathroom tiles with grout and per-tile shade variation.
    BathroomTiles,
    /// Carpet: multi-scale noise with no regular structure.
    Carpet,
    /// Painted wall: faint vertical roller stripes and blotchy noise.
    PaintedWall,
    /// Ceiling plaster: soft blotches.
    Plaster,
    /// Running-bond brick with light mortar.
    Brick,
    /// Striped wallpaper with a small diamond motif.
    Wallpaper,
    /// A neutral, near-white fine grain that furniture colours multiply.
    Fabric,
}

impl TextureKind {
    /// Every kind, in declaration order.
    pub const ALL: [TextureKind; 9] = [
        TextureKind::WoodPlanks,
        TextureKind::FloorTiles,
        TextureKind::BathroomTiles,
        TextureKind::Carpet,
        TextureKind::PaintedWall,
        TextureKind::Plaster,
        TextureKind::Brick,
        TextureKind::Wallpaper,
        TextureKind::Fabric,
    ];

    /// A short lower-case name ("wood planks", ...), used in material names.
    pub fn name(self) -> &'static str {
        match self {
            TextureKind::WoodPlanks => "wood planks",
            TextureKind::FloorTiles => "floor tiles",
            TextureKind::BathroomTiles => "bathroom tiles",
            TextureKind::Carpet => "carpet",
            TextureKind::PaintedWall => "painted wall",
            TextureKind::Plaster => "plaster",
            TextureKind::Brick => "brick",
            TextureKind::Wallpaper => "wallpaper",
            TextureKind::Fabric => "fabric",
        }
    }
}

/// A 32-bit integer hash of a lattice point and a seed (a murmur3-style finaliser).
#[inline]
pub fn hash32(x: u32, y: u32, seed: u32) -> u32 {
    let mut h = seed ^ 0x9E37_79B9;
    h ^= x.wrapping_mul(0x85EB_CA6B);
    h = h.rotate_left(13).wrapping_mul(0xC2B2_AE35);
    h ^= y.wrapping_mul(0x27D4_EB2F);
    h = h.rotate_left(17).wrapping_mul(0x1656_67B1);
    h ^= h >> 16;
    h = h.wrapping_mul(0x7FEB_352D);
    h ^= h >> 15;
    h = h.wrapping_mul(0x846C_A68B);
    h ^= h >> 16;
    h
}

/// A uniform integer in `[-amp, amp]` from the hash of `(x, y, seed)`.
#[inline]
fn jitter(x: u32, y: u32, seed: u32, amp: i32) -> i32 {
    let r = (hash32(x, y, seed) & 0xFFFF) as i32;
    r * (2 * amp + 1) / 65536 - amp
}

/// Periodic value noise in `[-amp, amp]`: a random lattice every `cx` by `cy` texels, bilinearly
/// interpolated in integers. `size` must be a multiple of both cell sizes so the noise tiles.
fn value_noise(x: u32, y: u32, cx: u32, cy: u32, size: u32, seed: u32, amp: i32) -> i32 {
    let (px, py) = (size / cx, size / cy);
    let (gx, gy) = (x / cx, y / cy);
    let (fx, fy) = ((x % cx) as i32, (y % cy) as i32);
    let corner = |i: u32, j: u32| jitter(i % px, j % py, seed, amp);
    let (a, b) = (corner(gx, gy), corner(gx + 1, gy));
    let (c, d) = (corner(gx, gy + 1), corner(gx + 1, gy + 1));
    let (cxi, cyi) = (cx as i32, cy as i32);
    let top = a * (cxi - fx) + b * fx;
    let bottom = c * (cxi - fx) + d * fx;
    (top * (cyi - fy) + bottom * fy) / (cxi * cyi)
}

/// Scales an sRGB colour by `(256 + delta) / 256`, clamping to the byte range.
#[inline]
fn shade(base: [u8; 3], delta: i32) -> [u8; 3] {
    let f = (256 + delta).max(0);
    base.map(|c| ((c as i32 * f) / 256).clamp(0, 255) as u8)
}

/// Generates a `size` x `size` texture of `kind` around the sRGB colour `base`.
///
/// `size` is rounded up to a power of two and clamped to 16..=256 (32 or 64 are the intended
/// sizes); every pattern scales with it, so one repeat always shows the same physical layout.
/// The same `(kind, base, seed, size)` always gives the same pixels.
pub fn generate(kind: TextureKind, base: [u8; 3], seed: u32, size: u32) -> Texture {
    let s = size.clamp(16, 256).next_power_of_two();
    let mut pixels = Vec::with_capacity((s * s) as usize);
    for y in 0..s {
        for x in 0..s {
            pixels.push(texel(kind, base, seed, s, x, y));
        }
    }
    Texture {
        width: s,
        height: s,
        pixels,
    }
}

/// One texel of [`generate`].
fn texel(kind: TextureKind, base: [u8; 3], seed: u32, s: u32, x: u32, y: u32) -> [u8; 3] {
    match kind {
        TextureKind::WoodPlanks => {
            let plank_h = s / 4;
            let row = y / plank_h;
            // One end joint per plank row per repeat, at a row-dependent offset (staggered).
            let offset = hash32(row, 7, seed) % s;
            let xs = (x + offset) % s;
            if y.is_multiple_of(plank_h) {
                return shade(base, -110);
            }
            if xs == 0 {
                return shade(base, -80);
            }
            let tone = jitter(row, 1, seed, 34);
            // Grain: long streaks along the plank (stretched noise) plus fine speckle.
            let grain = value_noise(x, y, s / 4, 2, s, seed ^ 0x51, 26);
            let fine = jitter(x, y, seed ^ 0x99, 6);
            shade(base, tone + grain + fine)
        }
        TextureKind::FloorTiles => {
            let tile = s / 2;
            let grout = (s / 32).max(1);
            if x % tile < grout || y % tile < grout {
                return shade([150, 148, 142], jitter(x, y, seed, 6));
            }
            let (tx, ty) = (x / tile, y / tile);
            let checker = if (tx + ty) % 2 == 0 { 34 } else { -34 };
            let tone = jitter(tx, ty, seed ^ 0x3, 8);
            let noise = value_noise(x, y, s / 8, s / 8, s, seed ^ 0x5, 10);
            shade(base, checker + tone + noise + jitter(x, y, seed, 4))
        }
        TextureKind::BathroomTiles => {
            let tile = s / 4;
            if x.is_multiple_of(tile) || y.is_multiple_of(tile) {
                return shade(base, -70 + jitter(x, y, seed, 5));
            }
            let (tx, ty) = (x / tile, y / tile);
            let tone = jitter(tx, ty, seed ^ 0x11, 22);
            // A faint highlight towards each tile's upper-left corner reads as glaze.
            let (fx, fy) = ((x % tile) as i32, (y % tile) as i32);
            let gloss = (tile as i32 - fx - fy).max(0) / 2;
            shade(base, tone + gloss + jitter(x, y, seed, 3))
        }
        TextureKind::Carpet => {
            let coarse = value_noise(x, y, s / 8, s / 8, s, seed, 30);
            let mid = value_noise(x, y, 2, 2, s, seed ^ 0x77, 16);
            shade(base, coarse + mid + jitter(x, y, seed ^ 0x33, 14))
        }
        TextureKind::PaintedWall => {
            let stripe = if (x / (s / 8)).is_multiple_of(2) {
                12
            } else {
                -12
            };
            let blotch = value_noise(x, y, s / 4, s / 4, s, seed, 16);
            shade(base, stripe + blotch + jitter(x, y, seed ^ 0x21, 4))
        }
        TextureKind::Plaster => {
            let coarse = value_noise(x, y, s / 8, s / 8, s, seed, 22);
            let mid = value_noise(x, y, s / 16, s / 16, s, seed ^ 0x43, 10);
            shade(base, coarse + mid + jitter(x, y, seed ^ 0x65, 6))
        }
        TextureKind::Brick => {
            let (bh, bw) = (s / 8, s / 4);
            let row = y / bh;
            let xs = if row.is_multiple_of(2) {
                x
            } else {
                (x + bw / 2) % s
            };
            if y.is_multiple_of(bh) || xs % bw == 0 {
                return shade([205, 200, 190], jitter(x, y, seed, 8));
            }
            let tone = jitter(xs / bw, row, seed ^ 0x13, 30);
            shade(base, tone + jitter(x, y, seed ^ 0x17, 9))
        }
        TextureKind::Wallpaper => {
            let period = s / 4;
            let (lx, ly) = ((x % period) as i32, (y % period) as i32);
            let noise = jitter(x, y, seed, 4);
            if lx < (period / 4) as i32 {
                return shade(base, -44 + noise);
            }
            // A small diamond centred in each wide band.
            let c = (period as i32 * 5) / 8;
            let r = (period as i32 / 8).max(1);
            let (dx, dy) = ((lx - c).abs(), (ly - period as i32 / 2).abs());
            let motif = if dx + dy <= r { 40 } else { 0 };
            shade(
                base,
                motif + noise + value_noise(x, y, s / 4, s / 4, s, seed, 6),
            )
        }
        TextureKind::Fabric => {
            let weave = if (x + y).is_multiple_of(2) { 5 } else { -5 };
            let coarse = value_noise(x, y, s / 8, s / 8, s, seed, 10);
            shade(base, weave + coarse + jitter(x, y, seed ^ 0x29, 5))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn luma_stats(t: &Texture) -> (f64, f64) {
        let l: Vec<f64> = t
            .pixels
            .iter()
            .map(|p| 0.3 * p[0] as f64 + 0.59 * p[1] as f64 + 0.11 * p[2] as f64)
            .collect();
        let mean = l.iter().sum::<f64>() / l.len() as f64;
        let var = l.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / l.len() as f64;
        (mean, var.sqrt())
    }

    #[test]
    fn deterministic_and_seed_dependent() {
        for kind in TextureKind::ALL {
            let a = generate(kind, [180, 150, 120], 7, 64);
            assert_eq!(a, generate(kind, [180, 150, 120], 7, 64), "{kind:?}");
            assert_ne!(a, generate(kind, [180, 150, 120], 8, 64), "{kind:?}");
            assert_eq!(a.pixels.len(), 64 * 64);
        }
    }

    #[test]
    fn moderate_contrast() {
        for kind in TextureKind::ALL {
            for size in [32, 64] {
                let t = generate(kind, [170, 160, 150], 3, size);
                let (mean, sd) = luma_stats(&t);
                assert!(sd > 3.0 && sd < 45.0, "{kind:?} {size}: sd {sd}");
                assert!((mean - 160.0).abs() < 40.0, "{kind:?} {size}: mean {mean}");
            }
        }
    }

    #[test]
    fn sizes_are_powers_of_two() {
        assert_eq!(generate(TextureKind::Carpet, [1, 2, 3], 0, 48).width, 64);
        assert_eq!(generate(TextureKind::Carpet, [1, 2, 3], 0, 1).width, 16);
        assert_eq!(
            generate(TextureKind::Carpet, [1, 2, 3], 0, 10_000).width,
            256
        );
    }

    #[test]
    fn noise_tiles_seamlessly() {
        // The lattice is periodic: the texel past the right edge equals the left edge's.
        let s = 64;
        for y in 0..s {
            let a = value_noise(s, y, 8, 8, s, 5, 20);
            let b = value_noise(0, y, 8, 8, s, 5, 20);
            assert_eq!(a, b);
        }
    }
}
