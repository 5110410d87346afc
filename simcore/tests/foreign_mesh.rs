//! A user's own mesh (no annotations, no materials) goes through the
//! same path as our scenes: load → navmesh → geodesics → motion → render.

use std::fmt::Write;

use glam::Vec3;
use simcore::motion::{Action, MotionConfig, step};
use simcore::navmesh::NavMeshSettings;
use simcore::render::CameraConfig;
use simcore::{Pose, World};

#[test]
fn an_unannotated_obj_scan_is_navigable() {
    // The two-room fixture written as a plain OBJ without materials or annotations. Like
    // Recast, the navmesh takes "upward facing" from the triangle winding, so a scan must be
    // wound consistently (Matterport3D, HM3D and Replica are).
    let s = simcore::fixtures::two_rooms();
    let mut obj = String::from("# two rooms\no scan\n");
    for p in &s.mesh.positions {
        writeln!(obj, "v {} {} {}", p.x, p.y, p.z).unwrap();
    }
    for t in &s.mesh.triangles {
        writeln!(obj, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1).unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scan.obj");
    std::fs::write(&path, obj).unwrap();
    let scene = simcore::load_scene(&path).unwrap();
    assert!(scene.rooms.is_empty() && scene.objects.is_empty());
    assert!(scene.materials.iter().all(|m| m.double_sided));
    let world = World::build(scene, &NavMeshSettings::default()).unwrap();
    let (a, b) = (Vec3::new(1.0, 0.0, 0.5), Vec3::new(7.0, 0.0, 0.5));
    assert!(world.navmesh().is_navigable(a) && world.navmesh().is_navigable(b));
    let d = world.paths.geodesic_distance(a, b);
    assert!(
        d > 6.3 && d < 8.0,
        "around the wall through the door (straight line 6.0): {d}"
    );
    let mut pose = Pose::new(a, -std::f32::consts::FRAC_PI_2);
    for _ in 0..40 {
        pose = step(
            world.navmesh(),
            pose,
            Action::MoveForward,
            &MotionConfig::default(),
        )
        .pose;
        assert!(world.navmesh().is_navigable(pose.position));
    }
    assert!(
        pose.position.x < 3.96,
        "the dividing wall stops the agent: {}",
        pose.position
    );
    let frame = world.renderer.render(
        &Pose::new(Vec3::new(2.0, 0.0, 2.0), 0.5),
        &CameraConfig::default(),
    );
    assert!(
        frame
            .rgb
            .chunks(3)
            .filter(|p| p.iter().any(|&c| c > 0))
            .count()
            > 4000,
        "the view is filled"
    );
}
