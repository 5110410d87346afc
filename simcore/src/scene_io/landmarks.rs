//! Landmarks from the names a foreign mesh carries. Modelled scenes (Blender, SketchUp, asset
//! kits) name their nodes and materials ("Sofa.001", "dining_table_oak", "Fridge"); a scene
//! without simcore's annotations gets an object for every segment whose node name — or, failing
//! that, whose main material's name — contains a category of the furniture catalogue as whole
//! words, so instructions can name it. Its colour is a colour word in those names, else the
//! named colour nearest to the material's base colour; its box is that of its triangles, in the
//! scene's (already Y-up) frame. Scans and MP3D meshes carry no such names and stay
//! unannotated (instructions then speak of directions and distances).

use glam::Vec3;

use crate::catalog::{CATEGORIES, COLORS};
use crate::scene::{Object, Scene, SegmentLabel};

/// Adds an [`Object`] for every nameable segment of a scene that has no objects; returns how
/// many were added.
pub fn annotate_from_names(scene: &mut Scene) -> usize {
    if !scene.objects.is_empty() {
        return 0;
    }
    let mut added = 0;
    for i in 0..scene.segments.len() {
        let seg = &scene.segments[i];
        if seg.tris.is_empty() || seg.label != SegmentLabel::Structure {
            continue;
        }
        let material = main_material(scene, i);
        let material_name = material.map_or("", |m| scene.materials[m as usize].name.as_str());
        let Some(category) = category_in(&seg.name).or_else(|| category_in(material_name)) else {
            continue;
        };
        let color = color_in(&seg.name)
            .or_else(|| color_in(material_name))
            .unwrap_or_else(|| {
                nearest_color(material.map_or([0.6; 3], |m| scene.materials[m as usize].base_color))
            });
        let (lo, hi) = bounds(scene, i);
        let id = scene.objects.len() as u32;
        scene.objects.push(Object {
            id,
            category: category.to_string(),
            color: color.to_string(),
            room: None,
            aabb_min: lo,
            aabb_max: hi,
        });
        scene.segments[i].label = SegmentLabel::Object(id);
        added += 1;
    }
    added
}

/// Lower-cased words of a name: runs of letters (digits, `_`, `.`, `-` separate).
fn words(name: &str) -> String {
    let w: Vec<String> = name
        .split(|c: char| !c.is_alphabetic())
        .filter(|w| !w.is_empty())
        .map(|w| w.to_lowercase())
        .collect();
    format!(" {} ", w.join(" "))
}

/// The candidates named in `name` as whole words.
fn named_in(
    name: &str,
    candidates: impl Iterator<Item = &'static str>,
) -> impl Iterator<Item = &'static str> {
    let w = words(name);
    candidates.filter(move |c| w.contains(&format!(" {c} ")))
}

/// The longest catalogue category named in `name`.
fn category_in(name: &str) -> Option<&'static str> {
    named_in(name, CATEGORIES.iter().map(|c| c.name)).max_by_key(|c| c.len())
}

/// The first catalogue colour named in `name`.
fn color_in(name: &str) -> Option<&'static str> {
    named_in(name, COLORS.iter().map(|c| c.name)).next()
}

/// The named colour nearest to a linear RGB colour.
fn nearest_color(rgb: [f32; 3]) -> &'static str {
    let d = |c: [f32; 3]| (0..3).map(|k| (c[k] - rgb[k]).powi(2)).sum::<f32>();
    COLORS
        .iter()
        .min_by(|a, b| d(a.linear).total_cmp(&d(b.linear)))
        .map_or("grey", |c| c.name)
}

/// The material most of segment `i`'s triangles use.
fn main_material(scene: &Scene, i: usize) -> Option<u32> {
    let mut counts = std::collections::BTreeMap::<u32, u32>::new();
    for t in scene.segments[i].tris.clone() {
        *counts
            .entry(scene.mesh.tri_material[t as usize])
            .or_default() += 1;
    }
    counts
        .into_iter()
        .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
        .map(|(m, _)| m)
}

fn bounds(scene: &Scene, i: usize) -> (Vec3, Vec3) {
    let mut lo = Vec3::splat(f32::INFINITY);
    let mut hi = Vec3::splat(f32::NEG_INFINITY);
    for t in scene.segments[i].tris.clone() {
        for p in scene.mesh.corners(t as usize) {
            lo = lo.min(p);
            hi = hi.max(p);
        }
    }
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_match_whole_words_longest_first() {
        assert_eq!(category_in("Sofa.001"), Some("sofa"));
        assert_eq!(category_in("dining_table_oak"), Some("dining table"));
        assert_eq!(category_in("office-chair 2"), Some("office chair"));
        assert_eq!(
            category_in("Bedroom_floor"),
            None,
            "bed is not a word of bedroom"
        );
        assert_eq!(category_in("mesh_0"), None);
        assert_eq!(color_in("Red_Sofa"), Some("red"));
        assert_eq!(nearest_color([0.55, 0.05, 0.03]), "red");
    }
}
