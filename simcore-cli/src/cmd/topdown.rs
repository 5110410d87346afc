//! `simcore topdown`: a top-down map of a scene's floors with paths from a JSON file and/or the
//! shortest path between two random navigable points; a multi-storey scene also gets one map
//! per storey (`<out>_level<k>.png`, lowest first), or only the storey `--level` names.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use glam::Vec3;
use rand::SeedableRng;
use simcore::World;
use simcore::topdown::{MapMarker, MapPath, PATH_COLORS, render_topdown_level};

/// Arguments of `simcore topdown`.
#[derive(clap::Args)]
pub struct Args {
    /// Scene id or mesh file.
    #[arg(long)]
    scene: String,
    /// JSON file with a list of paths, each a list of `[x, y, z]` points.
    #[arg(long)]
    paths: Option<PathBuf>,
    /// Draw the shortest path between two random navigable points from this seed.
    #[arg(long)]
    shortest_seed: Option<u64>,
    /// Pixels per metre.
    #[arg(long, default_value_t = 40.0)]
    scale: f32,
    /// Draw only the storey at this height (metres; floors within 1 m of it).
    #[arg(long)]
    level: Option<f32>,
    /// Up axis of a mesh file: auto, y or z.
    #[arg(long, default_value_t = simcore::frame::UpAxisChoice::Auto)]
    up_axis: simcore::frame::UpAxisChoice,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
}

/// Draws the map and writes the PNG.
pub fn run(args: Args) -> Result<()> {
    let world = super::load_world_in(&args.scene, args.up_axis)?;
    let mut lines: Vec<MapPath> = Vec::new();
    let mut markers = Vec::new();
    if let Some(file) = &args.paths {
        for (i, pts) in read_paths(file)?.into_iter().enumerate() {
            lines.push(MapPath {
                points: pts,
                color: PATH_COLORS[i % PATH_COLORS.len()],
                width_px: 3.0,
            });
        }
    }
    if let Some(seed) = args.shortest_seed {
        let (line, goal) = random_shortest_path(&world, seed)?;
        markers.push(goal);
        lines.push(line);
    }
    let img = render_topdown_level(&world, &lines, &markers, args.scale, args.level);
    simcore::topdown::save_png(&img, &args.out)?;
    println!("wrote {}", args.out.display());
    let nav = world.navmesh();
    let islands = nav.islands();
    let floors = nav.floor_islands();
    let main = &islands[nav.main_island() as usize];
    println!(
        "{} islands, {} floors (main: {:.1} m², radius {:.1} m, {:.0}% covered, at {:.2} m); \
         not floors: {:.1} m² (roofs, furniture tops, ledges)",
        islands.len(),
        floors.len(),
        main.cells as f32 * nav.settings().cell_size.powi(2),
        main.radius,
        main.covered * 100.0,
        main.mean_y,
        islands
            .iter()
            .filter(|i| !i.floor)
            .map(|i| i.cells as f32)
            .sum::<f32>()
            * nav.settings().cell_size.powi(2)
    );
    let levels = nav.floor_levels();
    if args.level.is_none() && levels.len() > 1 {
        let stem = args.out.with_extension("");
        for (k, y) in levels.iter().enumerate() {
            let img = render_topdown_level(&world, &lines, &markers, args.scale, Some(*y));
            let out = PathBuf::from(format!("{}_level{k}.png", stem.display()));
            simcore::topdown::save_png(&img, &out)?;
            println!("wrote {} (storey at {y:.1} m)", out.display());
        }
    }
    Ok(())
}

/// The shortest path between two random navigable points from `seed` (printed: length and
/// corners), and a 3 m circle around its end.
fn random_shortest_path(world: &World, seed: u64) -> Result<(MapPath, MapMarker)> {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let nav = world.navmesh();
    let (a, b) = (
        nav.random_navigable_point(&mut rng),
        nav.random_navigable_point(&mut rng),
    );
    let path = world
        .paths
        .shortest_path(a, b)
        .context("the two points are not connected")?;
    println!(
        "shortest path {:.2} m, {} corners",
        path.length,
        path.points.len()
    );
    let marker = MapMarker {
        position: b,
        color: [20, 160, 60],
        radius_m: 3.0,
        filled: false,
    };
    let line = MapPath {
        points: path.points,
        color: PATH_COLORS[0],
        width_px: 3.0,
    };
    Ok((line, marker))
}

/// Reads a JSON list of paths, each a list of `[x, y, z]` points.
fn read_paths(file: &Path) -> Result<Vec<Vec<Vec3>>> {
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let raw: Vec<Vec<[f32; 3]>> = serde_json::from_str(&text)
        .with_context(|| format!("{}: expected a list of paths of [x, y, z]", file.display()))?;
    Ok(raw
        .into_iter()
        .map(|p| p.into_iter().map(Vec3::from).collect())
        .collect())
}
