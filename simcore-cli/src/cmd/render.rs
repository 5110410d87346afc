//! `simcore render`: the forward RGB view (and optionally depth, or the RGB-D observation an
//! RGB-D policy sees) from a pose, to PNG.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use glam::Vec3;
use rand::SeedableRng;
use simcore::render::CameraConfig;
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
    /// Also write depth to this PNG: grey as an RGB-D policy sees it (metres × 25.5, white
    /// at 10 m and beyond).
    #[arg(long)]
    depth_out: Option<PathBuf>,
    /// Also write the RGB-D observation to this PNG, depth in its alpha channel: the frame
    /// `learner serve` takes for a policy that sees depth.
    #[arg(long)]
    observation_out: Option<PathBuf>,
}

/// Renders the view and writes the PNG(s).
pub fn run(args: Args) -> Result<()> {
    let world = load_world(&args.scene)?;
    let pose = agent_pose(&world, &args)?;
    let cam = CameraConfig {
        width: args.width,
        height: args.height,
        hfov_deg: args.hfov,
        depth: args.depth_out.is_some() || args.observation_out.is_some(),
        ..Default::default()
    };
    cam.validate()
        .map_err(|p| anyhow::anyhow!("bad camera: {}", p.join("; ")))?;
    let frame = world.renderer.render(&pose, &cam);
    frame.save_png(&args.out)?;
    if cam.depth {
        let rgbd = frame.observation(true).context("rendering depth")?;
        if let Some(path) = &args.depth_out {
            let grey: Vec<u8> = rgbd.chunks_exact(4).map(|px| px[3]).collect();
            save(path, &grey, &cam, image::ColorType::L8)?;
        }
        if let Some(path) = &args.observation_out {
            save(path, &rgbd, &cam, image::ColorType::Rgba8)?;
        }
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

/// Writes `bytes` as a PNG of the camera's size.
fn save(path: &Path, bytes: &[u8], cam: &CameraConfig, color: image::ColorType) -> Result<()> {
    image::save_buffer(path, bytes, cam.width, cam.height, color)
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
