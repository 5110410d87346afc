//! Wavefront OBJ import (via `tobj`): triangulated geometry, `.mtl` materials with `Kd` base
//! colours and `map_Kd` textures, one `Structure` segment per OBJ model. Units are taken as
//! metres, Y up. OBJ texture coordinates have their origin at the bottom left, ours (glTF's) at
//! the top left, so `v` becomes `1 - v`. Per-vertex colours in the common `v x y z r g b`
//! extension (0..1, taken as linear like `Kd`) are kept when every vertex has one.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use glam::Vec3;

use super::common::{DEFAULT_GREY, confined, default_material, stem_id};
use crate::error::{Error, Result};
use crate::scene::{Material, Mesh, Scene, Segment, SegmentLabel, Texture};

/// Loads a texture file as RGB8.
fn load_texture(file: &Path, obj: &Path) -> Result<Texture> {
    let img = image::open(file).map_err(|e| {
        Error::bad_scene(obj, format!("cannot load texture {}: {e}", file.display()))
    })?;
    let rgb = img.to_rgb8();
    let (width, height) = rgb.dimensions();
    if width == 0 || height == 0 {
        return Err(Error::bad_scene(
            obj,
            format!("texture {} is empty", file.display()),
        ));
    }
    Ok(Texture {
        width,
        height,
        pixels: rgb.pixels().map(|p| p.0).collect(),
    })
}

/// Where a `map_Kd` value names its file: as written, else its last word (the value may carry
/// options such as `-s 1 1 1 file.png`).
fn texture_path(dir: &Path, map: &str) -> PathBuf {
    let direct = dir.join(map.trim());
    if direct.exists() {
        return direct;
    }
    match map.split_whitespace().last() {
        Some(last) => dir.join(last),
        None => direct,
    }
}

/// Imports an OBJ file (with its `.mtl`, if any) as a [`Scene`] whose id is the file stem.
///
/// Materials come from the `.mtl` (`Kd` as base colour, `map_Kd` loaded relative to the OBJ's
/// directory); a missing `.mtl` or faces without a material use the default grey. All materials
/// are double-sided (OBJ winding is not reliable). A missing file gives [`Error::Io`]; a
/// malformed file, a missing texture or an inconsistent result gives [`Error::BadScene`].
pub fn import_obj(path: &Path) -> Result<Scene> {
    // Read here rather than by tobj, which reports a missing file without the OS error.
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let (colored, text) = vertex_colours(&bytes, path);
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ..Default::default()
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    // Material libraries are found as `tobj::load_obj` finds them: beside the OBJ.
    let (models, mtl) =
        tobj::load_obj_buf(&mut &text[..], &options, |mtl| match confined(dir, mtl) {
            Ok(file) => tobj::load_mtl(file),
            Err(why) => {
                tracing::warn!("{}: material library {why}", path.display());
                Err(tobj::LoadError::OpenFileFailed)
            }
        })
        .map_err(|e| Error::bad_scene(path, format!("cannot parse OBJ: {e}")))?;

    let obj_materials = material_library(path, mtl);
    let (mut materials, textures) = convert_materials(&obj_materials, dir, path)?;
    let default_index = materials.len() as u32;
    let mut baked = BakedModels {
        colored,
        ..Default::default()
    };
    for model in &models {
        baked.add_model(model, obj_materials.len(), default_index, path)?;
    }
    if baked.mesh.triangles.is_empty() {
        return Err(Error::bad_scene(path, "no faces"));
    }
    if baked.default_used {
        materials.push(default_material());
    }
    let scene = Scene {
        id: stem_id(path),
        mesh: baked.mesh,
        materials,
        textures,
        segments: baked.segments,
        rooms: Vec::new(),
        objects: Vec::new(),
    };
    scene.validate().map_err(|p| {
        Error::bad_scene(
            path,
            format!("imported scene is inconsistent: {}", p.join("; ")),
        )
    })?;
    Ok(scene)
}

/// Whether every `v` line carries a colour (`v x y z r g b`), and the text to parse. tobj
/// collects the colours of the vertices that have one into a list of their own, so with only
/// some coloured it would pair vertices with the wrong colours or fail: then the colours are
/// cut from the text and none are used.
fn vertex_colours<'a>(bytes: &'a [u8], path: &Path) -> (bool, Cow<'a, [u8]>) {
    let is_vertex = |line: &[u8]| {
        line.trim_ascii_start().starts_with(b"v ") || line.trim_ascii_start().starts_with(b"v\t")
    };
    let words = |line: &'a [u8]| {
        line.split(|b| b.is_ascii_whitespace())
            .filter(|w| !w.is_empty())
    };
    let (mut vertices, mut colored) = (0usize, 0usize);
    for line in bytes.split(|&b| b == b'\n').filter(|l| is_vertex(l)) {
        vertices += 1;
        colored += usize::from(words(line).count() == 7);
    }
    if colored == 0 || colored == vertices {
        return (colored > 0, Cow::Borrowed(bytes));
    }
    tracing::warn!(
        "{}: {colored} of {vertices} vertices have colours; colours ignored",
        path.display()
    );
    let mut text = Vec::with_capacity(bytes.len());
    for line in bytes.split(|&b| b == b'\n') {
        if is_vertex(line) && words(line).count() == 7 {
            let kept: Vec<&[u8]> = words(line).take(4).collect();
            text.extend_from_slice(&kept.join(&b' '));
        } else {
            text.extend_from_slice(line);
        }
        text.push(b'\n');
    }
    (false, Cow::Owned(text))
}

/// The `.mtl` materials, or none (with a warning) when the library is missing or unusable.
fn material_library(
    path: &Path,
    mtl: std::result::Result<Vec<tobj::Material>, tobj::LoadError>,
) -> Vec<tobj::Material> {
    match mtl {
        Ok(m) => m,
        Err(e) => {
            tracing::warn!(
                "{}: no usable material library ({e}); using the default material",
                path.display()
            );
            Vec::new()
        }
    }
}

/// Converts the `.mtl` materials (double-sided; `Kd` or, without it, white when textured and
/// the default grey otherwise), loading each `map_Kd` texture file once.
fn convert_materials(
    obj_materials: &[tobj::Material],
    dir: &Path,
    path: &Path,
) -> Result<(Vec<Material>, Vec<Texture>)> {
    let mut materials = Vec::with_capacity(obj_materials.len() + 1);
    let mut textures = TextureSet::default();
    for m in obj_materials {
        let texture = textures.of_material(m, dir, path)?;
        materials.push(Material {
            name: m.name.clone(),
            base_color: m.diffuse.unwrap_or(if texture.is_some() {
                [1.0; 3]
            } else {
                DEFAULT_GREY
            }),
            texture,
            double_sided: true,
        });
    }
    Ok((materials, textures.textures))
}

/// The textures loaded so far, and the slot of each file.
#[derive(Default)]
struct TextureSet {
    textures: Vec<Texture>,
    texture_of: HashMap<PathBuf, u32>,
}

impl TextureSet {
    /// The texture slot of the material's `map_Kd` (loading the file on first use), or `None`
    /// without one; a named file that does not exist is an error.
    fn of_material(&mut self, m: &tobj::Material, dir: &Path, path: &Path) -> Result<Option<u32>> {
        let Some(map) = m
            .diffuse_texture
            .as_deref()
            .filter(|t| !t.trim().is_empty())
        else {
            return Ok(None);
        };
        let file = texture_path(dir, map);
        if !file.is_file() {
            return Err(Error::bad_scene(
                path,
                format!(
                    "material {} names texture {} which does not exist",
                    m.name,
                    file.display()
                ),
            ));
        }
        let file = confined(dir, &file)
            .map_err(|e| Error::bad_scene(path, format!("material {} texture: {e}", m.name)))?;
        Ok(Some(match self.texture_of.get(&file) {
            Some(&t) => t,
            None => {
                self.textures.push(load_texture(&file, path)?);
                let t = self.textures.len() as u32 - 1;
                self.texture_of.insert(file, t);
                t
            }
        }))
    }
}

/// The mesh and segments built from the OBJ models so far, whether a face used the default
/// material, and whether the file's vertex colours are to be read.
#[derive(Default)]
struct BakedModels {
    mesh: Mesh,
    segments: Vec<Segment>,
    default_used: bool,
    colored: bool,
}

impl BakedModels {
    /// Appends a model with faces as one `Structure` segment (`v` flipped to `1 - v`, zero UVs
    /// without texture coordinates); a material id outside the `n_materials` of the library
    /// gets the default material, `default_index`.
    fn add_model(
        &mut self,
        model: &tobj::Model,
        n_materials: usize,
        default_index: u32,
        path: &Path,
    ) -> Result<()> {
        let m = &model.mesh;
        let nv = m.positions.len() / 3;
        if m.indices.len() < 3 {
            return Ok(());
        }
        let mat = match m.material_id {
            Some(i) if i < n_materials => i as u32,
            _ => {
                self.default_used = true;
                default_index
            }
        };
        let mesh = &mut self.mesh;
        let base = mesh.positions.len() as u32;
        let start = mesh.triangles.len() as u32;
        mesh.positions.extend(
            m.positions
                .chunks_exact(3)
                .map(|p| Vec3::new(p[0], p[1], p[2])),
        );
        if m.texcoords.len() >= nv * 2 {
            mesh.uvs.extend(
                m.texcoords
                    .chunks_exact(2)
                    .take(nv)
                    .map(|t| [t[0], 1.0 - t[1]]),
            );
        } else {
            mesh.uvs.extend(std::iter::repeat_n([0.0; 2], nv));
        }
        if self.colored && m.vertex_color.len() >= nv * 3 {
            mesh.colors.resize(base as usize, [1.0; 3]);
            mesh.colors.extend(
                m.vertex_color
                    .chunks_exact(3)
                    .take(nv)
                    .map(|c| [c[0], c[1], c[2]]),
            );
        } else if !mesh.colors.is_empty() {
            mesh.colors.resize(mesh.positions.len(), [1.0; 3]);
        }
        for t in m.indices.chunks_exact(3) {
            if t.iter().any(|&i| i as usize >= nv) {
                return Err(Error::bad_scene(
                    path,
                    format!("model {}: face index out of range", model.name),
                ));
            }
            mesh.triangles.push([base + t[0], base + t[1], base + t[2]]);
            mesh.tri_material.push(mat);
        }
        self.segments.push(Segment {
            name: model.name.clone(),
            label: SegmentLabel::Structure,
            tris: start..mesh.triangles.len() as u32,
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OBJ: &str = "\
mtllib room.mtl
o floor
v 0 0 0
v 2 0 0
v 2 0 2
v 0 0 2
vt 0 0
vt 1 0
vt 1 1
vt 0 1
usemtl tiles
f 1/1 4/4 3/3 2/2
o crate
v 0 0 0
v 1 0 0
v 1 1 0
usemtl red
f 5 6 7
";

    const MTL: &str = "\
newmtl tiles
Kd 0.9 0.8 0.7
map_Kd tiles.png
newmtl red
Kd 1 0 0
";

    fn write_obj(dir: &Path, mtl: Option<&str>, tex: bool) -> PathBuf {
        std::fs::write(dir.join("room.obj"), OBJ).unwrap();
        if let Some(m) = mtl {
            std::fs::write(dir.join("room.mtl"), m).unwrap();
        }
        if tex {
            let img = image::RgbImage::from_fn(2, 2, |x, y| {
                image::Rgb([x as u8 * 200, y as u8 * 100, 7])
            });
            img.save(dir.join("tiles.png")).unwrap();
        }
        dir.join("room.obj")
    }

    #[test]
    fn obj_with_mtl_and_texture() {
        let dir = tempfile::tempdir().unwrap();
        let s = import_obj(&write_obj(dir.path(), Some(MTL), true)).unwrap();
        assert_eq!(s.id, "room");
        assert_eq!(s.materials.len(), 2);
        assert_eq!(s.materials[0].name, "tiles");
        assert_eq!(s.materials[0].base_color, [0.9, 0.8, 0.7]);
        assert_eq!(s.materials[0].texture, Some(0));
        assert_eq!(s.materials[1].base_color, [1.0, 0.0, 0.0]);
        assert_eq!(s.materials[1].texture, None);
        assert!(s.materials.iter().all(|m| m.double_sided));
        assert_eq!(
            s.textures[0].pixels,
            [[0, 0, 7], [200, 0, 7], [0, 100, 7], [200, 100, 7]]
        );
        assert_eq!(s.mesh.triangles.len(), 3);
        assert_eq!(s.mesh.tri_material, [0, 0, 1]);
        // uv (u, 1 - v) per vertex, matched to positions
        for (p, uv) in s.mesh.positions.iter().zip(&s.mesh.uvs).take(4) {
            assert_eq!([p.x / 2.0, 1.0 - p.z / 2.0], *uv, "{p}");
        }
        assert_eq!(&s.mesh.uvs[4..], [[0.0, 0.0]; 3]);
        let names: Vec<_> = s
            .segments
            .iter()
            .map(|g| (g.name.as_str(), g.tris.clone()))
            .collect();
        assert_eq!(names, [("floor", 0..2), ("crate", 2..3)]);
    }

    #[test]
    fn obj_vertex_colours_are_kept_when_every_vertex_has_one() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("scan.obj");
        std::fs::write(
            &p,
            "v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 0 1 0 0 0.5\nv 1 0 1 0.25 0.25 0.25\nf 1 3 2\nf 2 3 4\n",
        )
        .unwrap();
        let s = import_obj(&p).unwrap();
        assert_eq!(s.mesh.colors.len(), s.mesh.positions.len());
        for (pos, c) in s.mesh.positions.iter().zip(&s.mesh.colors) {
            let want = match (pos.x, pos.z) {
                (0.0, 0.0) => [1.0, 0.0, 0.0],
                (1.0, 0.0) => [0.0, 1.0, 0.0],
                (0.0, 1.0) => [0.0, 0.0, 0.5],
                _ => [0.25; 3],
            };
            assert_eq!(*c, want, "{pos}");
        }
        // One vertex without a colour: none are used (tobj would misalign them).
        std::fs::write(&p, "v 0 0 0 1 0 0\nv 1 0 0\nv 0 0 1 0 0 1\nf 1 3 2\n").unwrap();
        assert!(import_obj(&p).unwrap().mesh.colors.is_empty());
    }

    #[test]
    fn obj_without_mtl_is_grey() {
        let dir = tempfile::tempdir().unwrap();
        let s = import_obj(&write_obj(dir.path(), None, false)).unwrap();
        assert_eq!(s.materials, [default_material()]);
        assert_eq!(s.mesh.tri_material, [0, 0, 0]);
        assert!(s.textures.is_empty());
    }

    #[test]
    fn obj_missing_texture_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = write_obj(dir.path(), Some(MTL), false);
        let err = import_obj(&path).unwrap_err();
        assert!(matches!(err, Error::BadScene { .. }));
        let msg = err.to_string();
        assert!(
            msg.contains(&*path.to_string_lossy()) && msg.contains("tiles.png"),
            "{msg}"
        );
    }

    #[test]
    fn obj_bad_inputs() {
        let dir = tempfile::tempdir().unwrap();
        let err = import_obj(&dir.path().join("none.obj")).unwrap_err();
        assert!(matches!(err, Error::Io { .. }) && err.to_string().contains("none.obj"));
        let p = dir.path().join("bad.obj");
        std::fs::write(&p, "v 0 0 0\nf 1 2 3\n").unwrap();
        let msg = import_obj(&p).unwrap_err().to_string();
        assert!(msg.contains("bad.obj"), "{msg}");
        let p = dir.path().join("empty.obj");
        std::fs::write(&p, "# nothing\n").unwrap();
        let msg = import_obj(&p).unwrap_err().to_string();
        assert!(
            msg.contains("empty.obj") && msg.contains("no faces"),
            "{msg}"
        );
    }
}
