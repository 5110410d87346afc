//! Scene frames: which way is up in a mesh file, and the one rotation that brings a Z-up mesh
//! into habitat's Y-up frame, where navmesh, renders, metrics and episode files all live.
//!
//! habitat-sim treats every `.glb` stage as a Matterport3D mesh with gravity −Z unless a stage
//! config says otherwise, and rotates it so that a mesh point (x, y, z) lands at (x, z, −y);
//! R2R-CE and RxR-CE positions are in that rotated frame. glTF's own convention (and Blender's,
//! trimesh's, simcore's exports) is Y-up. [`UpAxisChoice::Auto`] decides per scene file, first
//! rule that applies:
//!
//! 1. a habitat stage config beside the mesh (`<stem>.stage_config.json`) with `"up"` of
//!    `[0, 1, 0]` or `[0, 0, 1]` gives that axis — habitat's own per-scene override;
//! 2. a glTF simcore wrote is Y-up (its exports never rotate);
//! 3. a `.glb` inside a habitat scene dataset (a path component `mp3d`, `hm3d…` or `gibson…`,
//!    e.g. `mp3d/<scan>/<scan>.glb`) is Z-up, rotated exactly as habitat does;
//! 4. anything else follows glTF's spec (and the OBJ habit): Y-up.
//!
//! An explicit [`UpAxisChoice::Y`] or [`UpAxisChoice::Z`] (config key `up_axis`, CLI flag
//! `--up-axis`) overrides all four for every scene it applies to.

use std::path::Path;

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::scene::Scene;

/// The up axis of a mesh file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpAxis {
    /// +Y is up (glTF's spec; habitat's world frame): loaded as is.
    Y,
    /// +Z is up (Matterport3D, HM3D, Gibson `.glb`): rotated by (x, y, z) → (x, z, −y).
    Z,
}

/// How the up axis of scene files is chosen (config `up_axis`, CLI `--up-axis`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpAxisChoice {
    /// Per file, by the rules in this module's documentation (the default).
    #[default]
    Auto,
    /// Every file is Y-up.
    Y,
    /// Every file is Z-up.
    Z,
}

impl std::str::FromStr for UpAxisChoice {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "y" => Ok(Self::Y),
            "z" => Ok(Self::Z),
            other => Err(format!("up axis {other:?} is not one of auto, y, z")),
        }
    }
}

impl std::fmt::Display for UpAxisChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Auto => "auto",
            Self::Y => "y",
            Self::Z => "z",
        })
    }
}

/// The up axis chosen for one file and the rule that chose it (for logs and reports).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameDecision {
    /// The axis.
    pub up: UpAxis,
    /// Which rule decided, in words.
    pub rule: String,
}

/// Scene dataset directory names habitat ships as Z-up `.glb` stages.
const Z_UP_DATASETS: [&str; 3] = ["mp3d", "hm3d", "gibson"];

/// Decides the up axis of the mesh file at `path` (see the module docs). `written_by_simcore`
/// says whether the file carries simcore's format marker. Fails only on a malformed stage
/// config, naming it.
pub fn decide_up_axis(
    path: &Path,
    choice: UpAxisChoice,
    written_by_simcore: bool,
) -> Result<FrameDecision> {
    let decided = |up, rule: &str| {
        Ok(FrameDecision {
            up,
            rule: rule.to_string(),
        })
    };
    match choice {
        UpAxisChoice::Y => return decided(UpAxis::Y, "up_axis = \"y\""),
        UpAxisChoice::Z => return decided(UpAxis::Z, "up_axis = \"z\""),
        UpAxisChoice::Auto => {}
    }
    if let Some((config, up)) = stage_config_up(path)? {
        return decided(up, &format!("habitat stage config {}", config.display()));
    }
    if written_by_simcore {
        return decided(UpAxis::Y, "written by simcore (Y-up)");
    }
    let is_glb = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("glb"));
    let in_z_up_dataset = path.components().any(|c| {
        let name = c.as_os_str().to_string_lossy().to_ascii_lowercase();
        Z_UP_DATASETS.iter().any(|d| name.starts_with(d))
    });
    if is_glb && in_z_up_dataset {
        return decided(
            UpAxis::Z,
            "a .glb in a habitat scene dataset (mp3d/hm3d/gibson: Z-up, habitat's rule)",
        );
    }
    decided(UpAxis::Y, "glTF/OBJ default (Y-up)")
}

/// The `up` of a habitat stage config beside `mesh` (`<stem>.stage_config.json`; for
/// `x.basis.glb` also `x.stage_config.json`), if there is one.
fn stage_config_up(mesh: &Path) -> Result<Option<(std::path::PathBuf, UpAxis)>> {
    let Some(name) = mesh.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return Ok(None);
    };
    let dir = mesh.parent().unwrap_or(Path::new(""));
    let mut stems = vec![name.rsplit_once('.').map_or(name.as_str(), |(s, _)| s)];
    if let Some(s) = name.split_once('.').map(|(s, _)| s) {
        stems.push(s);
    }
    stems.dedup();
    for stem in stems {
        let config = dir.join(format!("{stem}.stage_config.json"));
        if !config.is_file() {
            continue;
        }
        let bad = |why: String| Error::BadConfig {
            origin: config.display().to_string(),
            problems: vec![why],
        };
        let text = std::fs::read_to_string(&config).map_err(|e| Error::io(&config, e))?;
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(format!("invalid JSON: {e}")))?;
        let Some(up) = value.get("up") else {
            continue;
        };
        let up: [f32; 3] = serde_json::from_value(up.clone())
            .map_err(|e| bad(format!("field `up`: {e} (expected [x, y, z])")))?;
        let axis = match up {
            [0.0, 1.0, 0.0] => UpAxis::Y,
            [0.0, 0.0, 1.0] => UpAxis::Z,
            other => {
                return Err(bad(format!(
                    "field `up`: {other:?} is not supported (only [0, 1, 0] and [0, 0, 1])"
                )));
            }
        };
        return Ok(Some((config, axis)));
    }
    Ok(None)
}

/// habitat's rotation of a Z-up mesh point into its Y-up frame: (x, y, z) → (x, z, −y).
#[inline]
pub fn z_up_to_y_up(p: Vec3) -> Vec3 {
    Vec3::new(p.x, p.z, -p.y)
}

/// Brings `scene` from `up`'s frame into the Y-up frame (nothing to do for [`UpAxis::Y`]).
///
/// The rotation is proper (determinant +1), so triangle winding and texture coordinates stay
/// valid. Object boxes stay axis-aligned and are rotated too. Room footprints are XZ polygons
/// of a Y-up frame and have no meaning in a Z-up file: a Z-up scene with rooms loses them, with
/// a warning (only simcore's own files carry rooms, and those are Y-up).
pub fn to_y_up(scene: &mut Scene, up: UpAxis) {
    if up == UpAxis::Y {
        return;
    }
    for p in &mut scene.mesh.positions {
        *p = z_up_to_y_up(*p);
    }
    for o in &mut scene.objects {
        let (a, b) = (z_up_to_y_up(o.aabb_min), z_up_to_y_up(o.aabb_max));
        o.aabb_min = a.min(b);
        o.aabb_max = a.max(b);
    }
    if !scene.rooms.is_empty() {
        tracing::warn!(
            scene = %scene.id,
            rooms = scene.rooms.len(),
            "room annotations dropped: they have no meaning in a Z-up file"
        );
        scene.rooms.clear();
        for s in &mut scene.segments {
            if matches!(s.label, crate::scene::SegmentLabel::Room(_)) {
                s.label = crate::scene::SegmentLabel::Structure;
            }
        }
        for o in &mut scene.objects {
            o.room = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rotation_is_habitats() {
        // A Z-up point one metre up lands one metre up in Y; +Y (MP3D's front) becomes −Z.
        assert_eq!(
            z_up_to_y_up(Vec3::new(1.0, 2.0, 3.0)),
            Vec3::new(1.0, 3.0, -2.0)
        );
        assert_eq!(z_up_to_y_up(Vec3::Z), Vec3::Y);
        assert_eq!(z_up_to_y_up(Vec3::Y), -Vec3::Z);
    }

    #[test]
    fn auto_rule_by_path_marker_and_stage_config() {
        let d = |p: &str, ours| decide_up_axis(Path::new(p), UpAxisChoice::Auto, ours).unwrap();
        assert_eq!(d("scenes/mp3d/abc/abc.glb", false).up, UpAxis::Z);
        assert_eq!(
            d("data/scene_datasets/hm3d/val/00800-x/x.basis.glb", false).up,
            UpAxis::Z
        );
        assert_eq!(d("scenes/mp3d/abc/abc.glb", true).up, UpAxis::Y);
        assert_eq!(d("scenes/mine/kitchen.glb", false).up, UpAxis::Y);
        assert_eq!(d("scenes/mp3d/abc/abc.obj", false).up, UpAxis::Y);
        let explicit = decide_up_axis(Path::new("a/kitchen.glb"), UpAxisChoice::Z, true).unwrap();
        assert_eq!(explicit.up, UpAxis::Z);

        let dir = tempfile::tempdir().unwrap();
        let mesh = dir.path().join("room.glb");
        std::fs::write(
            dir.path().join("room.stage_config.json"),
            r#"{"up": [0, 0, 1]}"#,
        )
        .unwrap();
        let got = decide_up_axis(&mesh, UpAxisChoice::Auto, false).unwrap();
        assert_eq!(got.up, UpAxis::Z);
        assert!(got.rule.contains("room.stage_config.json"), "{}", got.rule);
        std::fs::write(
            dir.path().join("room.stage_config.json"),
            r#"{"up": [1, 0, 0]}"#,
        )
        .unwrap();
        let e = decide_up_axis(&mesh, UpAxisChoice::Auto, false)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("room.stage_config.json") && e.contains("up"),
            "{e}"
        );
        assert_eq!("Z".parse::<UpAxisChoice>().unwrap(), UpAxisChoice::Z);
        assert!("x".parse::<UpAxisChoice>().is_err());
    }
}
