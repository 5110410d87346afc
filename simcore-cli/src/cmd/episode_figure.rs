//! `simcore episode-figure`: one episode drawn as a top-down map (reference path, the expert's
//! trajectory, the goal's success circle) and a strip of the RGB frames the expert sees.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use simcore::World;
use simcore::dataset::Episode;
use simcore::expert::ExpertTrajectory;
use simcore::render::CameraConfig;
use simcore::topdown::{MapMarker, MapPath, PATH_COLORS, render_topdown};

use super::SplitArgs;

/// Arguments of `simcore episode-figure`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    split: SplitArgs,
    /// Episode id (default: the first).
    #[arg(long)]
    episode: Option<String>,
    /// Frames in the strip.
    #[arg(long, default_value_t = 8)]
    frames: usize,
    /// Output prefix: writes `<prefix>_topdown.png` and `<prefix>_frames.png`.
    #[arg(long)]
    out: PathBuf,
}

/// Rolls the expert out on the episode and writes both images.
pub fn run(args: Args) -> Result<()> {
    let (b, split) = args.split.read()?;
    let ds = &split.dataset;
    let ep = match &args.episode {
        Some(id) => ds
            .episodes
            .iter()
            .find(|e| &e.episode_id == id)
            .with_context(|| format!("no episode {id:?} in {}", args.split.split))?,
        None => ds.episodes.first().context("the split has no episodes")?,
    };
    let world = b.scenes.world(&ep.scene_id, &b.navmesh)?;
    if let Some(problem) = simcore::evaluate::Reachability::of(&world, ep).problem() {
        eprintln!("warning: {problem}");
    }
    let goal = simcore::evaluate::first_goal(ep)?;
    let t = simcore::expert::rollout(&world.paths, ep.start_pose(), goal, &b.motion, &b.expert);
    let map_path = PathBuf::from(format!("{}_topdown.png", args.out.display()));
    save_map(&world, ep, &t, &map_path)?;
    let strip_path = PathBuf::from(format!("{}_frames.png", args.out.display()));
    let picks = save_strip(&world, &t, args.frames, &strip_path)?;
    println!(
        "episode {} ({}): {}",
        ep.episode_id, ep.scene_id, ep.instruction.instruction_text
    );
    println!(
        "wrote {} and {} (frames at steps {picks:?} of {})",
        map_path.display(),
        strip_path.display(),
        t.actions.len()
    );
    Ok(())
}

/// The top-down map: reference path (thick), the expert's trajectory (thin), the goal's 3 m
/// success circle.
fn save_map(world: &World, ep: &Episode, t: &ExpertTrajectory, path: &Path) -> Result<()> {
    let lines = [
        MapPath {
            points: ep.reference_path.clone(),
            color: PATH_COLORS[0],
            width_px: 4.0,
        },
        MapPath {
            points: t.locations(),
            color: PATH_COLORS[2],
            width_px: 2.0,
        },
    ];
    let markers = [MapMarker {
        position: ep.goals[0].position,
        color: PATH_COLORS[0],
        radius_m: 3.0,
        filled: false,
    }];
    let map = render_topdown(world, &lines, &markers, 40.0);
    simcore::topdown::save_png(&map, path)?;
    Ok(())
}

/// `frames` evenly spaced frames along the trajectory at the agent's 64x64, side by side with
/// 2 px gaps, scaled up 2x; returns the pose indices drawn.
fn save_strip(
    world: &World,
    t: &ExpertTrajectory,
    frames: usize,
    path: &Path,
) -> Result<Vec<usize>> {
    let cam = CameraConfig::default();
    let n = frames.clamp(1, t.poses.len());
    let picks: Vec<usize> = (0..n)
        .map(|i| i * (t.poses.len() - 1) / (n - 1).max(1))
        .collect();
    let (w, h) = (cam.width, cam.height);
    let mut strip = image::RgbImage::new(w * n as u32 + 2 * (n as u32 - 1), h);
    for (k, &i) in picks.iter().enumerate() {
        let f = world.renderer.render(&t.poses[i], &cam);
        let img = image::RgbImage::from_raw(w, h, f.rgb).context("frame size")?;
        image::imageops::overlay(&mut strip, &img, (k as u32 * (w + 2)) as i64, 0);
    }
    let strip = image::imageops::resize(
        &strip,
        strip.width() * 2,
        h * 2,
        image::imageops::FilterType::Nearest,
    );
    strip
        .save(path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(picks)
}
