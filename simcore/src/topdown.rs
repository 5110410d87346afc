//! Top-down maps like the paper's trajectory figure: navigable area tinted by room, walls and
//! obstacles dark, objects outlined in their colour, and any number of paths (the reference path
//! against rollouts) with start and goal markers. Written as PNG.

use glam::Vec3;
use image::{Rgb, RgbImage};

use crate::world::World;

/// A polyline to draw.
#[derive(Clone, Debug)]
pub struct MapPath {
    /// Points in world coordinates (only x and z are used).
    pub points: Vec<Vec3>,
    /// Line colour.
    pub color: [u8; 3],
    /// Line width in pixels.
    pub width_px: f32,
}

/// A circle to draw (start, goal, success radius...).
#[derive(Clone, Debug)]
pub struct MapMarker {
    /// Centre in world coordinates.
    pub position: Vec3,
    /// Colour.
    pub color: [u8; 3],
    /// Radius in metres.
    pub radius_m: f32,
    /// Filled disc, or a 2-pixel ring.
    pub filled: bool,
}

/// Colours for paths drawn one after another: the first for the reference path.
pub const PATH_COLORS: [[u8; 3]; 6] = [
    [20, 160, 60],
    [220, 40, 40],
    [40, 90, 220],
    [230, 150, 20],
    [150, 50, 200],
    [20, 170, 190],
];

/// An RGB value for a colour name used by object annotations (grey when unknown).
pub fn named_color(name: &str) -> [u8; 3] {
    match name {
        "red" => [200, 40, 40],
        "green" => [40, 150, 60],
        "blue" => [40, 80, 200],
        "yellow" => [230, 200, 40],
        "white" => [240, 240, 240],
        "black" => [25, 25, 25],
        "brown" => [120, 75, 40],
        "orange" => [240, 130, 30],
        "purple" => [130, 50, 160],
        "pink" => [240, 140, 180],
        "beige" => [220, 200, 160],
        "teal" => [30, 150, 150],
        _ => [128, 128, 128],
    }
}

/// A pale tint per room type, stable across runs (FNV hash of the name).
fn room_tint(room_type: &str) -> [u8; 3] {
    let h = room_type.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    });
    let c = |s: u32| 185 + ((h >> s) & 0x3f) as u8;
    [c(0), c(8), c(16)]
}

/// Draws the map of `world` at `px_per_m` pixels per metre: every floor island
/// (`navmesh.rs`), so roofs and furniture tops do not hide the floors under them.
pub fn render_topdown(
    world: &World,
    paths: &[MapPath],
    markers: &[MapMarker],
    px_per_m: f32,
) -> RgbImage {
    render_topdown_level(world, paths, markers, px_per_m, None)
}

/// Cells within this height of a level belong to its map (half a storey).
const LEVEL_BAND: f32 = 1.0;

/// [`render_topdown`] restricted to one storey: floor cells within 1 m of height `level` (see
/// [`crate::navmesh::NavMesh::floor_levels`]); `None` draws every floor.
pub fn render_topdown_level(
    world: &World,
    paths: &[MapPath],
    markers: &[MapMarker],
    px_per_m: f32,
    level: Option<f32>,
) -> RgbImage {
    let frame = MapFrame::of(world, px_per_m);
    let (x0, z0, w, h) = (frame.x0, frame.z0, frame.width, frame.height);
    let nav = world.navmesh();
    let shown =
        |s: u32| nav.on_floor(s) && level.is_none_or(|y| (nav.cell_y(s) - y).abs() <= LEVEL_BAND);
    let mut img = RgbImage::from_pixel(w, h, Rgb([48, 48, 52]));
    for v in 0..h {
        for u in 0..w {
            let p = Vec3::new(
                x0 + (u as f32 + 0.5) / px_per_m,
                0.0,
                z0 + (v as f32 + 0.5) / px_per_m,
            );
            let cells = nav.cells_in_column(nav.column_of(p));
            let on_main = cells.clone().any(shown);
            let tint = world.scene.room_at(p).map(|r| room_tint(&r.room_type));
            let c = match (on_main, !cells.is_empty(), tint) {
                (true, _, Some(t)) => t,
                (true, _, None) => [200, 200, 200],
                (false, true, _) => [150, 150, 150],
                (false, false, Some(t)) => t.map(|c| c / 2),
                (false, false, None) => [48, 48, 52],
            };
            img.put_pixel(u, v, Rgb(c));
        }
    }
    let to_px = |p: Vec3| frame.to_px(p);
    for o in &world.scene.objects {
        let (a, b) = (to_px(o.aabb_min), to_px(o.aabb_max));
        let col = named_color(&o.color);
        for v in a.1.floor() as i32..=b.1.ceil() as i32 {
            for u in a.0.floor() as i32..=b.0.ceil() as i32 {
                let edge = (u as f32 - a.0).abs() < 2.0
                    || (u as f32 - b.0).abs() < 2.0
                    || (v as f32 - a.1).abs() < 2.0
                    || (v as f32 - b.1).abs() < 2.0;
                blend(&mut img, u, v, col, if edge { 1.0 } else { 0.45 });
            }
        }
    }
    for m in markers {
        let (cu, cv) = to_px(m.position);
        let r = m.radius_m * px_per_m;
        for v in (cv - r - 2.0).floor() as i32..=(cv + r + 2.0).ceil() as i32 {
            for u in (cu - r - 2.0).floor() as i32..=(cu + r + 2.0).ceil() as i32 {
                let d = ((u as f32 + 0.5 - cu).powi(2) + (v as f32 + 0.5 - cv).powi(2)).sqrt();
                if (m.filled && d <= r) || (!m.filled && (d - r).abs() <= 1.0) {
                    blend(&mut img, u, v, m.color, 1.0);
                }
            }
        }
    }
    for path in paths {
        draw_path(&mut img, &frame, path);
    }
    img
}

/// Where a map drawn by [`render_topdown`] at `px_per_m` puts the world: its pixel size and
/// the world point of its top-left corner, so that more can be drawn on it later (a video's
/// path so far).
#[derive(Clone, Copy, Debug)]
pub struct MapFrame {
    /// World x of pixel column 0's left edge.
    pub x0: f32,
    /// World z of pixel row 0's top edge.
    pub z0: f32,
    /// Pixels per metre.
    pub px_per_m: f32,
    /// Map width in pixels.
    pub width: u32,
    /// Map height in pixels.
    pub height: u32,
}

impl MapFrame {
    /// The frame of `world`'s map: its mesh bounds with a 0.3 m margin.
    pub fn of(world: &World, px_per_m: f32) -> Self {
        let (lo, hi) = world.scene.mesh.bounds().unwrap_or((Vec3::ZERO, Vec3::ONE));
        let margin = 0.3;
        Self {
            x0: lo.x - margin,
            z0: lo.z - margin,
            px_per_m,
            width: (((hi.x - lo.x) + 2.0 * margin) * px_per_m).ceil().max(1.0) as u32,
            height: (((hi.z - lo.z) + 2.0 * margin) * px_per_m).ceil().max(1.0) as u32,
        }
    }

    /// The pixel of world point `p` (x and z).
    pub fn to_px(&self, p: Vec3) -> (f32, f32) {
        (
            (p.x - self.x0) * self.px_per_m,
            (p.z - self.z0) * self.px_per_m,
        )
    }
}

/// Draws `path` onto a map of frame `frame`: the polyline, a disc at its start and a ringed
/// disc at its end.
pub fn draw_path(img: &mut RgbImage, frame: &MapFrame, path: &MapPath) {
    let pts: Vec<(f32, f32)> = path.points.iter().map(|&p| frame.to_px(p)).collect();
    for seg in pts.windows(2) {
        let ((ua, va), (ub, vb)) = (seg[0], seg[1]);
        let len = ((ub - ua).powi(2) + (vb - va).powi(2)).sqrt();
        let steps = (len * 2.0).ceil().max(1.0) as usize;
        for k in 0..=steps {
            let t = k as f32 / steps as f32;
            disc(
                img,
                ua + (ub - ua) * t,
                va + (vb - va) * t,
                path.width_px * 0.5,
                path.color,
            );
        }
    }
    if let (Some(&(us, vs)), Some(&(ue, ve))) = (pts.first(), pts.last()) {
        disc(img, us, vs, path.width_px * 1.6, path.color);
        disc(img, ue, ve, path.width_px * 1.1, [0, 0, 0]);
        disc(img, ue, ve, path.width_px * 0.7, path.color);
    }
}

fn disc(img: &mut RgbImage, cu: f32, cv: f32, r: f32, color: [u8; 3]) {
    let r = r.max(0.5);
    for v in (cv - r).floor() as i32..=(cv + r).ceil() as i32 {
        for u in (cu - r).floor() as i32..=(cu + r).ceil() as i32 {
            if (u as f32 + 0.5 - cu).powi(2) + (v as f32 + 0.5 - cv).powi(2) <= r * r {
                blend(img, u, v, color, 1.0);
            }
        }
    }
}

fn blend(img: &mut RgbImage, u: i32, v: i32, color: [u8; 3], alpha: f32) {
    if u < 0 || v < 0 || u >= img.width() as i32 || v >= img.height() as i32 {
        return;
    }
    let px = img.get_pixel_mut(u as u32, v as u32);
    for (c, &k) in px.0.iter_mut().zip(&color) {
        *c = (*c as f32 * (1.0 - alpha) + k as f32 * alpha).round() as u8;
    }
}

/// Writes a map as PNG.
pub fn save_png(img: &RgbImage, path: &std::path::Path) -> crate::Result<()> {
    img.save(path).map_err(|cause| crate::Error::Image {
        path: path.to_path_buf(),
        cause,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::two_rooms;
    use crate::navmesh::NavMeshSettings;

    #[test]
    fn map_shows_rooms_objects_and_paths() {
        let world = World::build(two_rooms(), &NavMeshSettings::default()).unwrap();
        let path = world
            .paths
            .shortest_path(Vec3::new(1.0, 0.0, 1.0), Vec3::new(7.0, 0.0, 3.0))
            .unwrap();
        let img = render_topdown(
            &world,
            &[MapPath {
                points: path.points,
                color: PATH_COLORS[0],
                width_px: 3.0,
            }],
            &[MapMarker {
                position: Vec3::new(7.0, 0.0, 3.0),
                color: [0, 0, 255],
                radius_m: 0.5,
                filled: false,
            }],
            20.0,
        );
        // 8.1 m × 4.1 m of scene plus 0.3 m margins, at 20 px/m (±1 px of rounding).
        assert!(
            img.width().abs_diff(174) <= 1 && img.height().abs_diff(94) <= 1,
            "{:?}",
            img.dimensions()
        );
        // A kitchen pixel carries the kitchen tint; the box is outlined in red; the path is green.
        let px = |x: f32, z: f32| {
            img.get_pixel(((x + 0.35) * 20.0) as u32, ((z + 0.35) * 20.0) as u32)
                .0
        };
        assert_eq!(px(3.0, 3.5), room_tint("kitchen"));
        assert_eq!(px(6.0, 1.0), named_color("red"));
        assert_eq!(px(1.0, 1.0), PATH_COLORS[0]);
        assert_eq!(px(-0.2, 2.0), [48, 48, 52]);
    }
}
