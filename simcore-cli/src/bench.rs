//! Throughput benchmarks of the simulator (`simcore bench`): navmesh build time, RGB frames per
//! CPU-second at two resolutions (one thread and all threads), motion steps and geodesic queries
//! per second and the measured accuracy of the grid distance fields, on generated apartments or
//! on scene files (any mesh `load_scene` reads, e.g. a scan or `simcore make-scan-fixture`'s
//! output), and a digest of the frames rendered. Prints measured figures only; BENCHMARKS.md
//! records them with the machine.
//!
//! Each measurement is one step function below, run in a fixed order on the same worlds, each
//! with its own seeded random stream, so the work measured is identical from run to run.

use std::path::PathBuf;
use std::time::Instant;

use cpu_time::{ProcessTime, ThreadTime};
use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use simcore::Result;
use simcore::geodesic::{DistanceField, Stencil};
use simcore::motion::{Action, MotionConfig, step};
use simcore::navmesh::NavMeshSettings;
use simcore::procgen::{ProcgenConfig, Split, generate_split_scene};
use simcore::render::{CameraConfig, RenderTarget};
use simcore::scene::Scene;
use simcore::source::SceneSource;
use simcore::{Pose, World};

/// What to run.
#[derive(Clone, Debug)]
pub struct BenchConfig {
    /// Number of generated train apartments to run on (when `files` is empty).
    pub scenes: u32,
    /// Scene files (or scene ids) to run on instead of the generated apartments; the
    /// tessellated rendering is skipped for them.
    pub files: Vec<PathBuf>,
    /// Frames rendered per resolution per scene.
    pub frames: usize,
    /// Random actions per scene for the motion benchmark.
    pub steps: usize,
    /// Start/goal pairs per scene for geodesic queries and accuracy.
    pub pairs: usize,
    /// Resolutions (square) to render.
    pub resolutions: Vec<u32>,
    /// Also render the same apartments with every triangle split into `k²` (0: skip), to show
    /// how the renderer scales with scan-like triangle counts.
    pub tessellate: u32,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            scenes: 5,
            files: Vec::new(),
            frames: 2000,
            steps: 20_000,
            pairs: 200,
            resolutions: vec![64, 128],
            tessellate: 5,
        }
    }
}

/// One measured figure.
#[derive(Clone, Debug)]
pub struct Figure {
    /// What was measured.
    pub name: String,
    /// The value.
    pub value: Value,
    /// Its unit.
    pub unit: &'static str,
}

/// A figure's value.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    /// A measurement.
    Number(f64),
    /// An identity, e.g. a digest of the frames rendered.
    Text(String),
}

fn fig(name: impl Into<String>, value: f64, unit: &'static str) -> Figure {
    Figure {
        name: name.into(),
        value: Value::Number(value),
        unit,
    }
}

/// Frames per scene that go into the frames digest.
const DIGEST_FRAMES: usize = 100;

/// FNV-1a (64 bit) over `bytes`, continuing from `h`.
fn fnv1a(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    h
}

fn random_pose(world: &World, rng: &mut Pcg64Mcg) -> Pose {
    let p = world.navmesh().random_navigable_point(rng);
    Pose::new(
        p,
        rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
    )
}

/// Runs every benchmark; `progress` is told what is running.
pub fn run(cfg: &BenchConfig, mut progress: impl FnMut(&str)) -> Result<Vec<Figure>> {
    let mut out = Vec::new();
    let nav_settings = NavMeshSettings::default();
    progress("building scenes");
    let worlds = build_worlds(cfg, &nav_settings, &mut out)?;
    for &res in &cfg.resolutions {
        progress(&format!("rendering {res}x{res}"));
        bench_render(&worlds, cfg, res, &mut out);
    }
    if cfg.tessellate > 1 && cfg.files.is_empty() {
        progress("rendering tessellated scenes");
        bench_tessellated(&worlds, cfg, &nav_settings, &mut out)?;
    }
    progress("motion");
    bench_motion(&worlds, cfg, &mut out);
    progress("geodesics");
    bench_geodesics(&worlds, cfg, &mut out);
    Ok(out)
}

/// The scene files, else the train apartments `0..cfg.scenes`, as worlds; their mean triangle
/// count, navmesh build time and navigable area.
fn build_worlds(
    cfg: &BenchConfig,
    nav_settings: &NavMeshSettings,
    out: &mut Vec<Figure>,
) -> Result<Vec<World>> {
    let scenes: Vec<Scene> = if cfg.files.is_empty() {
        (0..cfg.scenes)
            .map(|i| generate_split_scene(Split::Train, i, &ProcgenConfig::default()))
            .collect()
    } else {
        let source = SceneSource::default();
        cfg.files
            .iter()
            .map(|f| source.load(&f.to_string_lossy()))
            .collect::<Result<_>>()?
    };
    let n = scenes.len().max(1) as f64;
    let mut worlds = Vec::new();
    let (mut nav_s, mut tris) = (0.0, 0usize);
    for scene in scenes {
        tris += scene.mesh.triangles.len();
        let w = World::build(scene, nav_settings)?;
        nav_s += w.navmesh_time.as_secs_f64();
        worlds.push(w);
    }
    out.push(fig("scene triangles (mean)", tris as f64 / n, "tris"));
    out.push(fig("navmesh build time (mean)", nav_s / n * 1e3, "ms"));
    let area: f64 = worlds
        .iter()
        .map(|w| w.navmesh().area() as f64)
        .sum::<f64>()
        / n;
    out.push(fig("navigable area (mean)", area, "m^2"));
    Ok(worlds)
}

/// RGB frames at `res`x`res`: per CPU-second on one thread, then per wall-second and per
/// process CPU-second with `render_batch` on all threads.
fn bench_render(worlds: &[World], cfg: &BenchConfig, res: u32, out: &mut Vec<Figure>) {
    let cam = CameraConfig {
        width: res,
        height: res,
        ..Default::default()
    };
    let mut rng = Pcg64Mcg::seed_from_u64(7);
    let poses: Vec<Vec<Pose>> = worlds
        .iter()
        .map(|w| (0..cfg.frames).map(|_| random_pose(w, &mut rng)).collect())
        .collect();
    // One thread: frames per CPU-second of this thread.
    let mut target = RenderTarget::default();
    let t0 = ThreadTime::now();
    let mut checksum = 0u64;
    for (w, ps) in worlds.iter().zip(&poses) {
        for p in ps {
            let f = w.renderer.render_with(p, &cam, &mut target);
            checksum = checksum.wrapping_add(f.rgb[f.rgb.len() / 2] as u64);
        }
    }
    let cpu = t0.elapsed().as_secs_f64();
    let frames = (worlds.len() * cfg.frames) as f64;
    out.push(fig(
        format!("RGB {res}x{res}, 1 thread"),
        frames / cpu,
        "frames/CPU-s",
    ));
    // All threads: frames per wall-second and per process CPU-second.
    let (wall0, cpu0) = (Instant::now(), ProcessTime::now());
    for (w, ps) in worlds.iter().zip(&poses) {
        let frames = w.renderer.render_batch(ps, &cam);
        checksum = checksum.wrapping_add(frames.len() as u64);
    }
    let (wall, pcpu) = (wall0.elapsed().as_secs_f64(), cpu0.elapsed().as_secs_f64());
    let threads = rayon::current_num_threads();
    out.push(fig(
        format!("RGB {res}x{res}, {threads} threads"),
        frames / wall,
        "frames/s (wall)",
    ));
    out.push(fig(
        format!("RGB {res}x{res}, {threads} threads"),
        frames / pcpu,
        "frames/CPU-s",
    ));
    std::hint::black_box(checksum);
    // What was rendered, untimed: a renderer change meant to keep every pixel is checked by
    // comparing this line before and after.
    let mut digest = 0xcbf2_9ce4_8422_2325;
    for (w, ps) in worlds.iter().zip(&poses) {
        for p in ps.iter().take(DIGEST_FRAMES) {
            digest = fnv1a(digest, &w.renderer.render_with(p, &cam, &mut target).rgb);
        }
    }
    out.push(Figure {
        name: format!("RGB {res}x{res}, first {DIGEST_FRAMES} frames per scene"),
        value: Value::Text(format!("{digest:016x}")),
        unit: "FNV-1a",
    });
}

/// One-thread 64x64 frames on the same apartments with every triangle split into
/// `cfg.tessellate²`, to show how the renderer scales with scan-like triangle counts.
fn bench_tessellated(
    worlds: &[World],
    cfg: &BenchConfig,
    nav_settings: &NavMeshSettings,
    out: &mut Vec<Figure>,
) -> Result<()> {
    let n = worlds.len().max(1) as f64;
    let k = cfg.tessellate;
    let heavy: Vec<World> = worlds
        .iter()
        .map(|w| World::build(w.scene.tessellated(k), nav_settings))
        .collect::<Result<_>>()?;
    let tris = heavy
        .iter()
        .map(|w| w.scene.mesh.triangles.len())
        .sum::<usize>() as f64
        / n;
    out.push(fig(
        format!("tessellated ({k}x{k} per triangle) triangles (mean)"),
        tris,
        "tris",
    ));
    let cam = CameraConfig::default();
    let mut rng = Pcg64Mcg::seed_from_u64(7);
    let mut target = RenderTarget::default();
    let frames = cfg.frames.min(1000);
    let poses: Vec<Vec<Pose>> = heavy
        .iter()
        .map(|w| (0..frames).map(|_| random_pose(w, &mut rng)).collect())
        .collect();
    let t0 = ThreadTime::now();
    for (w, ps) in heavy.iter().zip(&poses) {
        for p in ps {
            std::hint::black_box(w.renderer.render_with(p, &cam, &mut target));
        }
    }
    let cpu = t0.elapsed().as_secs_f64();
    out.push(fig(
        "RGB 64x64 tessellated, 1 thread",
        (heavy.len() * frames) as f64 / cpu,
        "frames/CPU-s",
    ));
    Ok(())
}

/// Motion steps per CPU-second of a bouncing walker, and how many of its steps are forward
/// moves and collide.
fn bench_motion(worlds: &[World], cfg: &BenchConfig, out: &mut Vec<Figure>) {
    // A bouncing walker: forward until a collision, then 45–180° of turning one way. This keeps
    // most steps real moves (a uniform random policy spends most of its time in corners).
    let motion = MotionConfig::default();
    let mut rng = Pcg64Mcg::seed_from_u64(11);
    let t0 = ThreadTime::now();
    let (mut forwards, mut collisions) = (0usize, 0usize);
    for w in worlds {
        let mut pose = random_pose(w, &mut rng);
        let (mut turns_left, mut turn) = (0, Action::TurnLeft);
        for _ in 0..cfg.steps {
            let a = if turns_left > 0 {
                turns_left -= 1;
                turn
            } else {
                Action::MoveForward
            };
            let o = step(w.navmesh(), pose, a, &motion);
            if a == Action::MoveForward {
                forwards += 1;
                if o.collided {
                    collisions += 1;
                    turns_left = rng.random_range(3..=12);
                    turn = if rng.random_bool(0.5) {
                        Action::TurnLeft
                    } else {
                        Action::TurnRight
                    };
                }
            }
            pose = o.pose;
        }
    }
    let cpu = t0.elapsed().as_secs_f64();
    let total = (worlds.len() * cfg.steps) as f64;
    out.push(fig(
        "motion steps (bouncing walker)",
        total / cpu,
        "steps/CPU-s",
    ));
    out.push(fig(
        "  of which forward",
        forwards as f64 / total * 100.0,
        "%",
    ));
    out.push(fig(
        "  forward steps that collided",
        collisions as f64 / forwards.max(1) as f64 * 100.0,
        "%",
    ));
}

/// Distance fields and geodesic queries per CPU-second, and how far the 16- and 8-neighbour
/// grid fields overestimate the taut shortest path.
fn bench_geodesics(worlds: &[World], cfg: &BenchConfig, out: &mut Vec<Figure>) {
    let mut rng = Pcg64Mcg::seed_from_u64(13);
    let (mut field_s, mut fields) = (0.0, 0usize);
    let (mut query_s, mut queries) = (0.0, 0usize);
    let (mut err16, mut err8) = (Vec::new(), Vec::new());
    for w in worlds {
        let nav = w.navmesh();
        let goals: Vec<Vec3> = (0..8)
            .map(|_| nav.random_navigable_point(&mut rng))
            .collect();
        for &g in &goals {
            let cell = nav.snap_cell(g).expect("sampled points are navigable");
            let t0 = ThreadTime::now();
            let f = w.paths.field(g).expect("navigable goal");
            field_s += t0.elapsed().as_secs_f64();
            fields += 1;
            let f8 = DistanceField::compute_with(nav, f.goal(), cell, Stencil::Eight);
            let starts: Vec<Vec3> = (0..cfg.pairs / 8)
                .map(|_| nav.random_navigable_point(&mut rng))
                .collect();
            let t0 = ThreadTime::now();
            let lengths: Vec<f32> = starts
                .iter()
                .map(|&s| w.paths.geodesic_distance(s, g))
                .collect();
            query_s += t0.elapsed().as_secs_f64();
            queries += starts.len();
            for (&s, &len) in starts.iter().zip(&lengths) {
                if len.is_finite() && len > 1.0 {
                    err16.push((f.approx(nav, s) / len - 1.0) as f64);
                    err8.push((f8.approx(nav, s) / len - 1.0) as f64);
                }
            }
        }
    }
    out.push(fig(
        "distance field (16-neighbour Dijkstra)",
        fields as f64 / field_s,
        "fields/CPU-s",
    ));
    out.push(fig(
        "geodesic query with taut path (cached field)",
        queries as f64 / query_s,
        "queries/CPU-s",
    ));
    for (name, e) in [("16-neighbour", &mut err16), ("8-neighbour", &mut err8)] {
        e.sort_by(f64::total_cmp);
        let mean = e.iter().sum::<f64>() / e.len().max(1) as f64;
        let p95 = e.get(e.len() * 95 / 100).copied().unwrap_or(0.0);
        out.push(fig(
            format!("{name} field vs taut path, mean excess"),
            mean * 100.0,
            "%",
        ));
        out.push(fig(
            format!("{name} field vs taut path, p95 excess"),
            p95 * 100.0,
            "%",
        ));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The frames digest is the same from run to run, differs between resolutions, and the
    /// measured figures are numbers.
    #[test]
    fn the_frames_digest_names_what_was_rendered() {
        let cfg = BenchConfig {
            scenes: 1,
            frames: 4,
            steps: 10,
            pairs: 2,
            resolutions: vec![16, 24],
            tessellate: 0,
            ..Default::default()
        };
        let digests = || -> Vec<String> {
            run(&cfg, |_| {})
                .unwrap()
                .into_iter()
                .filter_map(|f| match f.value {
                    Value::Text(t) => Some(t),
                    Value::Number(v) => {
                        assert!(v.is_finite(), "{}: {v}", f.name);
                        None
                    }
                })
                .collect()
        };
        let first = digests();
        assert_eq!(first.len(), 2, "{first:?}");
        assert_ne!(first[0], first[1]);
        assert_eq!(first, digests());
    }
}
