//! The scene model: a triangle mesh with per-triangle materials, textures and the semantic
//! annotations (rooms, objects) that episodes and instructions are grounded in.
//!
//! Coordinates are metres, Y up, as in habitat / Matterport3D. A scene is plain data: it knows
//! nothing of acceleration structures (see `raycast.rs`), navigation (`navmesh.rs`) or rendering.

use std::ops::Range;

use glam::Vec3;
use serde::{Deserialize, Serialize};

/// An RGB8 image, row-major, first row at the top (the glTF / PNG convention).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Texture {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` pixels, sRGB-encoded.
    pub pixels: Vec<[u8; 3]>,
}

impl Texture {
    /// The texel at `(x, y)`, wrapping (glTF's default `REPEAT` sampler).
    #[inline]
    pub fn texel_wrapped(&self, x: i32, y: i32) -> [u8; 3] {
        let xi = x.rem_euclid(self.width as i32) as usize;
        let yi = y.rem_euclid(self.height as i32) as usize;
        self.pixels[yi * self.width as usize + xi]
    }
}

/// A surface material with glTF's metallic-roughness semantics reduced to what we render.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    /// Human-readable name (exported as the glTF material name).
    pub name: String,
    /// Linear-space base colour factor; multiplies the texture when there is one.
    pub base_color: [f32; 3],
    /// Index into [`Scene::textures`], sampled with the vertex UVs.
    pub texture: Option<u32>,
    /// Render back faces too. Procedural geometry is consistently wound (false); scanned meshes
    /// and OBJ files are not (true).
    pub double_sided: bool,
}

/// Indexed triangle geometry. All per-vertex arrays have the same length (`colors` may also be
/// empty).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions in metres.
    pub positions: Vec<Vec3>,
    /// Texture coordinates per vertex (zeros where a material has no texture).
    pub uvs: Vec<[f32; 2]>,
    /// Counter-clockwise (front-facing) vertex index triples.
    pub triangles: Vec<[u32; 3]>,
    /// Material index per triangle, into [`Scene::materials`].
    pub tri_material: Vec<u32>,
    /// Linear RGB colour per vertex (glTF `COLOR_0`), multiplying the material's colour and
    /// texture; empty when the mesh has none (scans often carry these instead of textures).
    pub colors: Vec<[f32; 3]>,
}

impl Mesh {
    /// Appends a triangle with its own three vertices and returns its index.
    pub fn push_triangle(&mut self, p: [Vec3; 3], uv: [[f32; 2]; 3], material: u32) -> u32 {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&p);
        self.uvs.extend_from_slice(&uv);
        self.triangles.push([base, base + 1, base + 2]);
        self.tri_material.push(material);
        if !self.colors.is_empty() {
            // White leaves the material's colour as it is.
            self.colors.extend_from_slice(&[[1.0; 3]; 3]);
        }
        (self.triangles.len() - 1) as u32
    }

    /// Appends a triangle with its own three vertices and their colours; a mesh without
    /// colours so far gets white ones for its earlier vertices. Returns the triangle's index.
    pub fn push_colored_triangle(
        &mut self,
        p: [Vec3; 3],
        uv: [[f32; 2]; 3],
        colors: [[f32; 3]; 3],
        material: u32,
    ) -> u32 {
        self.colors.resize(self.positions.len(), [1.0; 3]);
        self.colors.extend_from_slice(&colors);
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&p);
        self.uvs.extend_from_slice(&uv);
        self.triangles.push([base, base + 1, base + 2]);
        self.tri_material.push(material);
        (self.triangles.len() - 1) as u32
    }

    /// The three corners of triangle `t`.
    #[inline]
    pub fn corners(&self, t: usize) -> [Vec3; 3] {
        let [a, b, c] = self.triangles[t];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }

    /// Axis-aligned bounds of all vertices, or `None` for an empty mesh.
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        let first = *self.positions.first()?;
        Some(
            self.positions
                .iter()
                .fold((first, first), |(lo, hi), p| (lo.min(*p), hi.max(*p))),
        )
    }
}

/// What a [`Segment`] of triangles is, for export as a named glTF node and re-import.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum SegmentLabel {
    /// Walls, floors, ceilings and anything else without a semantic owner.
    Structure,
    /// The floor / ceiling / wall faces of room `id` (index into [`Scene::rooms`]).
    Room(u32),
    /// The geometry of object `id` (index into [`Scene::objects`]).
    Object(u32),
}

/// A contiguous run of triangles that belongs together (exported as one glTF node). Segments
/// cover the triangles in order, so export followed by import reproduces the triangle order,
/// and with it every depth-test tie in the renderer.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Segment {
    /// Node name.
    pub name: String,
    /// Semantic owner.
    pub label: SegmentLabel,
    /// Triangle index range.
    pub tris: Range<u32>,
}

/// A room annotation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Room {
    /// Index of this room in [`Scene::rooms`].
    pub id: u32,
    /// Room type as a lower-case English noun phrase ("bedroom", "living room", ...).
    pub room_type: String,
    /// Floor outline as a counter-clockwise polygon in the XZ plane (`[x, z]` corners).
    pub footprint: Vec<[f32; 2]>,
    /// Floor height.
    pub floor_y: f32,
}

impl Room {
    /// Whether the XZ point lies inside the footprint (even-odd rule).
    pub fn contains_xz(&self, x: f32, z: f32) -> bool {
        let poly = &self.footprint;
        let mut inside = false;
        let mut j = poly.len().wrapping_sub(1);
        for i in 0..poly.len() {
            let ([xi, zi], [xj, zj]) = (poly[i], poly[j]);
            if (zi > z) != (zj > z) && x < (xj - xi) * (z - zi) / (zj - zi) + xi {
                inside = !inside;
            }
            j = i;
        }
        inside
    }
}

/// An object annotation (a piece of furniture, an appliance, a plant...).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Object {
    /// Index of this object in [`Scene::objects`].
    pub id: u32,
    /// Category as a lower-case English noun ("sofa", "dining table", ...).
    pub category: String,
    /// Colour name ("red", "white", ...).
    pub color: String,
    /// The room it stands in, if known.
    pub room: Option<u32>,
    /// World-space bounds, minimum corner.
    pub aabb_min: Vec3,
    /// World-space bounds, maximum corner.
    pub aabb_max: Vec3,
}

impl Object {
    /// Centre of the bounding box.
    pub fn center(&self) -> Vec3 {
        (self.aabb_min + self.aabb_max) * 0.5
    }
}

/// A complete scene: geometry, appearance and semantics.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Stable identifier (e.g. `procgen/train/000017` or the file stem of an imported mesh).
    pub id: String,
    /// Geometry.
    pub mesh: Mesh,
    /// Materials referenced by `mesh.tri_material`.
    pub materials: Vec<Material>,
    /// Textures referenced by materials.
    pub textures: Vec<Texture>,
    /// Triangle grouping for export; covers `0..mesh.triangles.len()` in order.
    pub segments: Vec<Segment>,
    /// Room annotations (empty for unannotated meshes).
    pub rooms: Vec<Room>,
    /// Object annotations (empty for unannotated meshes).
    pub objects: Vec<Object>,
}

impl Scene {
    /// The canonical node name of a segment with `label`: `structure`, `room:{id}:{type}` or
    /// `object:{id}:{category}:{color}` (spaces become `_`). Exported glTF node names carry these
    /// labels, so any viewer shows what each node is.
    pub fn segment_name(&self, label: &SegmentLabel) -> String {
        match label {
            SegmentLabel::Structure => "structure".to_string(),
            SegmentLabel::Room(i) => {
                let ty = self
                    .rooms
                    .get(*i as usize)
                    .map_or("room", |r| r.room_type.as_str());
                format!("room:{i}:{}", ty.replace(' ', "_"))
            }
            SegmentLabel::Object(i) => match self.objects.get(*i as usize) {
                Some(o) => format!(
                    "object:{i}:{}:{}",
                    o.category.replace(' ', "_"),
                    o.color.replace(' ', "_")
                ),
                None => format!("object:{i}"),
            },
        }
    }

    /// Checks internal consistency; every problem found is listed.
    pub fn validate(&self) -> Result<(), Vec<String>> {
        let mut problems = Vec::new();
        let m = &self.mesh;
        if m.triangles.is_empty() {
            problems.push("mesh has no triangles".to_string());
        }
        if m.uvs.len() != m.positions.len() {
            problems.push(format!(
                "{} uvs for {} vertices",
                m.uvs.len(),
                m.positions.len()
            ));
        }
        if !m.colors.is_empty() && m.colors.len() != m.positions.len() {
            problems.push(format!(
                "{} vertex colours for {} vertices",
                m.colors.len(),
                m.positions.len()
            ));
        }
        if m.tri_material.len() != m.triangles.len() {
            problems.push(format!(
                "{} triangle materials for {} triangles",
                m.tri_material.len(),
                m.triangles.len()
            ));
        }
        let nv = m.positions.len() as u32;
        if let Some(t) = m.triangles.iter().position(|t| t.iter().any(|&i| i >= nv)) {
            problems.push(format!("triangle {t} indexes a vertex past {nv}"));
        }
        if let Some(t) = m
            .tri_material
            .iter()
            .position(|&k| k as usize >= self.materials.len())
        {
            problems.push(format!("triangle {t} names a missing material"));
        }
        if let Some(p) = m.positions.iter().position(|p| !p.is_finite()) {
            problems.push(format!("vertex {p} is not finite"));
        }
        for (i, mat) in self.materials.iter().enumerate() {
            if let Some(t) = mat.texture
                && t as usize >= self.textures.len()
            {
                problems.push(format!(
                    "material {i} ({}) names missing texture {t}",
                    mat.name
                ));
            }
        }
        for (i, tex) in self.textures.iter().enumerate() {
            if tex.width == 0
                || tex.height == 0
                || tex.pixels.len() != (tex.width * tex.height) as usize
            {
                problems.push(format!("texture {i} has a bad size"));
            }
        }
        let mut next = 0u32;
        for s in &self.segments {
            if s.tris.start != next {
                problems.push(format!(
                    "segment {} does not start where the last ended",
                    s.name
                ));
            }
            next = s.tris.end;
        }
        if !self.segments.is_empty() && next as usize != m.triangles.len() {
            problems.push("segments do not cover all triangles".to_string());
        }
        for (i, r) in self.rooms.iter().enumerate() {
            if r.id as usize != i {
                problems.push(format!("room {i} has id {}", r.id));
            }
        }
        for (i, o) in self.objects.iter().enumerate() {
            if o.id as usize != i {
                problems.push(format!("object {i} has id {}", o.id));
            }
            if o.room.is_some_and(|r| r as usize >= self.rooms.len()) {
                problems.push(format!("object {i} names a missing room"));
            }
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(problems)
        }
    }

    /// Approximate heap size in bytes (what the scene cache budgets).
    pub fn byte_size(&self) -> usize {
        let m = &self.mesh;
        m.positions.len() * 12
            + m.uvs.len() * 8
            + m.colors.len() * 12
            + m.triangles.len() * 16
            + self
                .textures
                .iter()
                .map(|t| t.pixels.len() * 3)
                .sum::<usize>()
            + self.objects.len() * std::mem::size_of::<Object>()
            + self
                .rooms
                .iter()
                .map(|r| r.footprint.len() * 8 + 64)
                .sum::<usize>()
    }

    /// The room whose footprint contains the XZ point, if any.
    pub fn room_at(&self, p: Vec3) -> Option<&Room> {
        self.rooms.iter().find(|r| r.contains_xz(p.x, p.z))
    }

    /// The same scene with every triangle split into `k²` smaller ones (UVs interpolated), so it
    /// renders the same image with many more triangles.
    pub fn tessellated(&self, k: u32) -> Scene {
        let m = &self.mesh;
        let mut mesh = Mesh::default();
        let mut segments = self.segments.clone();
        let per = k * k;
        for s in &mut segments {
            s.tris = s.tris.start * per..s.tris.end * per;
        }
        let kf = k as f32;
        for t in 0..m.triangles.len() {
            let [a, b, c] = m.corners(t);
            let idx = m.triangles[t];
            let uv = idx.map(|i| m.uvs[i as usize]);
            let at = |i: u32, j: u32| {
                let (u, v) = (i as f32 / kf, j as f32 / kf);
                let p = a + (b - a) * u + (c - a) * v;
                let q = [
                    uv[0][0] + (uv[1][0] - uv[0][0]) * u + (uv[2][0] - uv[0][0]) * v,
                    uv[0][1] + (uv[1][1] - uv[0][1]) * u + (uv[2][1] - uv[0][1]) * v,
                ];
                (p, q)
            };
            let mat = m.tri_material[t];
            for j in 0..k {
                for i in 0..k - j {
                    let (p0, q0) = at(i, j);
                    let (p1, q1) = at(i + 1, j);
                    let (p2, q2) = at(i, j + 1);
                    mesh.push_triangle([p0, p1, p2], [q0, q1, q2], mat);
                    if i + j + 1 < k {
                        let (p3, q3) = at(i + 1, j + 1);
                        mesh.push_triangle([p1, p3, p2], [q1, q3, q2], mat);
                    }
                }
            }
        }
        Scene {
            mesh,
            segments,
            ..self.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn room_contains_its_inside_only() {
        let r = Room {
            id: 0,
            room_type: "kitchen".into(),
            footprint: vec![[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]],
            floor_y: 0.0,
        };
        assert!(r.contains_xz(1.0, 1.0));
        assert!(!r.contains_xz(5.0, 1.0));
        assert!(!r.contains_xz(1.0, -0.1));
    }

    #[test]
    fn validate_reports_every_problem() {
        let mut mesh = Mesh::default();
        mesh.push_triangle([Vec3::ZERO, Vec3::X, Vec3::Z], [[0.0; 2]; 3], 3);
        mesh.uvs.pop();
        let s = Scene {
            id: "bad".into(),
            mesh,
            materials: vec![],
            textures: vec![],
            segments: vec![],
            rooms: vec![],
            objects: vec![],
        };
        let problems = s.validate().unwrap_err();
        assert_eq!(problems.len(), 2, "{problems:?}");
    }

    #[test]
    fn vertex_colours_stay_one_per_vertex() {
        let mut mesh = Mesh::default();
        mesh.push_triangle([Vec3::ZERO, Vec3::X, Vec3::Z], [[0.0; 2]; 3], 0);
        assert!(mesh.colors.is_empty());
        let red = [[1.0, 0.0, 0.0]; 3];
        mesh.push_colored_triangle([Vec3::ZERO, Vec3::X, Vec3::Y], [[0.0; 2]; 3], red, 0);
        mesh.push_triangle([Vec3::ZERO, Vec3::Y, Vec3::Z], [[0.0; 2]; 3], 0);
        assert_eq!(mesh.colors.len(), mesh.positions.len());
        assert_eq!(mesh.colors[..3], [[1.0; 3]; 3]);
        assert_eq!(mesh.colors[3..6], red);
        assert_eq!(mesh.colors[6..], [[1.0; 3]; 3]);
        let mut s = Scene {
            id: "coloured".into(),
            mesh,
            materials: vec![crate::scene_io::default_material()],
            textures: vec![],
            segments: vec![],
            rooms: vec![],
            objects: vec![],
        };
        s.validate().unwrap();
        s.mesh.colors.pop();
        assert_eq!(s.validate().unwrap_err().len(), 1);
    }
}
