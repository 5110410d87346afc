//! `simcore render`: the forward RGB view (and optionally depth) from a pose, to PNG.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use glam::Vec3;
use rand::SeedableRng;
use simcore::render::{CameraConfig, Frame};
use simcore::{Pose, World};

use super::load_world;

/// Arguments of `simcore render`.
#[derive(clap::Args)]
pub struct Args {
    /// Scene id (`procgen/<split>/<index>`) or mesh file (.glb, .gltf, .obj).
    #[arg(long)]
    scene: String,
    /// Agent position `x,y,z` (default: a random navigable point from --seed).
    #[arg(long, value_parser = parse_vec3)]
    pos: Option<Vec3>,
    /// Heading in degrees, counter-clockwise from -Z.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    yaw: f32,
    /// Seed for the random pose when --pos is not given.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Image width.
    #[arg(long, default_value_t = 256)]
    width: u32,
    /// Image height.
    #[arg(long, default_value_t = 256)]
    height: u32,
    /// Horizontal field of view in degrees.
    #[arg(long, default_value_t = 90.0)]
    hfov: f32,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Also write depth (0–10 m as grey) to this PNG.
    #[arg(long)]
    depth_out: Option<PathBuf>,
}

/// Renders the view and writes the PNG(s).
pub fn run(args: Args) -> Result<()> {
    let world = load_world(&args.scene)?;
    let pose = agent_pose(&world, &args)?;
    let cam = CameraConfig {
        width: args.width,
        height: args.height,
        hfov_deg: args.hfov,
        depth: args.depth_out.is_some(),
        ..Default::default()
    };
    cam.validate()
        .map_err(|p| anyhow::anyhow!("bad camera: {}", p.join("; ")))?;
    let frame = world.renderer.render(&pose, &cam);
    frame.save_png(&args.out)?;
    if let Some(path) = &args.depth_out {
        save_depth(&frame, path, &cam)?;
    }
    println!(
        "rendered {} at ({:.2}, {:.2}, {:.2}) yaw {:.1}° to {}",
        args.scene,
        pose.position.x,
        pose.position.y,
        pose.position.z,
        pose.yaw.to_degrees(),
        args.out.display()
    );
    Ok(())
}

/// `--pos` snapped to the navmesh, or a random navigable point from `--seed`; facing `--yaw`.
fn agent_pose(world: &World, args: &Args) -> Result<Pose> {
    let yaw = args.yaw.to_radians();
    match args.pos {
        Some(p) => {
            let Some(snapped) = world.navmesh().snap_point(p) else {
                bail!("--pos {p} is not near navigable space in {}", args.scene)
            };
            Ok(Pose::new(snapped, yaw))
        }
        None => {
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(args.seed);
            Ok(Pose::new(
                world.navmesh().random_navigable_point(&mut rng),
                yaw,
            ))
        }
    }
}

/// Writes the frame's depth as 8-bit grey, 0 (at the camera) to 255 (10 m and beyond).
fn save_depth(frame: &Frame, path: &Path, cam: &CameraConfig) -> Result<()> {
    let Some(depth) = &frame.depth else {
        return Ok(());
    };
    let grey: Vec<u8> = depth
        .iter()
        .map(|d| ((d / 10.0).clamp(0.0, 1.0) * 255.0) as u8)
        .collect();
    image::save_buffer(path, &grey, cam.width, cam.height, image::ColorType::L8)
        .with_context(|| format!("writing {}", path.display()))
}

/// Parses `x,y,z`.
fn parse_vec3(s: &str) -> std::result::Result<Vec3, String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>().map_err(|e| format!("{p:?}: {e}")))
        .collect::<std::result::Result<_, _>>()?;
    match v.as_slice() {
        [x, y, z] => Ok(Vec3::new(*x, *y, *z)),
        _ => Err(format!("expected x,y,z, got {s:?}")),
    }
}
