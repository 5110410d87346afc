//! Scene frames and floors on real-style meshes: a Matterport3D-style Z-up `.glb` and its Y-up
//! copy give the same navmesh, geodesics, renders and metrics; agents start on the floor of a
//! closed room (not on its roof) and on every storey's floor.

use glam::Vec3;
use rand::SeedableRng;
use simcore::fixtures::{habitat_style_glb, push_box};
use simcore::frame::UpAxisChoice;
use simcore::navmesh::NavMeshSettings;
use simcore::procgen::{ProcgenConfig, Split, generate_split_scene};
use simcore::render::CameraConfig;
use simcore::source::SceneSource;
use simcore::{Material, Mesh, Pose, Scene, Segment, SegmentLabel, World};

fn source(dir: &std::path::Path, up_axis: UpAxisChoice) -> SceneSource {
    SceneSource {
        scenes_dir: Some(dir.to_path_buf()),
        up_axis,
        ..Default::default()
    }
}

#[test]
fn z_up_mp3d_glb_and_its_y_up_copy_are_the_same_world() {
    let mut scene = generate_split_scene(Split::Train, 1, &ProcgenConfig::default());
    scene.rooms.clear();
    scene.objects.clear();
    for s in &mut scene.segments {
        s.label = SegmentLabel::Structure;
    }
    let dir = tempfile::tempdir().unwrap();
    let mp3d = dir.path().join("mp3d/scanA/scanA.glb");
    std::fs::create_dir_all(mp3d.parent().unwrap()).unwrap();
    std::fs::write(&mp3d, habitat_style_glb(&scene)).unwrap();
    let y_up = dir.path().join("mine/apartment.glb");
    std::fs::create_dir_all(y_up.parent().unwrap()).unwrap();
    simcore::save_scene(&scene, &y_up).unwrap();

    let nav = NavMeshSettings::default();
    let auto = source(dir.path(), UpAxisChoice::Auto);
    let a = auto.world("mp3d/scanA/scanA.glb", &nav).unwrap();
    let b = auto.world("mine/apartment.glb", &nav).unwrap();
    assert_eq!(
        a.scene.mesh.positions, b.scene.mesh.positions,
        "rotated back exactly"
    );
    assert_eq!(a.navmesh().num_cells(), b.navmesh().num_cells());
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(7);
    let cam = CameraConfig::default();
    for _ in 0..20 {
        let (p, q) = (
            b.navmesh().random_navigable_point(&mut rng),
            b.navmesh().random_navigable_point(&mut rng),
        );
        assert_eq!(
            a.paths.geodesic_distance(p, q),
            b.paths.geodesic_distance(p, q)
        );
        let pose = Pose::new(p, 0.7);
        assert_eq!(
            a.renderer.render(&pose, &cam).rgb,
            b.renderer.render(&pose, &cam).rgb
        );
    }

    // Read as Y-up (what simcore did before frames existed) the same file is another world:
    // the habitat-frame start is not on its navmesh.
    let wrong = source(dir.path(), UpAxisChoice::Y)
        .world("mp3d/scanA/scanA.glb", &nav)
        .unwrap();
    let start = b.navmesh().random_navigable_point(&mut rng);
    assert!(b.navmesh().is_navigable(start));
    assert!(!wrong.navmesh().is_navigable(start));
    // Forcing Z on the Y-up copy rotates it away too.
    let forced = source(dir.path(), UpAxisChoice::Z)
        .world("mine/apartment.glb", &nav)
        .unwrap();
    assert_ne!(forced.scene.mesh.positions, b.scene.mesh.positions);
}

fn plain(name: &str) -> Material {
    Material {
        name: name.into(),
        base_color: [0.6, 0.6, 0.6],
        texture: None,
        double_sided: false,
    }
}

/// A closed room `w × d` whose walls, floor slab and ceiling slab are solid boxes (a modelled
/// room: the top of the ceiling is walkable and larger than the floor), at height `y0`, with a
/// 1 m table.
fn closed_room(mesh: &mut Mesh, y0: f32, w: f32, d: f32) {
    let t = 0.2;
    push_box(
        mesh,
        Vec3::new(-t, y0 - t, -t),
        Vec3::new(w + t, y0, d + t),
        0,
    );
    push_box(
        mesh,
        Vec3::new(-t, y0 + 2.6, -t),
        Vec3::new(w + t, y0 + 2.6 + t, d + t),
        0,
    );
    push_box(
        mesh,
        Vec3::new(-t, y0, -t),
        Vec3::new(0.0, y0 + 2.6, d + t),
        0,
    );
    push_box(
        mesh,
        Vec3::new(w, y0, -t),
        Vec3::new(w + t, y0 + 2.6, d + t),
        0,
    );
    push_box(mesh, Vec3::new(0.0, y0, -t), Vec3::new(w, y0 + 2.6, 0.0), 0);
    push_box(
        mesh,
        Vec3::new(0.0, y0, d),
        Vec3::new(w, y0 + 2.6, d + t),
        0,
    );
    push_box(
        mesh,
        Vec3::new(2.0, y0, 2.0),
        Vec3::new(3.0, y0 + 0.75, 3.0),
        0,
    );
}

fn scene_of(mesh: Mesh, id: &str) -> Scene {
    let n = mesh.triangles.len() as u32;
    Scene {
        id: id.into(),
        mesh,
        materials: vec![plain("wall")],
        textures: Vec::new(),
        segments: vec![Segment {
            name: "structure".into(),
            label: SegmentLabel::Structure,
            tris: 0..n,
        }],
        rooms: Vec::new(),
        objects: Vec::new(),
    }
}

#[test]
fn agents_start_on_the_floor_of_a_closed_room_not_its_roof() {
    let mut mesh = Mesh::default();
    closed_room(&mut mesh, 0.0, 6.0, 5.0);
    let world = World::build(scene_of(mesh, "closed"), &NavMeshSettings::default()).unwrap();
    let nav = world.navmesh();
    let largest = &nav.islands()[nav.largest_island() as usize];
    assert!(
        largest.mean_y > 2.0,
        "the roof is the largest island: {largest:?}"
    );
    assert!(!largest.floor, "{largest:?}");
    let main = &nav.islands()[nav.main_island() as usize];
    assert!(main.floor && main.mean_y.abs() < 0.05, "{main:?}");
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
    for _ in 0..200 {
        let p = nav.random_navigable_point(&mut rng);
        assert!(p.y.abs() < 0.05, "a start off the floor: {p}");
    }
    // The table top is an island but not a floor.
    assert!(
        nav.islands()
            .iter()
            .any(|i| (i.mean_y - 0.75).abs() < 0.05 && !i.floor)
    );
    assert_eq!(nav.floor_levels().len(), 1);

    // Open (no ceiling): the floor is still the floor.
    let mut open = Mesh::default();
    push_box(
        &mut open,
        Vec3::new(-0.2, -0.2, -0.2),
        Vec3::new(6.2, 0.0, 5.2),
        0,
    );
    push_box(
        &mut open,
        Vec3::new(2.0, 0.0, 2.0),
        Vec3::new(3.0, 0.75, 3.0),
        0,
    );
    let world = World::build(scene_of(open, "open"), &NavMeshSettings::default()).unwrap();
    let nav = world.navmesh();
    assert!(nav.islands()[nav.main_island() as usize].mean_y.abs() < 0.05);
}

#[test]
fn a_two_storey_closed_mesh_has_two_floors_and_two_levels() {
    let mut mesh = Mesh::default();
    closed_room(&mut mesh, 0.0, 6.0, 5.0);
    closed_room(&mut mesh, 3.0, 6.0, 5.0);
    let world = World::build(scene_of(mesh, "two"), &NavMeshSettings::default()).unwrap();
    let nav = world.navmesh();
    let floors: Vec<f32> = nav
        .floor_islands()
        .iter()
        .map(|&i| nav.islands()[i as usize].mean_y)
        .collect();
    assert_eq!(floors.len(), 2, "{:?}", nav.islands());
    assert!(floors.iter().any(|y| y.abs() < 0.05) && floors.iter().any(|y| (y - 3.0).abs() < 0.05));
    let levels = nav.floor_levels();
    assert_eq!(levels.len(), 2, "{levels:?}");
    // Each level's map shows a floor; a height with no storey shows none.
    let floor_px = |level: f32| {
        simcore::topdown::render_topdown_level(&world, &[], &[], 10.0, Some(level))
            .pixels()
            .filter(|p| p.0 == [200, 200, 200])
            .count()
    };
    let (f0, f1) = (floor_px(levels[0]), floor_px(levels[1]));
    assert!(f0 > 1000 && f1 > 1000, "{f0} {f1}");
    assert_eq!(floor_px(20.0), 0);
}

#[test]
fn a_modelled_scene_gets_landmarks_from_its_node_names() {
    // The two-room fixture as a modeller would export it: no simcore annotations, the box node
    // named "Red_Sofa.001" and the walls "Walls".
    let mut scene = simcore::fixtures::two_rooms();
    scene.rooms.clear();
    scene.objects.clear();
    for s in &mut scene.segments {
        s.name = match s.label {
            SegmentLabel::Object(_) => "Red_Sofa.001".into(),
            _ => "Walls".into(),
        };
        s.label = SegmentLabel::Structure;
    }
    let dir = tempfile::tempdir().unwrap();
    simcore::save_scene(&scene, &dir.path().join("flat.glb")).unwrap();
    let loaded = source(dir.path(), UpAxisChoice::Auto)
        .load("flat.glb")
        .unwrap();
    assert_eq!(loaded.objects.len(), 1, "{:?}", loaded.objects);
    let sofa = &loaded.objects[0];
    assert_eq!(
        (sofa.category.as_str(), sofa.color.as_str()),
        ("sofa", "red")
    );
    assert_eq!(
        (sofa.aabb_min, sofa.aabb_max),
        (Vec3::new(6.0, 0.0, 1.0), Vec3::new(6.6, 0.8, 1.6))
    );
    assert!(
        loaded
            .segments
            .iter()
            .any(|s| s.label == SegmentLabel::Object(0))
    );
}
