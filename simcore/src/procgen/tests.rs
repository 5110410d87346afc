//! Tests of the generator: determinism, every geometry and furniture rule on many seeds,
//! splits and seeds, config validation.

use super::layout::Rect;
use super::*;
use crate::catalog;
use proptest::prelude::*;

fn apt(seed: u64) -> Apartment {
    build_apartment(&format!("t/{seed}"), seed, &ProcgenConfig::default())
}

fn aabb_rect(o: &Object) -> Rect {
    Rect {
        x0: o.aabb_min.x,
        z0: o.aabb_min.z,
        x1: o.aabb_max.x,
        z1: o.aabb_max.z,
    }
}

fn segment(s: &Scene, label: &SegmentLabel) -> std::ops::Range<usize> {
    let seg = s.segments.iter().find(|g| &g.label == label);
    seg.map_or(0..0, |g| g.tris.start as usize..g.tris.end as usize)
}

fn normal(s: &Scene, t: usize) -> Vec3 {
    let [a, b, c] = s.mesh.corners(t);
    (b - a).cross(c - a)
}

/// Every rule about one apartment; returns the problems found.
fn check(a: &Apartment, cfg: &ProcgenConfig) -> Vec<String> {
    let s = &a.scene;
    let mut p = Vec::new();
    if let Err(e) = s.validate() {
        p.extend(e);
    }
    let n = s.rooms.len();
    if n < cfg.min_rooms as usize || n > cfg.max_rooms as usize {
        p.push(format!("{n} rooms"));
    }
    for (i, r) in s.rooms.iter().enumerate() {
        if s.rooms[..i].iter().any(|o| o.room_type == r.room_type) {
            p.push(format!("duplicate room type {}", r.room_type));
        }
        let f = &r.footprint;
        let area2: f32 = (0..f.len())
            .map(|k| {
                let (u, v) = (f[k], f[(k + 1) % f.len()]);
                u[1] * v[0] - u[0] * v[1]
            })
            .sum();
        if area2 <= 0.0 {
            p.push(format!("room {i} footprint not CCW from above"));
        }
        let (w, d) = ((f[0][0] - f[2][0]).abs(), (f[0][1] - f[2][1]).abs());
        if w.min(d) < cfg.min_room_side - 1e-4 || w.max(d) > cfg.max_room_side + 1e-4 {
            p.push(format!("room {i} is {w} x {d}"));
        }
    }
    // Reachability through doors from room 0.
    let mut seen = vec![false; n];
    let mut stack = vec![0usize];
    seen[0] = true;
    while let Some(r) = stack.pop() {
        for d in &a.doors {
            for (x, y) in [(d.rooms[0], d.rooms[1]), (d.rooms[1], d.rooms[0])] {
                if x as usize == r && !seen[y as usize] {
                    seen[y as usize] = true;
                    stack.push(y as usize);
                }
            }
        }
    }
    if !seen.iter().all(|&v| v) {
        p.push("not every room is reachable".into());
    }
    // Objects: inside their room, clear of door zones and of each other.
    let rects: Vec<Rect> = s
        .rooms
        .iter()
        .map(|r| Rect {
            x0: r.footprint[2][0],
            z0: r.footprint[2][1],
            x1: r.footprint[0][0],
            z1: r.footprint[0][1],
        })
        .collect();
    let zones: Vec<Rect> = a
        .doors
        .iter()
        .flat_map(|d| door_zones(d, &rects, cfg))
        .collect();
    for (i, o) in s.objects.iter().enumerate() {
        let f = aabb_rect(o);
        let Some(room) = o.room.and_then(|r| rects.get(r as usize)) else {
            p.push(format!("object {i} has no room"));
            continue;
        };
        if !room.expand(-cfg.wall_thickness * 0.5).contains(&f) {
            p.push(format!("object {i} ({}) outside its room", o.category));
        }
        if let Some(z) = zones.iter().find(|z| z.intersects(&f)) {
            p.push(format!("object {i} ({}) in door zone {z:?}", o.category));
        }
        for (j, q) in s.objects[..i].iter().enumerate() {
            if aabb_rect(q).expand(OBJECT_GAP - 1e-3).intersects(&f) {
                p.push(format!("objects {j} and {i} overlap"));
            }
        }
        if o.aabb_max.y > cfg.wall_height || o.aabb_min.y < 0.0 {
            p.push(format!("object {i} height out of range"));
        }
        if s.rooms[room_index(o)].room_type == "hallway"
            && catalog::category(&o.category).is_some_and(|c| !c.small)
        {
            p.push(format!("big {} in the hallway", o.category));
        }
    }
    // Floor and ceiling orientation.
    for (i, r) in s.rooms.iter().enumerate() {
        let tris = segment(s, &SegmentLabel::Room(i as u32));
        if tris.len() != 4 {
            p.push(format!(
                "room {i} has {} floor/ceiling triangles",
                tris.len()
            ));
        }
        for t in tris {
            let nrm = normal(s, t).normalize();
            let y = s.mesh.corners(t)[0].y;
            let want = if y == 0.0 { Vec3::Y } else { Vec3::NEG_Y };
            if nrm.dot(want) < 0.999 {
                p.push(format!(
                    "room {i} ({}) triangle {t} faces {nrm}",
                    r.room_type
                ));
            }
        }
    }
    for t in 0..s.mesh.triangles.len() {
        if normal(s, t).length() < 1e-8 {
            p.push(format!("triangle {t} is degenerate"));
        }
    }
    p
}

fn room_index(o: &Object) -> usize {
    o.room.unwrap_or(0) as usize
}

#[test]
fn same_seed_same_scene_and_different_seeds_differ() {
    let cfg = ProcgenConfig::default();
    let a = generate_apartment("x", 42, &cfg);
    assert_eq!(a, generate_apartment("x", 42, &cfg));
    let b = generate_apartment("x", 43, &cfg);
    assert_ne!(a.mesh, b.mesh);
    // Threads do not matter: generate concurrently and compare.
    let handles: Vec<_> = (0..4)
        .map(|_| std::thread::spawn(|| generate_apartment("x", 42, &ProcgenConfig::default())))
        .collect();
    for h in handles {
        assert_eq!(h.join().ok(), Some(a.clone()));
    }
}

#[test]
fn apartments_obey_every_rule_for_many_seeds() {
    let cfg = ProcgenConfig::default();
    let mut counts = vec![0u32; 11];
    for seed in 0..200 {
        let a = apt(seed);
        let problems = check(&a, &cfg);
        assert!(problems.is_empty(), "seed {seed}: {problems:#?}");
        counts[a.scene.rooms.len()] += 1;
    }
    // Every room count in the range occurs.
    for n in cfg.min_rooms..=cfg.max_rooms {
        assert!(
            counts[n as usize] > 0,
            "no apartment with {n} rooms: {counts:?}"
        );
    }
}

#[test]
fn required_furniture_mostly_present() {
    let mut missing = 0;
    let mut total = 0;
    for seed in 0..100 {
        let s = apt(seed).scene;
        for r in &s.rooms {
            let Some(f) = catalog::furnishing(&r.room_type) else {
                continue;
            };
            for group in f.required {
                total += 1;
                if !s
                    .objects
                    .iter()
                    .any(|o| o.room == Some(r.id) && group.contains(&o.category.as_str()))
                {
                    let req = group[0];
                    missing += 1;
                    let f = &r.footprint;
                    let (w, d) = (f[0][0] - f[2][0], f[0][1] - f[2][1]);
                    println!("missing {req} in the {w} x {d} m {}", r.room_type);
                }
            }
        }
    }
    assert!(
        missing * 20 <= total,
        "{missing} of {total} required objects missing"
    );
}

#[test]
fn no_duplicated_coplanar_structure_faces() {
    for seed in 0..40 {
        let s = apt(seed).scene;
        let tris = segment(&s, &SegmentLabel::Structure);
        // Structure faces are quads: two consecutive triangles.
        let mut quads = Vec::new();
        for t in tris.step_by(2) {
            let n = normal(&s, t).normalize();
            let [a, b, c] = s.mesh.corners(t);
            let [_, _, d] = s.mesh.corners(t + 1);
            let lo = a.min(b).min(c).min(d);
            let hi = a.max(b).max(c).max(d);
            quads.push((n, lo, hi));
        }
        for (i, (n, lo, hi)) in quads.iter().enumerate() {
            for (m, lo2, hi2) in &quads[..i] {
                if n.dot(*m) < 0.999 {
                    continue;
                }
                let axis = n.abs().max_position();
                if (lo[axis] - lo2[axis]).abs() > 1e-5 {
                    continue;
                }
                let overlap = (hi.min(*hi2) - lo.max(*lo2)).to_array();
                let positive = (0..3).filter(|&k| k != axis).all(|k| overlap[k] > 1e-5);
                assert!(
                    !positive,
                    "seed {seed}: coplanar faces overlap {lo} {hi} / {lo2} {hi2}"
                );
            }
        }
    }
}

#[test]
fn walls_enclose_every_room() {
    // Horizontal rays from each room centre hit a structure triangle before leaving it,
    // except through door openings (below door height) — test at head height above them.
    let cfg = ProcgenConfig::default();
    for seed in 0..30 {
        let s = apt(seed).scene;
        let tris = segment(&s, &SegmentLabel::Structure);
        for r in &s.rooms {
            let c = Vec3::new(
                (r.footprint[0][0] + r.footprint[2][0]) * 0.5,
                cfg.door_height + 0.2,
                (r.footprint[0][1] + r.footprint[2][1]) * 0.5,
            );
            for k in 0..16 {
                let dir =
                    crate::pose::Pose::new(Vec3::ZERO, k as f32 * std::f32::consts::FRAC_PI_8)
                        .forward();
                let hit = tris.clone().any(|t| {
                    let [a, b, cc] = s.mesh.corners(t);
                    ray_hits(c, dir, a, b, cc)
                });
                assert!(hit, "seed {seed}: ray from {} centre escapes", r.room_type);
            }
        }
    }
}

/// Möller–Trumbore, front or back face.
fn ray_hits(o: Vec3, d: Vec3, a: Vec3, b: Vec3, c: Vec3) -> bool {
    let (e1, e2) = (b - a, c - a);
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det.abs() < 1e-9 {
        return false;
    }
    let inv = 1.0 / det;
    let s = o - a;
    let u = s.dot(p) * inv;
    let q = s.cross(e1);
    let v = d.dot(q) * inv;
    u >= -1e-6 && v >= -1e-6 && u + v <= 1.0 + 1e-6 && e2.dot(q) * inv > 0.0
}

#[test]
fn wall_faces_face_their_rooms() {
    // Every structure face whose front side lies inside a room gets that room's wall
    // material (or the trim), and faces pointing outside get the exterior material.
    for seed in 0..30 {
        let s = apt(seed).scene;
        let ext = s.materials.iter().position(|m| m.name == "exterior wall");
        for t in segment(&s, &SegmentLabel::Structure) {
            let [a, b, c] = s.mesh.corners(t);
            let n = normal(&s, t).normalize();
            let probe = (a + b + c) / 3.0 + n * 0.01;
            let mat = &s.materials[s.mesh.tri_material[t] as usize];
            match s.room_at(probe) {
                Some(r) => {
                    let ok =
                        mat.name == format!("{} wall", r.room_type) || mat.name == "door frame";
                    assert!(ok, "seed {seed}: {} faces into {}", mat.name, r.room_type);
                }
                None => assert_eq!(
                    Some(s.mesh.tri_material[t] as usize),
                    ext,
                    "seed {seed}: {} faces outside at {probe}",
                    mat.name
                ),
            }
        }
    }
}

#[test]
fn triangle_counts() {
    let counts: Vec<usize> = (0..50).map(|s| apt(s).scene.mesh.triangles.len()).collect();
    let min = counts.iter().min().copied().unwrap_or(0);
    let max = counts.iter().max().copied().unwrap_or(0);
    let mean = counts.iter().sum::<usize>() as f64 / counts.len() as f64;
    let eight: Vec<usize> = (0..200)
        .map(apt)
        .filter(|a| a.scene.rooms.len() == 8)
        .map(|a| a.scene.mesh.triangles.len())
        .collect();
    let eight_max = eight.iter().max().copied().unwrap_or(0);
    let s = apt(0).scene;
    println!(
        "triangles over seeds 0..50: min {min} mean {mean:.0} max {max}; 8-room max {eight_max} \
         ({} eight-room scenes of 200); seed 0: {} materials, {} textures, {} objects",
        eight.len(),
        s.materials.len(),
        s.textures.len(),
        s.objects.len()
    );
    assert!(eight_max <= 4500, "{eight_max}");
}

#[test]
fn splits_and_seeds() {
    for sp in Split::ALL {
        assert_eq!(sp.name().parse::<Split>(), Ok(sp));
        assert_eq!(sp.to_string(), sp.name());
    }
    let err = "validation".parse::<Split>().unwrap_err().to_string();
    assert!(
        err.contains("validation") && err.contains("val_unseen"),
        "{err}"
    );
    for i in [0u32, 1, 17, 999_999, u32::MAX] {
        assert_eq!(scene_seed(Split::Train, i), scene_seed(Split::ValSeen, i));
        assert_eq!(scene_id(Split::ValSeen, i), scene_id(Split::Train, i));
        for j in [0u32, 1, 17, 999_999, u32::MAX] {
            let train = scene_seed(Split::Train, j);
            assert_ne!(scene_seed(Split::ValUnseen, i), train);
            assert_ne!(scene_seed(Split::Test, i), train);
            assert_ne!(scene_seed(Split::Test, i), scene_seed(Split::ValUnseen, j));
        }
    }
    assert_eq!(scene_id(Split::Train, 17), "procgen/train/000017");
    assert_eq!(scene_id(Split::Test, 3), "procgen/test/000003");
    let mut bases: Vec<u64> = Split::ALL.iter().map(|&s| episode_seed_base(s)).collect();
    bases.sort_unstable();
    assert!(bases.windows(2).all(|w| w[1] - w[0] >= 1 << 56));
    let s = generate_split_scene(Split::ValSeen, 5, &ProcgenConfig::default());
    assert_eq!(
        s,
        generate_split_scene(Split::Train, 5, &ProcgenConfig::default())
    );
    assert_eq!(s.id, "procgen/train/000005");
}

#[test]
fn config_validation_lists_every_problem() {
    assert_eq!(ProcgenConfig::default().validate(), Ok(()));
    let bad = ProcgenConfig {
        min_rooms: 2,
        max_rooms: 1,
        door_width: 2.4,
        wall_height: f32::NAN,
        texture_size: 48,
        ..ProcgenConfig::default()
    };
    let problems = bad.validate().unwrap_err();
    assert!(problems.len() >= 5, "{problems:#?}");
    for field in ["min_rooms", "door_width", "wall_height", "texture_size"] {
        assert!(
            problems.iter().any(|p| p.contains(field)),
            "{field}: {problems:#?}"
        );
    }
    // Generation still works on the clamped config.
    let s = generate_apartment("bad", 1, &bad);
    assert_eq!(s.validate(), Ok(()));
    assert!(
        bad.sanitized().validate().is_ok(),
        "{:?}",
        bad.sanitized().validate()
    );
}

#[test]
fn config_serde() {
    let cfg: ProcgenConfig = serde_json::from_str(r#"{"max_rooms": 5}"#).unwrap_or_default();
    assert_eq!(cfg.max_rooms, 5);
    assert_eq!(cfg.min_rooms, 3);
    assert!(serde_json::from_str::<ProcgenConfig>(r#"{"max_room": 5}"#).is_err());
    let text = toml::to_string(&ProcgenConfig::default()).unwrap_or_default();
    assert_eq!(
        toml::from_str::<ProcgenConfig>(&text).ok(),
        Some(ProcgenConfig::default())
    );
}

#[test]
fn room_count_follows_the_config() {
    let cfg = ProcgenConfig {
        min_rooms: 5,
        max_rooms: 5,
        ..ProcgenConfig::default()
    };
    for seed in 0..20 {
        let a = build_apartment("c", seed, &cfg);
        assert_eq!(a.scene.rooms.len(), 5);
        assert!(check(&a, &cfg).is_empty(), "{:?}", check(&a, &cfg));
    }
    let ten = ProcgenConfig {
        min_rooms: 10,
        max_rooms: 10,
        ..ProcgenConfig::default()
    };
    let a = build_apartment("c", 3, &ten);
    assert!(check(&a, &ten).is_empty(), "{:?}", check(&a, &ten));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn any_seed_gives_a_valid_apartment(seed in any::<u64>()) {
        let cfg = ProcgenConfig::default();
        let a = build_apartment("p", seed, &cfg);
        let problems = check(&a, &cfg);
        prop_assert!(problems.is_empty(), "{:#?}", problems);
    }
}
