//! Tests of the VLN-CE metrics and of the DTW implementations.

use super::*;
use proptest::prelude::*;
use std::collections::VecDeque;

fn v(x: f32, z: f32) -> Vec3 {
    Vec3::new(x, 0.0, z)
}

const R4R_NDTW: f64 = 0.7788007830714049;

/// The r4r doctest: a 4x3 grid graph with unit edges, distances by BFS (Dijkstra on unit
/// weights), pred [(0,0),(1,0),(2,0),(3,0)] against ref [(0,0),(1,0),(2,1),(3,2)].
#[test]
fn r4r_worked_example_on_the_grid_graph() {
    let (w, h) = (4i32, 3i32);
    let id = |(x, y): (i32, i32)| (y * w + x) as usize;
    let n = (w * h) as usize;
    let mut dist = vec![vec![f64::INFINITY; n]; n];
    for sy in 0..h {
        for sx in 0..w {
            let s = id((sx, sy));
            dist[s][s] = 0.0;
            let mut q = VecDeque::from([(sx, sy)]);
            while let Some((x, y)) = q.pop_front() {
                for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                    let (nx, ny) = (x + dx, y + dy);
                    if (0..w).contains(&nx)
                        && (0..h).contains(&ny)
                        && dist[s][id((nx, ny))].is_infinite()
                    {
                        dist[s][id((nx, ny))] = dist[s][id((x, y))] + 1.0;
                        q.push_back((nx, ny));
                    }
                }
            }
        }
    }
    let pred = [(0, 0), (1, 0), (2, 0), (3, 0)];
    let reference = [(0, 0), (1, 0), (2, 1), (3, 2)];
    let cost = |a: &(i32, i32), b: &(i32, i32)| dist[id(*a)][id(*b)];
    let d = dtw_with(&pred, &reference, cost);
    assert_eq!(d, 3.0);
    let threshold = 3.0;
    let ndtw = (-d / (threshold * reference.len() as f64)).exp();
    assert_eq!(ndtw, R4R_NDTW);
    // r4r's sdtw: (dist(pred[-1], ref[-1]) <= threshold) * ndtw.
    let sdtw = |p: &[(i32, i32)]| {
        let d = dtw_with(p, &reference, cost);
        let n = (-d / (threshold * reference.len() as f64)).exp();
        if cost(p.last().unwrap(), reference.last().unwrap()) <= threshold {
            n
        } else {
            0.0
        }
    };
    assert_eq!(sdtw(&pred), R4R_NDTW);
    assert_eq!(sdtw(&pred[..2]), 0.0);
}

/// The same example with Euclidean point cost, by hand: the cost matrix rows are
/// p0: 0, 1, √5, √13 / p1: 1, 0, √2, √8 / p2: 2, 1, 1, √5 / p3: 3, 2, √2, 2, and the
/// accumulated matrix ends D[4][4] = 2 + D[3][3] = 2 + 1 = 3 (alignment p0r0, p1r1, p2r2, p3r3:
/// 0 + 0 + 1 + 2). So the Euclidean DTW is 3.0 too, and nDTW = exp(−3 / 12).
#[test]
fn r4r_worked_example_euclidean() {
    let pred = [v(0., 0.), v(1., 0.), v(2., 0.), v(3., 0.)];
    let reference = [v(0., 0.), v(1., 0.), v(2., 1.), v(3., 2.)];
    assert_eq!(dtw(&pred, &reference, DtwMode::Exact), 3.0);
    assert_eq!(ndtw(&pred, &reference, 3.0, DtwMode::Exact), R4R_NDTW);
    // 4 points >= radius + 2, so fastdtw coarsens once (to 2 points, solved exactly); it agrees.
    assert_eq!(dtw(&pred, &reference, DtwMode::VLNCE), 3.0);
    // The prefix pred[..2]: p0r0, p1r1, p1r2, p1r3 = 0 + 0 + √2 + √8.
    let d2 = dtw(&pred[..2], &reference, DtwMode::Exact);
    let hand = 0.0 + 0.0 + 2f64.sqrt() + 8f64.sqrt();
    assert!((d2 - hand).abs() < 1e-12, "{d2} vs {hand}");
}

fn straight_run(stop_d2g: f32) -> EpisodeMetrics {
    let gt = vec![v(0., 0.), v(1., 0.), v(2., 0.)];
    let mut t = MetricsTracker::new(v(0., 0.), gt, 5.0, MetricsConfig::default());
    t.step(v(1., 0.), 4.0);
    t.step(v(2., 0.), stop_d2g);
    t.stop();
    t.finish()
}

#[test]
fn success_is_strict() {
    let at = straight_run(3.0);
    assert_eq!(at.success, 0.0);
    assert_eq!(at.oracle_success, 0.0);
    assert_eq!(at.spl, 0.0);
    assert_eq!(at.sdtw, 0.0);
    let inside = straight_run(2.999);
    assert_eq!(inside.success, 1.0);
    assert_eq!(inside.oracle_success, 1.0);
    assert_eq!(inside.steps_taken, 3);
    assert!((inside.distance_to_goal - 2.999f32 as f64).abs() < 1e-12);
    assert_eq!(inside.path_length, 2.0);
    // d0 = 5, L = 2: SPL = 5 / max(5, 2) = 1.
    assert_eq!(inside.spl, 1.0);
    assert_eq!(inside.ndtw, 1.0);
    assert_eq!(inside.sdtw, 1.0);
}

#[test]
fn never_stopping_fails() {
    let gt = vec![v(0., 0.), v(1., 0.)];
    let mut t = MetricsTracker::new(v(0., 0.), gt, 1.0, MetricsConfig::default());
    for _ in 0..500 {
        t.step(v(1., 0.), 0.0);
    }
    let m = t.finish();
    assert_eq!(m.success, 0.0);
    assert_eq!(m.spl, 0.0);
    assert_eq!(m.oracle_success, 1.0);
    assert_eq!(m.oracle_navigation_error, 0.0);
    assert_eq!(m.steps_taken, 500);
    assert_eq!(m.path_length, 1.0);
}

#[test]
fn oracle_counts_the_start_and_the_minimum() {
    let mut t = MetricsTracker::new(v(0., 0.), vec![v(0., 0.)], 2.0, MetricsConfig::default());
    t.step(v(5., 0.), 7.0);
    t.step(v(6., 0.), 8.0);
    t.stop();
    let m = t.finish();
    assert_eq!(m.oracle_success, 1.0);
    assert_eq!(m.oracle_navigation_error, 2.0);
    assert_eq!(m.distance_to_goal, 8.0);
    assert_eq!(m.success, 0.0);
}

#[test]
fn repeated_positions_add_no_ndtw_point() {
    let gt = vec![v(0., 0.), v(0., 1.), v(1., 1.), v(2., 2.)];
    let moves = [v(0., 0.5), v(0., 1.), v(0.5, 1.), v(1.5, 1.5)];
    let cfg = MetricsConfig::default();
    let mut plain = MetricsTracker::new(v(0., 0.), gt.clone(), 3.0, cfg);
    let mut turny = MetricsTracker::new(v(0., 0.), gt.clone(), 3.0, cfg);
    turny.step(v(0., 0.), 3.0); // a turn at the start
    for &p in &moves {
        plain.step(p, 1.0);
        turny.step(p, 1.0);
        turny.step(p, 1.0); // turns
        turny.step(p, 1.0);
    }
    assert_eq!(plain.locations().len(), 5);
    assert_eq!(turny.locations(), plain.locations());
    let (a, b) = (plain.finish(), turny.finish());
    assert_eq!(a.ndtw, b.ndtw);
    assert_eq!(a.path_length, b.path_length);
    assert_eq!(b.steps_taken, 13);
    // And the free function agrees with the tracker.
    let mut locs = vec![v(0., 0.)];
    locs.extend(moves);
    assert_eq!(a.ndtw, ndtw(&locs, &gt, 3.0, DtwMode::Exact));
    // A path with duplicates gives a larger DTW (each duplicate costs again): the tracker
    // removing them is what matters.
    let mut dup = locs.clone();
    dup.insert(2, locs[1]);
    assert!(dtw(&dup, &gt, DtwMode::Exact) >= dtw(&locs, &gt, DtwMode::Exact));
}

fn assert_no_nan(m: &EpisodeMetrics) {
    for (name, x) in [
        ("distance_to_goal", m.distance_to_goal),
        ("success", m.success),
        ("oracle_success", m.oracle_success),
        ("spl", m.spl),
        ("ndtw", m.ndtw),
        ("sdtw", m.sdtw),
        ("path_length", m.path_length),
        ("oracle_navigation_error", m.oracle_navigation_error),
    ] {
        assert!(!x.is_nan(), "{name} is NaN in {m:?}");
    }
}

#[test]
fn unreachable_goal_is_a_failure_not_nan() {
    let gt = vec![v(0., 0.), v(1., 0.)];
    let mut t = MetricsTracker::new(
        v(0., 0.),
        gt.clone(),
        f32::INFINITY,
        MetricsConfig::default(),
    );
    t.step(v(1., 0.), f32::INFINITY);
    t.step(v(1., 0.), f32::NAN);
    t.stop();
    let m = t.finish();
    assert_no_nan(&m);
    assert_eq!(m.success, 0.0);
    assert_eq!(m.oracle_success, 0.0);
    assert_eq!(m.spl, 0.0);
    assert_eq!(m.sdtw, 0.0);
    assert_eq!(m.distance_to_goal, f64::INFINITY);
    assert_eq!(m.oracle_navigation_error, f64::INFINITY);
    assert_eq!(m.ndtw, 1.0);

    // Unreachable at the start, reachable later and stopped inside: success but SPL 0.
    let mut t = MetricsTracker::new(v(0., 0.), gt, f32::INFINITY, MetricsConfig::default());
    t.step(v(1., 0.), 1.0);
    t.stop();
    let m2 = t.finish();
    assert_no_nan(&m2);
    assert_eq!(m2.success, 1.0);
    assert_eq!(m2.spl, 0.0);

    // JSON round trip keeps the infinity.
    let json = serde_json::to_string(&m).unwrap();
    assert!(json.contains("\"distance_to_goal\":\"Infinity\""), "{json}");
    let back: EpisodeMetrics = serde_json::from_str(&json).unwrap();
    assert_eq!(back, m);
    // serde_json's own encoding of inf (null) reads back as inf.
    let nulls = json.replace("\"Infinity\"", "null");
    let back: EpisodeMetrics = serde_json::from_str(&nulls).unwrap();
    assert_eq!(back, m);

    // Aggregation: NE mean over finite values, infinite ones counted.
    let s = MetricsSummary::mean(&[m, m2, straight_run(2.0)]);
    assert_eq!(s.episodes, 3);
    assert_eq!(s.distance_to_goal_infinite, 1);
    assert_eq!(s.oracle_navigation_error_infinite, 1);
    assert!((s.distance_to_goal - 1.5).abs() < 1e-12);
    assert!((s.success - 2.0 / 3.0).abs() < 1e-12);
    assert!((s.spl - 1.0 / 3.0).abs() < 1e-12);
    for x in [
        s.distance_to_goal,
        s.spl,
        s.ndtw,
        s.sdtw,
        s.oracle_navigation_error,
        s.steps_taken,
    ] {
        assert!(x.is_finite());
    }
    assert_eq!(MetricsSummary::mean(&[]), MetricsSummary::default());
}

#[test]
fn spl_of_a_perfect_path_is_one_and_degenerate_cases_are_finite() {
    let gt: Vec<Vec3> = (0..9).map(|i| v(0., -0.25 * i as f32)).collect();
    let mut t = MetricsTracker::new(gt[0], gt.clone(), 2.0, MetricsConfig::default());
    for (i, &p) in gt.iter().enumerate().skip(1) {
        t.step(p, 2.0 - 0.25 * i as f32);
    }
    t.stop();
    let m = t.finish();
    assert_eq!(m.success, 1.0);
    assert_eq!(m.path_length, 2.0);
    assert_eq!(m.spl, 1.0);
    assert_eq!(m.ndtw, 1.0);
    assert_eq!(m.steps_taken, 9);

    // A detour: SPL = d0 / L.
    assert!((spl(1.0, 2.0, 8.0) - 0.25).abs() < 1e-12);
    // Started on the goal and stopped at once: d0 = L = 0.
    let mut t = MetricsTracker::new(v(0., 0.), vec![v(0., 0.)], 0.0, MetricsConfig::default());
    t.stop();
    let m = t.finish();
    assert_no_nan(&m);
    assert_eq!((m.success, m.spl, m.steps_taken), (1.0, 1.0, 1));
    // d0 = 0 but the agent wandered: 0 / L = 0.
    assert_eq!(spl(1.0, 0.0, 3.0), 0.0);
    // Empty reference: nDTW 0, not NaN.
    assert_eq!(ndtw(&[v(0., 0.)], &[], 3.0, DtwMode::Exact), 0.0);
    assert_eq!(dtw(&[], &[], DtwMode::Exact), 0.0);
    assert_eq!(dtw(&[v(0., 0.)], &[], DtwMode::VLNCE), f64::INFINITY);
}

#[test]
fn actions_after_stop_are_ignored() {
    let mut t = MetricsTracker::new(v(0., 0.), vec![v(0., 0.)], 1.0, MetricsConfig::default());
    t.stop();
    assert!(t.stop_called());
    t.step(v(9., 9.), 9.0);
    t.stop();
    let m = t.finish();
    assert_eq!(m.steps_taken, 1);
    assert_eq!(m.distance_to_goal, 1.0);
    assert_eq!(m.path_length, 0.0);
}

#[test]
fn success_distance_is_configurable() {
    let cfg = MetricsConfig {
        success_distance: 0.5,
        ..Default::default()
    };
    let gt = vec![v(0., 0.), v(1., 0.)];
    let mut t = MetricsTracker::new(v(0., 0.), gt.clone(), 1.0, cfg);
    t.step(v(1., 0.), 0.6);
    t.stop();
    let m = t.finish();
    assert_eq!(m.success, 0.0);
    // The nDTW threshold is the success distance too (VLN-CE uses SUCCESS_DISTANCE).
    let expected = ndtw(&[v(0., 0.), v(1., 0.)], &gt, 0.5, DtwMode::Exact);
    assert_eq!(m.ndtw, expected);
}

#[test]
fn fastdtw_equals_exact_on_monotone_straight_paths() {
    // Dense agent path at 0.25 m against a sparse reference at 1 m, both along one line.
    let path: Vec<Vec3> = (0..37).map(|i| v(0.25 * i as f32, 0.)).collect();
    let reference: Vec<Vec3> = (0..10).map(|i| v(i as f32, 0.)).collect();
    let exact = dtw(&path, &reference, DtwMode::Exact);
    assert_eq!(exact, 9.0); // python fastdtw gives 9.0 as well
    assert_eq!(dtw(&path, &reference, DtwMode::VLNCE), exact);
    // A slanted line, both sampled densely.
    let path: Vec<DVec3> = (0..23)
        .map(|i| DVec3::new(0.25 * i as f64, 0.0, 0.1 * i as f64))
        .collect();
    let reference: Vec<DVec3> = (0..12)
        .map(|i| DVec3::new(0.5 * i as f64, 0.0, 0.2 * i as f64))
        .collect();
    let cost = |a: &DVec3, b: &DVec3| a.distance(*b);
    let exact = dtw_with(&path, &reference, cost);
    let fast = fastdtw_with(&path, &reference, 1, cost);
    assert_eq!(fast, exact);
    assert!((fast - 2.9618406439239777).abs() < 1e-12, "{fast}");
    for n in 1..40 {
        let a: Vec<Vec3> = (0..n).map(|i| v(0., 0.25 * i as f32)).collect();
        for m in 1..12 {
            let b: Vec<Vec3> = (0..m).map(|i| v(0., 0.7 * i as f32)).collect();
            let e = dtw(&a, &b, DtwMode::Exact);
            let f = dtw(&a, &b, DtwMode::VLNCE);
            assert!((e - f).abs() < 1e-9, "n {n} m {m}: exact {e} fast {f}");
        }
    }
}

#[test]
fn fastdtw_is_approximate_on_a_zig_zag() {
    let path = [
        v(1.0, 1.25),
        v(1.5, 0.0),
        v(-0.75, 1.75),
        v(-0.5, 1.75),
        v(0.75, -0.75),
    ];
    let reference = [
        v(1.5, 1.25),
        v(-1.25, 0.0),
        v(-0.75, 1.5),
        v(-0.25, -1.0),
        v(0.0, -1.5),
        v(0.25, -1.25),
        v(2.0, -1.25),
        v(-2.0, 0.5),
    ];
    let exact = dtw(&path, &reference, DtwMode::Exact);
    let fast = dtw(&path, &reference, DtwMode::VLNCE);
    // The values of python's fastdtw.fastdtw / fastdtw.dtw (pure-python module) on these.
    assert!((exact - 11.019149445146327).abs() < 1e-12, "{exact}");
    assert!((fast - 12.396159902445453).abs() < 1e-12, "{fast}");
    assert!(fast > exact);
    // A wide radius makes fastdtw exact.
    assert!((dtw(&path, &reference, DtwMode::Fast { radius: 8 }) - exact).abs() < 1e-12);
}

type Case = (&'static [[f64; 3]], &'static [[f64; 3]], f64, f64);

/// Random cases and their values from the pure-python `fastdtw` module (x, y, fastdtw radius 1,
/// exact dtw), with scipy-style Euclidean distance.
const PYTHON_CASES: &[Case] = &[
    (
        &[
            [-0.63, 0.0, -2.71],
            [1.93, 0.0, -2.44],
            [0.5, 0.0, 2.46],
            [-1.71, 0.0, -2.48],
            [-0.49, 0.0, -1.56],
            [0.31, 0.0, -2.65],
            [0.39, 0.0, 2.68],
            [0.78, 0.0, 0.5],
        ],
        &[
            [-2.63, 0.0, 0.51],
            [-2.7, 0.0, -1.67],
            [0.34, 0.0, -2.2],
            [-0.49, 0.0, 0.24],
            [0.43, 0.0, 0.36],
        ],
        18.658368007952564,
        18.658368007952564,
    ),
    (
        &[
            [-2.38, 0.0, 0.43],
            [-1.87, 0.0, -2.42],
            [1.27, 0.0, 0.39],
            [0.71, 0.0, -0.02],
            [0.19, 0.0, 1.66],
            [-0.21, 0.0, 2.54],
            [-0.83, 0.0, -1.51],
            [-1.92, 0.0, 1.68],
            [-2.51, 0.0, -1.2],
            [-0.03, 0.0, -0.94],
            [-0.31, 0.0, 0.65],
            [-2.56, 0.0, 0.07],
            [-2.01, 0.0, -0.95],
        ],
        &[
            [2.6, 0.0, -0.47],
            [2.77, 0.0, -2.53],
            [0.35, 0.0, 1.73],
            [1.91, 0.0, -0.96],
            [-0.9, 0.0, -0.02],
        ],
        26.31622353750282,
        26.31622353750282,
    ),
    (
        &[
            [2.04, 0.0, 2.67],
            [-0.16, 0.0, 0.98],
            [-2.64, 0.0, 1.21],
            [0.88, 0.0, 2.96],
            [1.93, 0.0, -1.29],
            [-0.69, 0.0, 1.01],
            [-2.86, 0.0, -0.23],
            [-1.99, 0.0, -2.3],
            [-2.65, 0.0, 1.61],
            [-2.22, 0.0, -1.51],
        ],
        &[
            [-0.65, 0.0, 2.23],
            [-2.52, 0.0, -0.3],
            [0.3, 0.0, 2.3],
            [1.92, 0.0, 2.18],
        ],
        24.576252220700948,
        24.576252220700948,
    ),
    (
        &[
            [-0.51, 0.0, -0.85],
            [2.31, 0.0, 2.75],
            [-2.09, 0.0, -1.94],
            [-1.61, 0.0, -1.6],
            [-0.09, 0.0, 0.53],
            [-1.42, 0.0, -2.98],
            [-0.49, 0.0, -0.78],
        ],
        &[
            [0.4, 0.0, 2.72],
            [1.14, 0.0, 0.09],
            [0.71, 0.0, 1.06],
            [-2.68, 0.0, 2.4],
            [1.68, 0.0, 2.25],
            [1.79, 0.0, -0.65],
            [-0.61, 0.0, -2.38],
            [0.81, 0.0, -2.63],
            [-2.6, 0.0, -1.75],
            [-2.03, 0.0, -0.96],
            [-2.68, 0.0, -3.0],
            [-2.09, 0.0, -2.39],
            [-0.82, 0.0, -2.85],
            [2.25, 0.0, 0.68],
        ],
        29.494304505245562,
        29.494304505245562,
    ),
    (
        &[
            [-1.49, 0.0, -0.92],
            [-0.82, 0.0, -2.26],
            [2.09, 0.0, 2.96],
            [-0.2, 0.0, -0.1],
            [-2.48, 0.0, -2.39],
        ],
        &[
            [-0.94, 0.0, -1.41],
            [1.97, 0.0, -2.03],
            [-2.86, 0.0, 2.71],
            [0.17, 0.0, -2.12],
            [0.26, 0.0, -2.84],
            [0.17, 0.0, 2.87],
            [2.18, 0.0, 1.18],
            [-1.43, 0.0, -0.8],
            [-2.0, 0.0, 1.63],
            [0.2, 0.0, 1.67],
            [-1.02, 0.0, -1.66],
            [1.87, 0.0, 2.91],
            [2.12, 0.0, 1.84],
        ],
        31.57149430274834,
        31.57149430274834,
    ),
    (
        &[
            [1.82, 0.0, -1.8],
            [-0.04, 0.0, 1.39],
            [2.94, 0.0, 1.74],
            [-0.17, 0.0, -1.84],
            [0.63, 0.0, -0.93],
            [1.85, 0.0, 1.34],
            [-0.9, 0.0, 2.85],
            [-2.52, 0.0, -2.39],
            [-0.18, 0.0, -0.97],
        ],
        &[
            [-0.1, 0.0, 2.91],
            [0.66, 0.0, -2.99],
            [2.46, 0.0, -0.94],
            [0.86, 0.0, 2.01],
            [-2.28, 0.0, -0.67],
            [1.27, 0.0, -1.8],
            [2.33, 0.0, -0.4],
            [0.82, 0.0, -2.48],
            [2.68, 0.0, 1.33],
            [-0.22, 0.0, 1.46],
            [-2.49, 0.0, -2.05],
            [2.96, 0.0, -2.83],
            [0.54, 0.0, -0.21],
            [0.94, 0.0, 0.67],
        ],
        27.24670803218376,
        27.24670803218376,
    ),
    (
        &[
            [0.94, 0.0, -0.9],
            [0.29, 0.0, -2.21],
            [-2.91, 0.0, 2.83],
            [0.9, 0.0, 0.16],
            [2.6, 0.0, -0.4],
            [2.23, 0.0, 1.96],
            [-1.73, 0.0, -1.49],
            [-1.24, 0.0, -1.56],
            [0.52, 0.0, -1.44],
            [-0.49, 0.0, -2.21],
            [2.46, 0.0, -0.88],
            [-0.25, 0.0, 0.5],
        ],
        &[
            [2.43, 0.0, -0.48],
            [2.51, 0.0, 0.01],
            [0.19, 0.0, 0.14],
            [-2.89, 0.0, -0.36],
            [-1.9, 0.0, -2.98],
            [1.8, 0.0, -1.97],
            [-0.16, 0.0, 1.35],
            [0.34, 0.0, -1.04],
            [0.11, 0.0, 0.33],
            [1.71, 0.0, -2.36],
        ],
        28.843177971089276,
        28.843177971089276,
    ),
    (
        &[
            [-1.51, 0.0, -1.34],
            [1.63, 0.0, 0.05],
            [0.37, 0.0, 1.56],
            [2.47, 0.0, -0.34],
            [0.68, 0.0, 0.03],
            [0.07, 0.0, 1.16],
            [-0.29, 0.0, 0.2],
            [-0.13, 0.0, 2.65],
            [1.2, 0.0, 2.26],
            [2.65, 0.0, -1.44],
            [0.36, 0.0, 2.66],
        ],
        &[[2.04, 0.0, -2.18], [-2.27, 0.0, -0.35], [-2.56, 0.0, -1.56]],
        37.533801136500266,
        37.533801136500266,
    ),
    (
        &[
            [-2.0, 0.0, -2.0],
            [2.0, 0.0, 1.25],
            [-1.0, 0.0, -0.5],
            [2.0, 0.0, -1.75],
            [-1.25, 0.0, 0.75],
            [1.25, 0.0, -1.5],
            [0.0, 0.0, 0.0],
            [0.25, 0.0, -1.25],
        ],
        &[
            [-1.25, 0.0, 1.5],
            [-0.25, 0.0, -1.25],
            [1.75, 0.0, 0.75],
            [2.0, 0.0, 1.5],
            [1.5, 0.0, -2.0],
        ],
        18.264356529598313,
        18.172750743069894,
    ),
    (
        &[
            [-1.25, 0.0, -0.75],
            [1.0, 0.0, 0.75],
            [1.75, 0.0, 2.0],
            [1.25, 0.0, -0.25],
            [1.0, 0.0, 2.0],
            [0.5, 0.0, -0.75],
            [1.0, 0.0, -1.75],
        ],
        &[
            [1.5, 0.0, 1.75],
            [-1.25, 0.0, 0.5],
            [-0.5, 0.0, -1.5],
            [0.0, 0.0, -0.75],
            [1.75, 0.0, -1.25],
            [2.0, 0.0, 1.0],
        ],
        15.93363054287829,
        15.485395256391328,
    ),
    (
        &[
            [1.0, 0.0, 1.25],
            [1.5, 0.0, 0.0],
            [-0.75, 0.0, 1.75],
            [-0.5, 0.0, 1.75],
            [0.75, 0.0, -0.75],
        ],
        &[
            [1.5, 0.0, 1.25],
            [-1.25, 0.0, 0.0],
            [-0.75, 0.0, 1.5],
            [-0.25, 0.0, -1.0],
            [0.0, 0.0, -1.5],
            [0.25, 0.0, -1.25],
            [2.0, 0.0, -1.25],
            [-2.0, 0.0, 0.5],
        ],
        12.396159902445453,
        11.019149445146327,
    ),
    // Longer random walks (20-70 points, several coarsening levels); the first two differ
    // from exact DTW.
    (
        &[
            [0.25, 0.0, 0.0],
            [0.75, 0.0, 0.25],
            [0.5, 0.0, -0.25],
            [1.0, 0.0, -0.25],
            [1.75, 0.0, 0.0],
            [1.5, 0.0, -0.75],
            [1.75, 0.0, -1.0],
            [1.5, 0.0, -1.75],
            [2.0, 0.0, -1.25],
            [2.75, 0.0, -2.0],
            [3.25, 0.0, -2.0],
            [3.5, 0.0, -1.5],
            [4.25, 0.0, -1.25],
            [5.0, 0.0, -1.75],
            [5.5, 0.0, -2.5],
            [6.0, 0.0, -3.25],
            [5.5, 0.0, -4.0],
            [5.25, 0.0, -4.5],
            [5.75, 0.0, -5.25],
            [6.0, 0.0, -5.5],
            [6.25, 0.0, -5.25],
            [6.0, 0.0, -5.0],
            [5.75, 0.0, -4.5],
            [5.75, 0.0, -4.5],
            [5.25, 0.0, -4.0],
            [4.75, 0.0, -4.0],
            [5.5, 0.0, -4.25],
            [5.75, 0.0, -4.0],
            [5.25, 0.0, -3.5],
            [5.25, 0.0, -3.75],
            [5.0, 0.0, -3.5],
            [5.0, 0.0, -4.25],
            [4.5, 0.0, -4.0],
            [4.0, 0.0, -4.0],
            [3.5, 0.0, -4.25],
            [3.75, 0.0, -5.0],
            [3.25, 0.0, -4.5],
            [2.75, 0.0, -5.0],
            [2.5, 0.0, -5.75],
            [2.75, 0.0, -5.75],
            [3.5, 0.0, -5.75],
            [3.75, 0.0, -6.5],
            [4.25, 0.0, -6.0],
            [4.0, 0.0, -5.5],
            [4.0, 0.0, -5.75],
            [3.5, 0.0, -6.0],
            [3.5, 0.0, -6.75],
            [3.75, 0.0, -7.5],
        ],
        &[
            [-0.25, 0.0, -0.5],
            [0.5, 0.0, -1.25],
            [0.0, 0.0, -2.0],
            [0.25, 0.0, -2.0],
            [0.0, 0.0, -1.5],
            [0.5, 0.0, -2.0],
            [0.75, 0.0, -1.75],
            [0.5, 0.0, -1.25],
            [0.25, 0.0, -1.25],
            [1.0, 0.0, -1.25],
            [0.5, 0.0, -1.25],
            [0.75, 0.0, -1.75],
            [0.25, 0.0, -2.0],
            [0.75, 0.0, -2.25],
            [0.25, 0.0, -2.75],
            [0.0, 0.0, -2.75],
            [0.5, 0.0, -2.25],
            [1.0, 0.0, -3.0],
            [0.5, 0.0, -3.5],
            [0.25, 0.0, -3.5],
            [0.25, 0.0, -4.25],
            [0.75, 0.0, -4.5],
            [0.75, 0.0, -4.5],
            [0.25, 0.0, -5.25],
            [-0.25, 0.0, -5.75],
            [0.25, 0.0, -5.25],
            [0.0, 0.0, -6.0],
            [0.5, 0.0, -6.25],
            [0.5, 0.0, -6.0],
            [0.75, 0.0, -6.5],
            [1.25, 0.0, -6.5],
            [1.75, 0.0, -7.0],
            [2.0, 0.0, -7.5],
            [2.75, 0.0, -8.0],
            [2.75, 0.0, -8.5],
            [3.25, 0.0, -9.0],
            [4.0, 0.0, -9.5],
            [3.75, 0.0, -9.0],
            [4.5, 0.0, -8.75],
            [4.25, 0.0, -8.25],
            [4.5, 0.0, -8.25],
            [5.0, 0.0, -9.0],
            [5.25, 0.0, -9.75],
            [4.75, 0.0, -10.5],
            [4.25, 0.0, -10.25],
            [4.25, 0.0, -10.75],
            [5.0, 0.0, -10.25],
            [5.25, 0.0, -10.5],
            [5.5, 0.0, -10.25],
            [5.75, 0.0, -10.5],
            [6.25, 0.0, -11.0],
            [7.0, 0.0, -11.75],
            [6.75, 0.0, -12.25],
            [7.0, 0.0, -12.0],
            [7.75, 0.0, -11.75],
        ],
        222.61196446178542,
        220.74002673088933,
    ),
    (
        &[
            [0.0, 0.0, -0.5],
            [-0.25, 0.0, 0.0],
            [-0.75, 0.0, -0.75],
            [-0.75, 0.0, -0.75],
            [-0.5, 0.0, -1.25],
            [-1.0, 0.0, -2.0],
            [-1.25, 0.0, -2.25],
            [-1.25, 0.0, -2.0],
            [-0.75, 0.0, -2.5],
            [-1.25, 0.0, -2.75],
            [-1.5, 0.0, -2.75],
            [-1.5, 0.0, -2.25],
            [-0.75, 0.0, -1.75],
            [-0.25, 0.0, -1.5],
            [-0.5, 0.0, -1.25],
            [-1.0, 0.0, -2.0],
            [-0.75, 0.0, -2.25],
            [0.0, 0.0, -2.5],
            [-0.5, 0.0, -3.25],
            [0.0, 0.0, -2.75],
            [-0.5, 0.0, -2.75],
            [-1.0, 0.0, -2.25],
            [-1.0, 0.0, -2.5],
            [-1.25, 0.0, -3.25],
            [-1.75, 0.0, -3.25],
            [-1.25, 0.0, -3.5],
            [-0.5, 0.0, -4.25],
            [0.25, 0.0, -3.75],
            [1.0, 0.0, -4.25],
            [1.0, 0.0, -4.5],
            [0.5, 0.0, -4.0],
            [0.75, 0.0, -4.75],
            [1.0, 0.0, -5.5],
            [1.25, 0.0, -5.25],
            [0.75, 0.0, -5.0],
            [1.5, 0.0, -5.0],
            [1.75, 0.0, -4.75],
            [1.25, 0.0, -4.5],
            [0.75, 0.0, -5.25],
            [0.25, 0.0, -4.75],
            [-0.25, 0.0, -5.0],
            [0.0, 0.0, -4.5],
            [0.0, 0.0, -4.5],
            [0.75, 0.0, -4.0],
            [1.25, 0.0, -4.0],
            [1.5, 0.0, -4.0],
            [2.0, 0.0, -4.75],
            [2.5, 0.0, -4.5],
            [2.0, 0.0, -4.75],
            [2.5, 0.0, -5.5],
            [2.75, 0.0, -6.25],
            [2.5, 0.0, -5.75],
            [2.0, 0.0, -5.75],
            [2.5, 0.0, -5.25],
            [2.75, 0.0, -5.5],
            [2.25, 0.0, -5.75],
            [2.25, 0.0, -6.25],
            [3.0, 0.0, -6.0],
            [2.75, 0.0, -5.75],
        ],
        &[
            [-0.25, 0.0, -0.25],
            [0.5, 0.0, -0.25],
            [0.75, 0.0, -0.75],
            [0.75, 0.0, -0.75],
            [1.5, 0.0, -1.0],
            [1.25, 0.0, -0.5],
            [1.5, 0.0, -1.0],
            [1.25, 0.0, -1.0],
            [1.0, 0.0, -0.75],
            [1.0, 0.0, -1.25],
            [0.75, 0.0, -1.75],
            [1.0, 0.0, -2.0],
            [0.5, 0.0, -1.5],
            [0.0, 0.0, -1.75],
            [-0.25, 0.0, -2.5],
            [0.0, 0.0, -2.5],
            [0.0, 0.0, -3.0],
            [0.25, 0.0, -3.0],
            [1.0, 0.0, -2.75],
            [1.25, 0.0, -2.25],
            [1.25, 0.0, -1.75],
            [1.75, 0.0, -1.75],
            [1.75, 0.0, -2.5],
            [1.25, 0.0, -2.75],
        ],
        111.76218047398683,
        111.46216174200794,
    ),
    (
        &[
            [0.75, 0.0, 0.5],
            [0.75, 0.0, 0.75],
            [0.75, 0.0, 0.5],
            [1.5, 0.0, 0.75],
            [1.0, 0.0, 1.25],
            [0.75, 0.0, 1.25],
            [1.0, 0.0, 0.75],
            [0.5, 0.0, 0.5],
            [0.25, 0.0, 0.0],
            [-0.25, 0.0, 0.5],
            [-0.75, 0.0, 0.5],
            [-1.25, 0.0, 1.0],
            [-0.75, 0.0, 1.5],
            [0.0, 0.0, 1.25],
            [-0.5, 0.0, 1.75],
            [-0.75, 0.0, 1.25],
            [-0.5, 0.0, 1.0],
            [-0.75, 0.0, 1.5],
            [-1.25, 0.0, 1.5],
            [-0.75, 0.0, 2.0],
            [-1.25, 0.0, 1.5],
            [-1.5, 0.0, 1.25],
            [-1.5, 0.0, 1.5],
            [-0.75, 0.0, 1.75],
            [-0.25, 0.0, 2.0],
            [-0.5, 0.0, 2.0],
            [0.25, 0.0, 1.5],
            [-0.25, 0.0, 1.5],
            [0.5, 0.0, 1.5],
            [0.25, 0.0, 1.5],
            [0.5, 0.0, 1.0],
            [1.25, 0.0, 0.25],
            [1.5, 0.0, 0.5],
            [2.0, 0.0, 1.0],
            [2.5, 0.0, 0.75],
            [2.75, 0.0, 0.5],
            [3.5, 0.0, 0.0],
            [3.0, 0.0, 0.5],
            [3.75, 0.0, 1.0],
            [3.25, 0.0, 0.5],
            [3.0, 0.0, 0.5],
            [2.5, 0.0, 0.25],
            [3.0, 0.0, 0.0],
            [3.0, 0.0, 0.5],
            [2.5, 0.0, 0.25],
            [3.0, 0.0, -0.5],
            [2.5, 0.0, -0.5],
            [2.5, 0.0, -0.25],
            [2.75, 0.0, -0.5],
            [3.0, 0.0, -1.25],
            [2.75, 0.0, -2.0],
            [3.0, 0.0, -2.75],
            [2.75, 0.0, -2.5],
            [2.75, 0.0, -2.0],
            [2.5, 0.0, -2.0],
            [2.25, 0.0, -1.75],
            [3.0, 0.0, -1.5],
            [3.75, 0.0, -1.0],
        ],
        &[
            [0.25, 0.0, 0.0],
            [0.75, 0.0, 0.5],
            [0.25, 0.0, 0.0],
            [0.5, 0.0, 0.25],
            [1.0, 0.0, 0.0],
            [1.75, 0.0, 0.25],
            [2.5, 0.0, -0.25],
            [3.0, 0.0, 0.0],
            [3.5, 0.0, -0.25],
            [3.5, 0.0, 0.25],
            [3.75, 0.0, 0.5],
            [3.5, 0.0, 0.25],
            [3.25, 0.0, 0.5],
            [3.75, 0.0, 0.25],
            [4.25, 0.0, 0.25],
            [4.0, 0.0, 0.25],
            [4.5, 0.0, -0.5],
            [5.0, 0.0, -1.25],
            [5.5, 0.0, -1.25],
            [5.0, 0.0, -1.0],
            [4.5, 0.0, -0.75],
            [4.75, 0.0, -0.5],
        ],
        72.12243546771086,
        72.12243546771086,
    ),
];

#[test]
fn fastdtw_matches_the_python_package() {
    let cost = |a: &DVec3, b: &DVec3| a.distance(*b);
    for (k, (x, y, fast, exact)) in PYTHON_CASES.iter().enumerate() {
        let x: Vec<DVec3> = x.iter().map(|p| DVec3::from_array(*p)).collect();
        let y: Vec<DVec3> = y.iter().map(|p| DVec3::from_array(*p)).collect();
        let f = fastdtw_with(&x, &y, 1, cost);
        let e = dtw_with(&x, &y, cost);
        assert!(
            (f - fast).abs() < 1e-9,
            "case {k}: fast {f} vs python {fast}"
        );
        assert!(
            (e - exact).abs() < 1e-9,
            "case {k}: exact {e} vs python {exact}"
        );
    }
}

fn points(max: usize) -> impl Strategy<Value = Vec<Vec3>> {
    prop::collection::vec((-5.0f32..5.0, -0.5f32..0.5, -5.0f32..5.0), 1..max)
        .prop_map(|v| v.into_iter().map(|(x, y, z)| Vec3::new(x, y, z)).collect())
}

proptest! {
    #[test]
    fn ndtw_is_in_unit_interval(a in points(40), b in points(40), fast in any::<bool>()) {
        let mode = if fast { DtwMode::VLNCE } else { DtwMode::Exact };
        let n = ndtw(&a, &b, 3.0, mode);
        prop_assert!((0.0..=1.0).contains(&n), "{}", n);
    }

    #[test]
    fn dtw_of_a_path_with_itself_is_zero(a in points(60), radius in 0usize..3) {
        prop_assert_eq!(dtw(&a, &a, DtwMode::Exact), 0.0);
        prop_assert_eq!(dtw(&a, &a, DtwMode::Fast { radius }), 0.0);
    }

    #[test]
    fn exact_dtw_is_at_most_fastdtw(a in points(60), b in points(60), radius in 0usize..3) {
        let e = dtw(&a, &b, DtwMode::Exact);
        let f = dtw(&a, &b, DtwMode::Fast { radius });
        prop_assert!(f.is_finite());
        prop_assert!(e <= f + 1e-9 * f.max(1.0), "exact {} fast {}", e, f);
    }
}
