//! Property tests of the simulator on generated apartments: motion never leaves navigable space
//! or passes through geometry, geodesics are consistent, generation and rendering are
//! deterministic, and a glTF round trip renders the same image.

use std::sync::{Arc, OnceLock};

use glam::Vec3;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use simcore::motion::{Action, MotionConfig, step};
use simcore::navmesh::NavMeshSettings;
use simcore::procgen::{ProcgenConfig, Split, generate_split_scene};
use simcore::render::CameraConfig;
use simcore::{Pose, World};

/// Twenty train apartments, built once for all tests of this binary.
fn worlds() -> &'static Vec<Arc<World>> {
    static W: OnceLock<Vec<Arc<World>>> = OnceLock::new();
    W.get_or_init(|| {
        (0..20)
            .map(|i| {
                let scene = generate_split_scene(Split::Train, i, &ProcgenConfig::default());
                Arc::new(
                    World::build(scene, &NavMeshSettings::default())
                        .expect("generated scenes are navigable"),
                )
            })
            .collect()
    })
}

fn random_pose(w: &World, rng: &mut Pcg64Mcg) -> Pose {
    Pose::new(
        w.navmesh().random_navigable_point(rng),
        rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
    )
}

/// Whether the straight move `a → b` passes through geometry, probed by rays at three heights
/// (ankle height is below anything the agent could not step over).
fn crosses_geometry(w: &World, a: Vec3, b: Vec3) -> bool {
    let d = b - a;
    let len = d.length();
    if len < 1e-6 {
        return false;
    }
    [0.3, 0.9, 1.4]
        .iter()
        .any(|&h| w.rays.cast(a + Vec3::Y * h, d / len, len).is_some())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20, ..ProptestConfig::default() })]

    #[test]
    fn random_actions_stay_navigable_and_never_cross_walls(scene in 0usize..20, seed in any::<u64>()) {
        let w = &worlds()[scene];
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let cfg = MotionConfig::default();
        let mut pose = random_pose(w, &mut rng);
        for i in 0..10_000 {
            let action = match rng.random_range(0..10) {
                0..=5 => Action::MoveForward,
                6 | 7 => Action::TurnLeft,
                _ => Action::TurnRight,
            };
            let next = step(w.navmesh(), pose, action, &cfg).pose;
            prop_assert!(w.navmesh().is_navigable(next.position), "step {} left navigable space at {}", i, next.position);
            prop_assert!(!crosses_geometry(w, pose.position, next.position), "step {} crossed geometry {} -> {}", i, pose.position, next.position);
            pose = next;
        }
    }

    #[test]
    fn geodesics_are_consistent(scene in 0usize..20, seed in any::<u64>()) {
        let w = &worlds()[scene];
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let nav = w.navmesh();
        for _ in 0..20 {
            let (a, b) = (nav.random_navigable_point(&mut rng), nav.random_navigable_point(&mut rng));
            let d = w.paths.geodesic_distance(a, b);
            prop_assert!(d.is_finite(), "points of the largest island are connected");
            prop_assert!(d >= a.distance(b) - 1e-4, "geodesic {} < euclidean {}", d, a.distance(b));
            let path = w.paths.shortest_path(a, b).unwrap();
            let len: f32 = path.points.windows(2).map(|p| p[0].distance(p[1])).sum();
            prop_assert!((len - d).abs() <= 0.01 * d.max(1e-3), "path length {} vs geodesic {}", len, d);
            prop_assert!(path.points.iter().all(|p| nav.is_navigable(*p)));
            for seg in path.points.windows(2) {
                prop_assert!(nav.line_of_sight(seg[0], seg[1]), "path segment leaves the navmesh");
            }
        }
    }
}

#[test]
fn regenerated_scene_is_identical() {
    for i in [0, 7, 19] {
        let cfg = ProcgenConfig::default();
        assert_eq!(
            generate_split_scene(Split::Train, i, &cfg),
            worlds()[i as usize].scene
        );
    }
}

#[test]
fn renders_identical_on_one_and_two_threads() {
    let cam = CameraConfig {
        width: 64,
        height: 64,
        depth: true,
        ..Default::default()
    };
    for w in worlds().iter().take(4) {
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let poses: Vec<Pose> = (0..24).map(|_| random_pose(w, &mut rng)).collect();
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| w.renderer.render_batch(&poses, &cam))
        };
        assert_eq!(run(1), run(2));
    }
}

#[test]
fn gltf_round_trip_renders_the_same_image() {
    let dir = tempfile::tempdir().unwrap();
    for (i, w) in worlds().iter().take(3).enumerate() {
        let path = dir.path().join(format!("scene{i}.glb"));
        simcore::save_scene(&w.scene, &path).unwrap();
        let back = simcore::load_scene(&path).unwrap();
        assert_eq!(back, w.scene);
        let again = World::build(back, &NavMeshSettings::default()).unwrap();
        let cam = CameraConfig {
            width: 96,
            height: 96,
            ..Default::default()
        };
        let mut rng = Pcg64Mcg::seed_from_u64(i as u64);
        for _ in 0..8 {
            let p = random_pose(w, &mut rng);
            assert_eq!(w.renderer.render(&p, &cam), again.renderer.render(&p, &cam));
        }
    }
}
