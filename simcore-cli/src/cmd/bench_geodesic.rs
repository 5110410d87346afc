//! `simcore bench-geodesic`: how far our geodesic distances are from exact shortest paths on
//! the same cells ([`simcore::geodesic_exact`]), on generated apartments and on any mesh file
//! given. Random start/goal pairs per scene, seeded, so a run is repeatable; prints one table.

use std::collections::BTreeMap;

use anyhow::Result;
use cpu_time::ThreadTime;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use simcore::World;
use simcore::geodesic::PathFinder;
use simcore::geodesic_exact::ExactGeodesic;
use simcore::navmesh::NavMeshSettings;
use simcore::procgen::{ProcgenConfig, Split, generate_split_scene};

use super::load_world;

/// Arguments of `simcore bench-geodesic`.
#[derive(clap::Args)]
pub struct Args {
    /// Number of train apartments.
    #[arg(long, default_value_t = 20)]
    scenes: u32,
    /// Start/goal pairs per scene.
    #[arg(long, default_value_t = 50)]
    pairs: usize,
    /// Seed of the pair sampling.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also measure on this scene id or mesh file (repeatable); each is its own row.
    #[arg(long = "scene")]
    scene_files: Vec<String>,
    /// Leave out pairs whose exact distance is shorter (in metres): a relative error of a
    /// few-centimetre pair says nothing.
    #[arg(long, default_value_t = 1.0)]
    min_distance: f32,
}

/// The project's fidelity goals for ours against exact, as fractions.
const GOAL_MEAN: f64 = 0.005;
const GOAL_P99: f64 = 0.02;
const GOAL_UNDER: f64 = 0.001;

/// Cached-field queries are repeated this often per pair so the clock's cost does not count.
const CACHED_REPEATS: u32 = 20;

/// What one scene set measured.
#[derive(Default)]
struct SetStats {
    /// Relative errors `estimate / exact - 1` of ours and of the field estimate.
    ours: Vec<f64>,
    approx: Vec<f64>,
    /// Pairs sampled, left out as short (or unreachable for both), and where ours and exact
    /// disagreed on reachability.
    sampled: usize,
    short: usize,
    mismatched: usize,
    /// Pairs on an island the exact reference does not cover, and pairs timed.
    unsupported: usize,
    timed: usize,
    /// CPU seconds: exact queries, ours to a new goal (field included), ours on a cached field.
    exact_s: f64,
    cold_s: f64,
    cached_s: f64,
    /// Exact meshes built, their CPU seconds and polygons.
    meshes: usize,
    mesh_s: f64,
    polygons: usize,
    /// Islands the exact reference does not cover, with why.
    skipped: Vec<String>,
}

/// Samples and measures.
pub fn run(args: Args) -> Result<()> {
    let nav = NavMeshSettings::default();
    let mut sets: Vec<(String, SetStats)> = Vec::new();
    let mut stats = SetStats::default();
    for i in 0..args.scenes {
        let scene = generate_split_scene(Split::Train, i, &ProcgenConfig::default());
        let world = World::build(scene, &nav)?;
        measure(&world, &args, u64::from(i), &mut stats);
    }
    if args.scenes > 0 {
        sets.push((format!("procgen train ({} scenes)", args.scenes), stats));
    }
    for (k, spec) in args.scene_files.iter().enumerate() {
        let world = load_world(spec)?;
        let mut stats = SetStats::default();
        measure(&world, &args, 1_000_000 + k as u64, &mut stats);
        sets.push((spec.clone(), stats));
    }
    println!(
        "simcore bench-geodesic: {} pairs per scene (seed {}), pairs with exact distance >= {} m; \
         relative error = estimate / exact - 1",
        args.pairs, args.seed, args.min_distance
    );
    println!(
        "{:<28} {:<22} {:>6} {:>8} {:>8} {:>8} {:>8} {:>11} {:>12}",
        "scene set", "estimate", "pairs", "mean", "p50", "p99", "max", "worst under", "CPU/query"
    );
    for (name, s) in &sets {
        print_set(name, s);
    }
    Ok(())
}

/// Measures `args.pairs` random pairs of `world` into `stats`, with an exact reference per
/// island the pairs fall on.
fn measure(world: &World, args: &Args, stream: u64, stats: &mut SetStats) {
    let nav = world.navmesh();
    let mut refs: BTreeMap<u32, Option<ExactGeodesic>> = BTreeMap::new();
    // A path finder of our own, so every goal is a new field here whatever ran before.
    let ours = PathFinder::new(nav.clone(), 4);
    let mut rng = Pcg64Mcg::seed_from_u64(args.seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    for _ in 0..args.pairs {
        let a = nav.random_navigable_point(&mut rng);
        let b = nav.random_navigable_point(&mut rng);
        stats.sampled += 1;
        let Some(cell) = nav.locate(a, 0.5) else {
            continue;
        };
        let island = nav.island_of(cell);
        let exact = refs.entry(island).or_insert_with(|| {
            let t0 = ThreadTime::now();
            match ExactGeodesic::new(nav, island) {
                Ok(e) => {
                    stats.mesh_s += t0.elapsed().as_secs_f64();
                    stats.meshes += 1;
                    stats.polygons += e.num_polygons();
                    Some(e)
                }
                Err(e) => {
                    stats.skipped.push(format!("{}: {e}", world.scene.id));
                    None
                }
            }
        });
        let Some(exact) = exact else {
            stats.unsupported += 1;
            continue;
        };
        let t0 = ThreadTime::now();
        let e = exact.distance(nav, a, b);
        stats.exact_s += t0.elapsed().as_secs_f64();
        stats.timed += 1;
        let t0 = ThreadTime::now();
        let d = ours.geodesic_distance(a, b);
        stats.cold_s += t0.elapsed().as_secs_f64();
        let t0 = ThreadTime::now();
        for _ in 0..CACHED_REPEATS {
            std::hint::black_box(ours.geodesic_distance(std::hint::black_box(a), b));
        }
        stats.cached_s += t0.elapsed().as_secs_f64() / f64::from(CACHED_REPEATS);
        if e.is_finite() != d.is_finite() {
            stats.mismatched += 1;
            continue;
        }
        if !e.is_finite() || e < args.min_distance {
            stats.short += 1;
            continue;
        }
        let field = ours.field(b).expect("a finite distance has a field");
        let approx = field.approx(nav, a);
        stats.ours.push(f64::from(d) / f64::from(e) - 1.0);
        stats.approx.push(f64::from(approx) / f64::from(e) - 1.0);
    }
}

/// Mean, median, 99th percentile and maximum of `|e|`, and the most negative `e` (0 if none).
fn summary(errors: &[f64]) -> (f64, f64, f64, f64, f64) {
    let mut abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
    abs.sort_by(f64::total_cmp);
    let n = abs.len();
    if n == 0 {
        return (0.0, 0.0, 0.0, 0.0, 0.0);
    }
    // Nearest-rank percentiles.
    let rank = |p: f64| abs[((p * n as f64).ceil() as usize).clamp(1, n) - 1];
    let mean = abs.iter().sum::<f64>() / n as f64;
    let under = errors.iter().copied().fold(0.0, f64::min);
    (mean, rank(0.5), rank(0.99), abs[n - 1], under)
}

fn print_set(name: &str, s: &SetStats) {
    let pct = |x: f64| format!("{:.3}%", x * 100.0);
    let per = |secs: f64| {
        let us = secs / s.timed.max(1) as f64 * 1e6;
        if us >= 1000.0 {
            format!("{:.2} ms", us / 1000.0)
        } else {
            format!("{us:.1} µs")
        }
    };
    let n = s.ours.len();
    // A long name (a file path) gets a line of its own so the columns stay aligned.
    let name = if name.chars().count() > 28 {
        println!("{name}");
        ""
    } else {
        name
    };
    println!(
        "{:<28} {:<22} {:>6} {:>8} {:>8} {:>8} {:>8} {:>11} {:>12}",
        name,
        "exact (polyanya)",
        n,
        "-",
        "-",
        "-",
        "-",
        "-",
        per(s.exact_s)
    );
    let (mean, p50, p99, max, under) = summary(&s.ours);
    println!(
        "{:<28} {:<22} {:>6} {:>8} {:>8} {:>8} {:>8} {:>11} {:>12}",
        "",
        "ours (taut path)",
        n,
        pct(mean),
        pct(p50),
        pct(p99),
        pct(max),
        pct(under),
        format!("{} new goal", per(s.cold_s))
    );
    println!(
        "{:<28} {:<22} {:>6} {:>8} {:>8} {:>8} {:>8} {:>11} {:>12}",
        "",
        "",
        "",
        "",
        "",
        "",
        "",
        "",
        format!("{} cached", per(s.cached_s))
    );
    let (amean, ap50, ap99, amax, aunder) = summary(&s.approx);
    println!(
        "{:<28} {:<22} {:>6} {:>8} {:>8} {:>8} {:>8} {:>11} {:>12}",
        "",
        "field approx",
        n,
        pct(amean),
        pct(ap50),
        pct(ap99),
        pct(amax),
        pct(aunder),
        "-"
    );
    let met = mean <= GOAL_MEAN && p99 <= GOAL_P99 && -under <= GOAL_UNDER && n > 0;
    println!(
        "{:<28} ours against the goals (mean <= {}, p99 <= {}, under >= -{}): {}",
        "",
        pct(GOAL_MEAN),
        pct(GOAL_P99),
        pct(GOAL_UNDER),
        if met { "met" } else { "missed" }
    );
    println!(
        "{:<28} {} pairs sampled, {} shorter than the minimum or unreachable, {} where only one found a path, \
         {} on islands without a reference; {} exact meshes, {:.0} polygons and {:.1} ms to \
         build each (mean)",
        "",
        s.sampled,
        s.short,
        s.mismatched,
        s.unsupported,
        s.meshes,
        s.polygons as f64 / s.meshes.max(1) as f64,
        s.mesh_s / s.meshes.max(1) as f64 * 1e3
    );
    for why in &s.skipped {
        println!("{:<28} skipped {why}", "");
    }
}
