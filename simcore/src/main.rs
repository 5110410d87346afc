//! The `simcore` command line: generate scenes, render observations and top-down maps, and
//! benchmark the simulator.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use glam::Vec3;
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use simcore::datagen::{DatasetConfig, split_files};
use simcore::dataset::{EpisodeDataset, GtEpisode};
use simcore::metrics::{DtwMode, MetricsConfig};
use simcore::navmesh::NavMeshSettings;
use simcore::procgen::{ProcgenConfig, Split, generate_split_scene, scene_id};
use simcore::render::CameraConfig;
use simcore::source::SceneSource;
use simcore::topdown::{MapMarker, MapPath, PATH_COLORS, render_topdown};
use simcore::{Pose, World};

#[derive(Parser)]
#[command(
    name = "simcore",
    version,
    about = "The activevln-rs continuous VLN simulator"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate procedural apartments of a split and write them as .glb files.
    GenScenes {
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
    },
    /// Render the forward view from a pose to PNG.
    Render {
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
    },
    /// Draw a top-down map of a scene with paths.
    Topdown {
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
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
    /// Generate a VLN-CE-format dataset from a config (skipped when the same config's files exist).
    GenDataset {
        /// Dataset config (TOML), e.g. configs/dataset_quickstart.toml.
        #[arg(long)]
        config: PathBuf,
        /// Regenerate even when the files for this config exist.
        #[arg(long)]
        force: bool,
    },
    /// Print counts and distributions of a dataset's splits.
    DatasetStats {
        /// Dataset directory (holding `<split>/<split>.json.gz`).
        #[arg(long)]
        dataset: PathBuf,
    },
    /// Write the expert's trajectories on a split as R2R-CE predictions.
    ExpertPredictions {
        /// Dataset directory.
        #[arg(long)]
        dataset: PathBuf,
        /// Split name.
        #[arg(long, default_value = "val_unseen")]
        split: String,
        /// Directory that file scene ids are relative to.
        #[arg(long)]
        scenes_dir: Option<PathBuf>,
        /// Output JSON.
        #[arg(long)]
        out: PathBuf,
    },
    /// Score R2R-CE predictions against a dataset split with the VLN-CE metrics.
    EvalPredictions {
        /// Dataset directory.
        #[arg(long)]
        dataset: PathBuf,
        /// Split name.
        #[arg(long, default_value = "val_unseen")]
        split: String,
        /// Predictions JSON (`{episode_id: [{position, heading, stop}, ...]}`).
        #[arg(long)]
        predictions: PathBuf,
        /// Directory that file scene ids are relative to.
        #[arg(long)]
        scenes_dir: Option<PathBuf>,
        /// Use VLN-CE's approximate fastdtw (radius 1) for nDTW instead of exact DTW.
        #[arg(long)]
        fastdtw: bool,
        /// Write per-episode metrics and means here as JSON.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Draw one episode: a top-down map with its reference path and the expert's trajectory,
    /// and a strip of the RGB frames the expert sees.
    EpisodeFigure {
        /// Dataset directory.
        #[arg(long)]
        dataset: PathBuf,
        /// Split name.
        #[arg(long, default_value = "val_unseen")]
        split: String,
        /// Episode id (default: the first).
        #[arg(long)]
        episode: Option<String>,
        /// Frames in the strip.
        #[arg(long, default_value_t = 8)]
        frames: usize,
        /// Output prefix: writes `<prefix>_topdown.png` and `<prefix>_frames.png`.
        #[arg(long)]
        out: PathBuf,
    },
    /// Measure render, motion and geodesic throughput on generated apartments.
    Bench {
        /// Number of train apartments.
        #[arg(long, default_value_t = 5)]
        scenes: u32,
        /// Frames per resolution per scene.
        #[arg(long, default_value_t = 2000)]
        frames: usize,
        /// Random actions per scene.
        #[arg(long, default_value_t = 20_000)]
        steps: usize,
        /// Start/goal pairs per scene.
        #[arg(long, default_value_t = 200)]
        pairs: usize,
    },
}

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

fn progress_bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} ({eta})")
            .expect("static template")
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

fn load_world(spec: &str) -> Result<World> {
    let scene = SceneSource::default()
        .load(spec)
        .with_context(|| format!("loading scene {spec}"))?;
    World::build(scene, &NavMeshSettings::default())
        .with_context(|| format!("building scene {spec}"))
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::GenScenes {
            split,
            count,
            start,
            out,
            maps,
        } => {
            let split: Split = split.parse().map_err(|e| anyhow::anyhow!("--split: {e}"))?;
            let pb = progress_bar(count as u64, "generating");
            for index in start..start + count {
                let scene = generate_split_scene(split, index, &ProcgenConfig::default());
                let path = out.join(format!("{}.glb", scene_id(split, index)));
                if let Some(dir) = path.parent() {
                    std::fs::create_dir_all(dir)
                        .with_context(|| format!("creating {}", dir.display()))?;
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
        }
        Command::Render {
            scene,
            pos,
            yaw,
            seed,
            width,
            height,
            hfov,
            out,
            depth_out,
        } => {
            let world = load_world(&scene)?;
            let pose = match pos {
                Some(p) => {
                    let Some(snapped) = world.navmesh().snap_point(p) else {
                        bail!("--pos {p} is not near navigable space in {scene}")
                    };
                    Pose::new(snapped, yaw.to_radians())
                }
                None => {
                    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
                    Pose::new(
                        world.navmesh().random_navigable_point(&mut rng),
                        yaw.to_radians(),
                    )
                }
            };
            let cam = CameraConfig {
                width,
                height,
                hfov_deg: hfov,
                depth: depth_out.is_some(),
                ..Default::default()
            };
            cam.validate()
                .map_err(|p| anyhow::anyhow!("bad camera: {}", p.join("; ")))?;
            let frame = world.renderer.render(&pose, &cam);
            frame.save_png(&out)?;
            if let (Some(path), Some(depth)) = (depth_out, &frame.depth) {
                let grey: Vec<u8> = depth
                    .iter()
                    .map(|d| ((d / 10.0).clamp(0.0, 1.0) * 255.0) as u8)
                    .collect();
                image::save_buffer(&path, &grey, width, height, image::ColorType::L8)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            println!(
                "rendered {scene} at ({:.2}, {:.2}, {:.2}) yaw {:.1}° to {}",
                pose.position.x,
                pose.position.y,
                pose.position.z,
                pose.yaw.to_degrees(),
                out.display()
            );
        }
        Command::Topdown {
            scene,
            paths,
            shortest_seed,
            scale,
            out,
        } => {
            let world = load_world(&scene)?;
            let mut lines: Vec<MapPath> = Vec::new();
            let mut markers = Vec::new();
            if let Some(file) = paths {
                for (i, pts) in read_paths(&file)?.into_iter().enumerate() {
                    lines.push(MapPath {
                        points: pts,
                        color: PATH_COLORS[i % PATH_COLORS.len()],
                        width_px: 3.0,
                    });
                }
            }
            if let Some(seed) = shortest_seed {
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
                markers.push(MapMarker {
                    position: b,
                    color: [20, 160, 60],
                    radius_m: 3.0,
                    filled: false,
                });
                lines.push(MapPath {
                    points: path.points,
                    color: PATH_COLORS[0],
                    width_px: 3.0,
                });
            }
            let img = render_topdown(&world, &lines, &markers, scale);
            simcore::topdown::save_png(&img, &out)?;
            println!("wrote {}", out.display());
        }
        Command::GenDataset { config, force } => {
            let cfg = DatasetConfig::load(&config)?;
            let total: u64 = cfg.splits.iter().map(|s| s.scenes as u64).sum();
            let pb = progress_bar(total, "scenes");
            let report = simcore::datagen::generate(&cfg, force, &|done, _| pb.set_position(done))?;
            pb.finish_and_clear();
            let verb = if report.cached {
                "already there (same config)"
            } else {
                "written"
            };
            println!("dataset {} {verb}: {}", cfg.name, cfg.out_dir.display());
            for (split, scenes, paths, episodes) in &report.splits {
                println!(
                    "  {split:<11} {scenes:>4} scenes {paths:>6} paths {episodes:>7} episodes"
                );
            }
            println!("  vocabulary {} words", report.vocab_size);
        }
        Command::DatasetStats { dataset } => print!("{}", dataset_stats(&dataset)?),
        Command::ExpertPredictions {
            dataset,
            split,
            scenes_dir,
            out,
        } => {
            let (ds, _) = read_split(&dataset, &split)?;
            let cfg = dataset_config_of(&dataset)?;
            let source = SceneSource {
                scenes_dir,
                procgen: cfg.procgen.clone(),
            };
            let worlds = simcore::evaluate::load_worlds(&ds.episodes, &source, &cfg.navmesh)?;
            let preds =
                simcore::evaluate::expert_predictions(&ds, &worlds, &cfg.motion, &cfg.expert);
            simcore::dataset::write_predictions(&out, &preds)?;
            println!(
                "wrote the expert's predictions for {} episodes to {}",
                preds.len(),
                out.display()
            );
        }
        Command::EvalPredictions {
            dataset,
            split,
            predictions,
            scenes_dir,
            fastdtw,
            out,
        } => {
            let (ds, gt) = read_split(&dataset, &split)?;
            let cfg = dataset_config_of(&dataset)?;
            let preds = simcore::dataset::read_predictions(&predictions)?;
            let source = SceneSource {
                scenes_dir,
                procgen: cfg.procgen.clone(),
            };
            let worlds = simcore::evaluate::load_worlds(&ds.episodes, &source, &cfg.navmesh)?;
            let mcfg = MetricsConfig {
                dtw_mode: if fastdtw {
                    DtwMode::VLNCE
                } else {
                    DtwMode::Exact
                },
                ..Default::default()
            };
            let ev = simcore::evaluate::evaluate(&ds, &gt, &preds, &predictions, &worlds, mcfg)?;
            let s = &ev.summary;
            println!(
                "{split}: {} episodes, nDTW by {}",
                s.episodes,
                if fastdtw {
                    "fastdtw (radius 1)"
                } else {
                    "exact DTW"
                }
            );
            println!(
                "  {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>7} {:>6}",
                "NE", "OSR", "SR", "SPL", "nDTW", "SDTW", "PL", "steps"
            );
            println!(
                "  {:>6.2} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>7.2} {:>6.1}",
                s.distance_to_goal,
                s.oracle_success,
                s.success,
                s.spl,
                s.ndtw,
                s.sdtw,
                s.path_length,
                s.steps_taken
            );
            if s.distance_to_goal_infinite > 0 {
                println!(
                    "  ({} episodes ended where the goal is unreachable; NE averages the others)",
                    s.distance_to_goal_infinite
                );
            }
            if let Some(path) = out {
                let text = serde_json::to_string_pretty(&ev).context("encoding results")?;
                std::fs::write(&path, text)
                    .with_context(|| format!("writing {}", path.display()))?;
                println!("wrote {}", path.display());
            }
        }
        Command::EpisodeFigure {
            dataset,
            split,
            episode,
            frames,
            out,
        } => {
            let (ds, _) = read_split(&dataset, &split)?;
            let cfg = dataset_config_of(&dataset)?;
            let ep = match &episode {
                Some(id) => ds
                    .episodes
                    .iter()
                    .find(|e| &e.episode_id == id)
                    .with_context(|| format!("no episode {id:?} in {split}"))?,
                None => ds.episodes.first().context("the split has no episodes")?,
            };
            let source = SceneSource {
                scenes_dir: None,
                procgen: cfg.procgen.clone(),
            };
            let world = World::build(source.load(&ep.scene_id)?, &cfg.navmesh)?;
            let goal = ep.goals[0].position;
            let t = simcore::expert::rollout(
                &world.paths,
                ep.start_pose(),
                goal,
                &cfg.motion,
                &cfg.expert,
            );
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
                position: goal,
                color: PATH_COLORS[0],
                radius_m: 3.0,
                filled: false,
            }];
            let map = render_topdown(&world, &lines, &markers, 40.0);
            let map_path = PathBuf::from(format!("{}_topdown.png", out.display()));
            simcore::topdown::save_png(&map, &map_path)?;
            // Evenly spaced frames along the expert's trajectory, at the agent's 64x64.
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
            let strip_path = PathBuf::from(format!("{}_frames.png", out.display()));
            strip
                .save(&strip_path)
                .with_context(|| format!("writing {}", strip_path.display()))?;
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
        }
        Command::Bench {
            scenes,
            frames,
            steps,
            pairs,
        } => {
            let cfg = simcore::bench::BenchConfig {
                scenes,
                frames,
                steps,
                pairs,
                ..Default::default()
            };
            let pb = ProgressBar::new_spinner();
            let figures = simcore::bench::run(&cfg, |what| pb.set_message(what.to_string()))?;
            pb.finish_and_clear();
            println!(
                "simcore bench: {scenes} train apartments, {frames} frames/resolution/scene, {steps} steps/scene"
            );
            for f in figures {
                println!("{:<52} {:>12.1} {}", f.name, f.value, f.unit);
            }
        }
    }
    Ok(())
}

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

fn read_split(
    dir: &Path,
    split: &str,
) -> Result<(
    EpisodeDataset,
    std::collections::BTreeMap<String, GtEpisode>,
)> {
    let (ep, gt) = split_files(dir, split);
    let ds = EpisodeDataset::read(&ep)?;
    let gt = simcore::dataset::read_gt(&gt)?;
    Ok((ds, gt))
}

/// The generation config stored beside a dataset, or the defaults for foreign datasets.
fn dataset_config_of(dir: &Path) -> Result<DatasetConfig> {
    let stamp = dir.join("dataset_config.toml");
    if stamp.exists() {
        Ok(DatasetConfig::load(&stamp)?)
    } else {
        Ok(DatasetConfig::default())
    }
}

/// Counts and distributions of every split found under `dir`.
fn dataset_stats(dir: &Path) -> Result<String> {
    use std::fmt::Write;
    let mut out = String::new();
    let mut splits: Vec<String> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|s| split_files(dir, s).0.exists())
        .collect();
    splits.sort();
    if splits.is_empty() {
        bail!("{}: no <split>/<split>.json.gz files", dir.display());
    }
    let stats = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let n = v.len().max(1);
        let mean = v.iter().sum::<f64>() / n as f64;
        let q = |f: f64| {
            v.get(((v.len() as f64 - 1.0) * f).round() as usize)
                .copied()
                .unwrap_or(0.0)
        };
        format!(
            "mean {mean:6.2}  min {:6.2}  p25 {:6.2}  median {:6.2}  p75 {:6.2}  max {:6.2}",
            q(0.0),
            q(0.25),
            q(0.5),
            q(0.75),
            q(1.0)
        )
    };
    for split in &splits {
        let (ds, gt) = read_split(dir, split)?;
        let scenes: std::collections::BTreeSet<_> =
            ds.episodes.iter().map(|e| &e.scene_id).collect();
        let paths: std::collections::BTreeSet<_> =
            ds.episodes.iter().map(|e| &e.trajectory_id).collect();
        writeln!(
            out,
            "{split}: {} episodes, {} paths, {} scenes, vocabulary {} words",
            ds.episodes.len(),
            paths.len(),
            scenes.len(),
            ds.instruction_vocab.len()
        )?;
        let mut geo: Vec<f64> = ds
            .episodes
            .iter()
            .map(|e| e.info.geodesic_distance)
            .collect();
        let mut steps: Vec<f64> = ds
            .episodes
            .iter()
            .filter_map(|e| gt.get(&e.episode_id))
            .map(|g| g.actions.len() as f64)
            .collect();
        let mut words: Vec<f64> = ds
            .episodes
            .iter()
            .map(|e| simcore::dataset::split_words(&e.instruction.instruction_text).len() as f64)
            .collect();
        writeln!(out, "  geodesic path length (m)  {}", stats(&mut geo))?;
        writeln!(out, "  expert actions |tau*|     {}", stats(&mut steps))?;
        writeln!(out, "  instruction words         {}", stats(&mut words))?;
    }
    Ok(out)
}
