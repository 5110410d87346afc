//! Mesh building: the [`Builder`] that accumulates triangles, deduplicated materials and
//! textures and segments; world-planar UVs; the floor and wall palettes of each room type.

use glam::Vec3;
use rand::Rng;
use rand_pcg::Pcg64Mcg;

use super::{FURNITURE_UV_SCALE, splitmix};
use crate::catalog;
use crate::scene::{Material, Mesh, SegmentLabel, Texture};
use crate::texture::{self, TextureKind};

/// Accumulates mesh, deduplicated materials and textures, and segments.
pub(super) struct Builder {
    seed: u64,
    tex_size: u32,
    pub(super) mesh: Mesh,
    pub(super) materials: Vec<Material>,
    pub(super) textures: Vec<Texture>,
    tex_keys: Vec<(TextureKind, [u8; 3])>,
    pub(super) segments: Vec<(SegmentLabel, std::ops::Range<u32>)>,
    seg_start: u32,
}

#[derive(Clone, Copy, PartialEq, Eq)]
pub(super) enum Surface {
    Floor,
    Wall,
}

impl Builder {
    pub(super) fn new(seed: u64, tex_size: u32) -> Self {
        Self {
            seed,
            tex_size,
            mesh: Mesh::default(),
            materials: Vec::new(),
            textures: Vec::new(),
            tex_keys: Vec::new(),
            segments: Vec::new(),
            seg_start: 0,
        }
    }

    pub(super) fn end_segment(&mut self, label: SegmentLabel) {
        let end = self.mesh.triangles.len() as u32;
        self.segments.push((label, self.seg_start..end));
        self.seg_start = end;
    }

    fn texture(&mut self, kind: TextureKind, color: [u8; 3]) -> u32 {
        if let Some(i) = self.tex_keys.iter().position(|k| *k == (kind, color)) {
            return i as u32;
        }
        let key = (kind as u64) << 24 | (color[0] as u64) << 16 | (color[1] as u64) << 8;
        let tseed = splitmix(self.seed ^ splitmix(key | color[2] as u64)) as u32;
        self.textures
            .push(texture::generate(kind, color, tseed, self.tex_size));
        self.tex_keys.push((kind, color));
        (self.textures.len() - 1) as u32
    }

    fn material(&mut self, name: String, base: [f32; 3], texture: Option<u32>) -> u32 {
        if let Some(i) = self.materials.iter().position(|m| m.name == name) {
            return i as u32;
        }
        self.materials.push(Material {
            name,
            base_color: base,
            texture,
            double_sided: false,
        });
        (self.materials.len() - 1) as u32
    }

    pub(super) fn textured(&mut self, name: &str, kind: TextureKind, color: [u8; 3]) -> u32 {
        let t = self.texture(kind, color);
        self.material(name.to_string(), [1.0; 3], Some(t))
    }

    pub(super) fn plain(&mut self, name: &str, base: [f32; 3]) -> u32 {
        self.material(name.to_string(), base, None)
    }

    /// The floor or wall material of a room type; the variant is drawn from `rng`.
    pub(super) fn room_material(&mut self, ty: &str, s: Surface, rng: &mut Pcg64Mcg) -> u32 {
        let options = palette(ty, s);
        let (kind, color) = options[rng.random_range(0..options.len())];
        let what = if s == Surface::Floor { "floor" } else { "wall" };
        self.textured(&format!("{ty} {what}"), kind, color)
    }

    /// The material of a named furniture colour (shared by every object of that colour).
    pub(super) fn color_material(&mut self, name: &str) -> u32 {
        let linear = catalog::color(name).map_or([0.5; 3], |c| c.linear);
        let t = self.texture(TextureKind::Fabric, [242, 242, 242]);
        self.material(name.to_string(), linear, Some(t))
    }

    /// Pushes a planar quad (corners in cyclic order, either sense) facing `normal`, with
    /// world-planar UVs at `uv_scale` repeats per metre.
    pub(super) fn quad(&mut self, p: [Vec3; 4], normal: Vec3, mat: u32, uv_scale: f32) {
        let q = if (p[1] - p[0]).cross(p[2] - p[0]).dot(normal) < 0.0 {
            [p[0], p[3], p[2], p[1]]
        } else {
            p
        };
        let uv = q.map(|v| planar_uv(v, normal, uv_scale));
        self.mesh
            .push_triangle([q[0], q[1], q[2]], [uv[0], uv[1], uv[2]], mat);
        self.mesh
            .push_triangle([q[0], q[2], q[3]], [uv[0], uv[2], uv[3]], mat);
    }

    fn tri(&mut self, p: [Vec3; 3], normal: Vec3, mat: u32, uv_scale: f32) {
        let q = if (p[1] - p[0]).cross(p[2] - p[0]).dot(normal) < 0.0 {
            [p[0], p[2], p[1]]
        } else {
            p
        };
        let uv = q.map(|v| planar_uv(v, normal, uv_scale));
        self.mesh.push_triangle(q, uv, mat);
    }

    /// An axis-aligned box; the bottom is left out when it rests on the floor, the top when
    /// `open_top`.
    pub(super) fn aabox(&mut self, lo: Vec3, hi: Vec3, open_top: bool, mat: u32, uv: f32) {
        let v = |x: f32, y: f32, z: f32| Vec3::new(x, y, z);
        let (a, b) = (lo, hi);
        self.quad(
            [
                v(a.x, a.y, a.z),
                v(a.x, b.y, a.z),
                v(a.x, b.y, b.z),
                v(a.x, a.y, b.z),
            ],
            Vec3::NEG_X,
            mat,
            uv,
        );
        self.quad(
            [
                v(b.x, a.y, a.z),
                v(b.x, b.y, a.z),
                v(b.x, b.y, b.z),
                v(b.x, a.y, b.z),
            ],
            Vec3::X,
            mat,
            uv,
        );
        self.quad(
            [
                v(a.x, a.y, a.z),
                v(b.x, a.y, a.z),
                v(b.x, b.y, a.z),
                v(a.x, b.y, a.z),
            ],
            Vec3::NEG_Z,
            mat,
            uv,
        );
        self.quad(
            [
                v(a.x, a.y, b.z),
                v(b.x, a.y, b.z),
                v(b.x, b.y, b.z),
                v(a.x, b.y, b.z),
            ],
            Vec3::Z,
            mat,
            uv,
        );
        if !open_top {
            self.quad(
                [
                    v(a.x, b.y, a.z),
                    v(b.x, b.y, a.z),
                    v(b.x, b.y, b.z),
                    v(a.x, b.y, b.z),
                ],
                Vec3::Y,
                mat,
                uv,
            );
        }
        if a.y > 1e-4 {
            self.quad(
                [
                    v(a.x, a.y, a.z),
                    v(b.x, a.y, a.z),
                    v(b.x, a.y, b.z),
                    v(a.x, a.y, b.z),
                ],
                Vec3::NEG_Y,
                mat,
                uv,
            );
        }
    }

    /// A vertical prism with the given corner table (unit circumradius, CCW from above).
    pub(super) fn prism(
        &mut self,
        c: [f32; 2],
        r: f32,
        y0: f32,
        y1: f32,
        table: &[[f32; 2]],
        mat: u32,
    ) {
        let pts: Vec<[f32; 2]> = table
            .iter()
            .map(|t| [c[0] + r * t[0], c[1] + r * t[1]])
            .collect();
        let n = pts.len();
        for i in 0..n {
            let (p, q) = (pts[i], pts[(i + 1) % n]);
            let out = Vec3::new((p[0] + q[0]) * 0.5 - c[0], 0.0, (p[1] + q[1]) * 0.5 - c[1]);
            self.quad(
                [
                    Vec3::new(p[0], y0, p[1]),
                    Vec3::new(q[0], y0, q[1]),
                    Vec3::new(q[0], y1, q[1]),
                    Vec3::new(p[0], y1, p[1]),
                ],
                out,
                mat,
                FURNITURE_UV_SCALE,
            );
        }
        let at = |p: [f32; 2], y: f32| Vec3::new(p[0], y, p[1]);
        for i in 1..n - 1 {
            self.tri(
                [at(pts[0], y1), at(pts[i], y1), at(pts[i + 1], y1)],
                Vec3::Y,
                mat,
                FURNITURE_UV_SCALE,
            );
            if y0 > 1e-4 {
                self.tri(
                    [at(pts[0], y0), at(pts[i], y0), at(pts[i + 1], y0)],
                    Vec3::NEG_Y,
                    mat,
                    FURNITURE_UV_SCALE,
                );
            }
        }
    }
}

/// World-planar UVs: floors and ceilings by (x, z), walls by (horizontal position, -y) so that
/// textures are upright and slide past as the agent moves.
fn planar_uv(v: Vec3, n: Vec3, s: f32) -> [f32; 2] {
    let a = n.abs();
    if a.y >= a.x && a.y >= a.z {
        [v.x * s, v.z * s]
    } else if a.x >= a.z {
        [v.z * s, -v.y * s]
    } else {
        [v.x * s, -v.y * s]
    }
}

/// `(texture kind, sRGB colour)` variants for a room type's floor or walls.
fn palette(ty: &str, s: Surface) -> &'static [(TextureKind, [u8; 3])] {
    use TextureKind::*;
    match (ty, s) {
        ("living room", Surface::Floor) => &[
            (WoodPlanks, [150, 105, 70]),
            (WoodPlanks, [120, 82, 52]),
            (Carpet, [150, 140, 120]),
        ],
        ("living room", Surface::Wall) => &[
            (PaintedWall, [225, 215, 195]),
            (Brick, [165, 88, 66]),
            (Wallpaper, [200, 190, 160]),
        ],
        ("kitchen", Surface::Floor) => &[
            (FloorTiles, [210, 205, 195]),
            (FloorTiles, [180, 170, 150]),
            (FloorTiles, [196, 198, 205]),
        ],
        ("kitchen", Surface::Wall) => &[
            (BathroomTiles, [230, 230, 224]),
            (PaintedWall, [235, 225, 170]),
        ],
        ("bedroom", Surface::Floor) => &[
            (WoodPlanks, [170, 125, 85]),
            (Carpet, [120, 130, 150]),
            (Carpet, [160, 140, 130]),
        ],
        ("bedroom", Surface::Wall) => &[
            (PaintedWall, [190, 205, 225]),
            (Wallpaper, [215, 195, 210]),
            (PaintedWall, [200, 220, 195]),
        ],
        ("bathroom", Surface::Floor) => &[
            (BathroomTiles, [215, 220, 226]),
            (BathroomTiles, [175, 205, 212]),
            (FloorTiles, [200, 200, 200]),
        ],
        ("bathroom", Surface::Wall) => &[
            (BathroomTiles, [225, 235, 240]),
            (BathroomTiles, [190, 225, 215]),
        ],
        ("hallway", Surface::Floor) => {
            &[(WoodPlanks, [140, 100, 65]), (FloorTiles, [190, 180, 165])]
        }
        ("hallway", Surface::Wall) => {
            &[(PaintedWall, [220, 215, 205]), (Wallpaper, [205, 200, 180])]
        }
        ("office", Surface::Floor) => &[(Carpet, [110, 115, 122]), (WoodPlanks, [160, 120, 80])],
        ("office", Surface::Wall) => {
            &[(PaintedWall, [205, 205, 205]), (Wallpaper, [180, 195, 180])]
        }
        ("dining room", Surface::Floor) => {
            &[(WoodPlanks, [130, 90, 60]), (WoodPlanks, [175, 135, 95])]
        }
        ("dining room", Surface::Wall) => {
            &[(Wallpaper, [210, 180, 150]), (PaintedWall, [230, 200, 170])]
        }
        ("laundry room", Surface::Floor) => &[
            (FloorTiles, [190, 190, 190]),
            (BathroomTiles, [200, 200, 190]),
        ],
        ("laundry room", Surface::Wall) => &[
            (PaintedWall, [210, 225, 230]),
            (BathroomTiles, [220, 220, 220]),
        ],
        ("storage room", Surface::Floor) => {
            &[(Carpet, [130, 130, 130]), (Plaster, [150, 150, 145])]
        }
        ("storage room", Surface::Wall) => {
            &[(PaintedWall, [190, 190, 185]), (Brick, [150, 140, 130])]
        }
        ("guest bedroom", Surface::Floor) => {
            &[(Carpet, [150, 125, 125]), (WoodPlanks, [165, 120, 80])]
        }
        ("guest bedroom", Surface::Wall) => {
            &[(Wallpaper, [200, 215, 200]), (PaintedWall, [235, 210, 190])]
        }
        (_, Surface::Floor) => &[(WoodPlanks, [150, 110, 75])],
        (_, Surface::Wall) => &[(PaintedWall, [215, 215, 210])],
    }
}
