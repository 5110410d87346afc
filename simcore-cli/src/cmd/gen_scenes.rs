//! `simcore gen-scenes`: procedural apartments of a split written as `.glb` files under
//! `<out>/procgen/<split>/`, optionally with a top-down map PNG beside each.

use std::path::PathBuf;

use anyhow::{Context, Result};
use simcore::World;
use simcore::navmesh::NavMeshSettings;
use simcore::procgen::{ProcgenConfig, Split, generate_split_scene, scene_id};
use simcore::topdown::render_topdown;

use super::progress_bar;

/// Arguments of `simcore gen-scenes`.
#[derive(clap::Args)]
pub struct Args {
    /// Split: train, val_seen (same scenes as train), val_unseen or test.
    #[arg(long, default_value = "train")]
    split: String,
    /// How many scenes.
    #[arg(long, default_value_t = 10)]
    count: u32,
    /// First scene index.
    #[arg(long, default_value_t = 0)]
    start: u32,
    /// Output directory; scenes go to `<out>/procgen/<split>/<index>.glb`.
    #[arg(long)]
    out: PathBuf,
    /// Also write a top-down map PNG next to each scene.
    #[arg(long)]
    maps: bool,
}

/// Generates and writes the scenes.
pub fn run(args: Args) -> Result<()> {
    let Args {
        split,
        count,
        start,
        out,
        maps,
    } = args;
    let split: Split = split.parse().map_err(|e| anyhow::anyhow!("--split: {e}"))?;
    let pb = progress_bar(count as u64, "generating");
    for index in start..start + count {
        // Generated here rather than through a SceneSource: the scene itself is written out.
        let scene = generate_split_scene(split, index, &ProcgenConfig::default());
        let path = out.join(format!("{}.glb", scene_id(split, index)));
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        simcore::save_scene(&scene, &path)?;
        if maps {
            let world = World::build(scene, &NavMeshSettings::default())?;
            let img = render_topdown(&world, &[], &[], 30.0);
            simcore::topdown::save_png(&img, &path.with_extension("png"))?;
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    println!("wrote {count} {split} scenes under {}", out.display());
    Ok(())
}
