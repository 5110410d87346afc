//! Tests of instruction generation on generated apartments: grounding (every landmark named is
//! visible, every room named is on the path, turn words match the turns), template use,
//! variety and determinism, R2R-like length and vocabulary, degenerate paths, visibility.

use std::sync::OnceLock;

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;

use super::*;
use crate::dataset::{Vocab, split_words};
use crate::motion::Action;
use crate::navmesh::NavMeshSettings;
use crate::pose::{Pose, wrap_angle};
use crate::procgen::{ProcgenConfig, Split, generate_split_scene};
use crate::world::World;

/// An expert-like dense path along the shortest path's corners: 15° turns toward the next
/// corner, 0.25 m steps. `poses[i]` is where `actions[i]` is taken; the last action is STOP.
fn dense_path(world: &World, a: Vec3, b: Vec3, yaw0: f32) -> Option<(Vec<Pose>, Vec<Action>)> {
    let sp = world.paths.shortest_path(a, b)?;
    let turn = 15f32.to_radians();
    let mut pose = Pose::new(sp.points[0], yaw0);
    let (mut poses, mut actions) = (Vec::new(), Vec::new());
    for &target in &sp.points[1..] {
        for _ in 0..2000 {
            let d = target - pose.position;
            let dist = (d.x * d.x + d.z * d.z).sqrt();
            if dist < 0.125 {
                break;
            }
            let diff = wrap_angle(Pose::yaw_towards(pose.position, target) - pose.yaw);
            poses.push(pose);
            if diff.abs() > turn * 0.5 + 1e-4 {
                let (act, s) = if diff > 0.0 {
                    (Action::TurnLeft, 1.0)
                } else {
                    (Action::TurnRight, -1.0)
                };
                actions.push(act);
                pose.yaw = wrap_angle(pose.yaw + s * turn);
            } else {
                let next = pose.position + pose.forward() * 0.25;
                let e = target - next;
                if dist < 0.25 && (e.x * e.x + e.z * e.z).sqrt() >= dist {
                    // Overshooting would not get closer: this corner is reached.
                    poses.pop();
                    break;
                }
                actions.push(Action::MoveForward);
                pose.position += pose.forward() * 0.25;
                pose.position.y = target.y;
            }
        }
    }
    poses.push(pose);
    actions.push(Action::Stop);
    Some((poses, actions))
}

struct Case {
    world: usize,
    poses: Vec<Pose>,
    actions: Vec<Action>,
    seed: u64,
    instrs: Vec<GeneratedInstruction>,
}

struct Fixture {
    worlds: Vec<World>,
    cases: Vec<Case>,
}

const SCENES: u32 = 20;
const PATHS_PER_SCENE: usize = 4;

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let worlds: Vec<World> = (0..SCENES)
            .into_par_iter()
            .map(|i| {
                let scene = generate_split_scene(Split::Train, i, &ProcgenConfig::default());
                World::build(scene, &NavMeshSettings::default()).expect("procgen scenes build")
            })
            .collect();
        let mut cases = Vec::new();
        for (wi, world) in worlds.iter().enumerate() {
            let mut rng = Pcg64Mcg::seed_from_u64(1000 + wi as u64);
            let mut found = 0;
            for _ in 0..400 {
                if found == PATHS_PER_SCENE {
                    break;
                }
                let a = world.navmesh().random_navigable_point(&mut rng);
                let b = world.navmesh().random_navigable_point(&mut rng);
                let yaw0 = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
                let d = world.paths.geodesic_distance(a, b);
                if !(4.0..=16.0).contains(&d) {
                    continue;
                }
                let Some((poses, actions)) = dense_path(world, a, b, yaw0) else {
                    continue;
                };
                found += 1;
                cases.push(Case {
                    world: wi,
                    poses,
                    actions,
                    seed: (wi * 100 + found) as u64,
                    instrs: Vec::new(),
                });
            }
        }
        let cases = cases
            .into_par_iter()
            .map(|mut c| {
                let mut rng = Pcg64Mcg::seed_from_u64(c.seed);
                c.instrs =
                    generate_instructions(&worlds[c.world], &c.poses, &c.actions, &mut rng, 3);
                c
            })
            .collect();
        Fixture { worlds, cases }
    })
}

/// `(direction word, slight?)` sequence of a text: "left" / "right" (slight when one of
/// "slight", "slightly", "bear", "veer" is among the three words before) and "around".
fn turn_words(text: &str) -> Vec<TurnKind> {
    let w = split_words(text);
    let mut out = Vec::new();
    for (i, word) in w.iter().enumerate() {
        let slight = w[i.saturating_sub(3)..i]
            .iter()
            .rev()
            .take_while(|p| !["left", "right", "around"].contains(&p.as_str()))
            .any(|p| ["slight", "slightly", "bear", "veer"].contains(&p.as_str()));
        match word.as_str() {
            "left" => out.push(if slight {
                TurnKind::SlightLeft
            } else {
                TurnKind::Left
            }),
            "right" => out.push(if slight {
                TurnKind::SlightRight
            } else {
                TurnKind::Right
            }),
            "around" => out.push(TurnKind::Around),
            _ => {}
        }
    }
    out
}

#[test]
fn fixture_has_enough_paths() {
    let f = fixture();
    assert!(f.cases.len() >= 70, "{} paths", f.cases.len());
    assert!(f.cases.iter().all(|c| c.instrs.len() == 3));
    // The dense paths are sane: about one pose per 0.25 m or 15 degrees.
    assert!(f.cases.iter().all(|c| c.poses.len() < 400));
}

#[test]
fn landmarks_named_are_visible_from_the_path() {
    let f = fixture();
    let cam = CameraConfig::default();
    let mut named = 0;
    for c in &f.cases {
        let world = &f.worlds[c.world];
        let all: Vec<u32> = c.instrs.iter().flat_map(|g| g.landmarks.clone()).collect();
        if all.is_empty() {
            continue;
        }
        // Independent of the analysis: the free function, pose by pose.
        let mut seen: Vec<u32> = Vec::new();
        for p in &c.poses {
            for (o, px) in visible_objects(world, p, &cam) {
                if px >= 12 && !seen.contains(&o) {
                    seen.push(o);
                }
            }
        }
        for g in &c.instrs {
            for &o in &g.landmarks {
                named += 1;
                assert!(seen.contains(&o), "{}: object {o} is never visible", g.text);
                let cat = &world.scene.objects[o as usize].category;
                assert!(
                    g.text.contains(cat.as_str()),
                    "{} does not name {cat}",
                    g.text
                );
            }
        }
    }
    assert!(named > 100, "only {named} landmark mentions");
}

#[test]
fn rooms_named_are_on_the_path() {
    let f = fixture();
    for c in &f.cases {
        let scene = &f.worlds[c.world].scene;
        let on_path: Vec<u32> = c
            .poses
            .iter()
            .filter_map(|p| scene.room_at(p.position).map(|r| r.id))
            .collect();
        for g in &c.instrs {
            for r in &g.rooms {
                assert!(on_path.contains(r), "{}: room {r} is off the path", g.text);
            }
            for room in &scene.rooms {
                if !on_path.contains(&room.id) {
                    let phrase = format!("the {}", room.room_type);
                    let hit = g.text.to_lowercase().match_indices(&phrase).any(|(i, _)| {
                        // "the bedroom" must not be matched inside "the bedroom..."-words.
                        let after = g.text[i + phrase.len()..].chars().next();
                        !after.is_some_and(|ch| ch.is_alphanumeric())
                    });
                    assert!(
                        !hit,
                        "{}: names the {} off the path",
                        g.text, room.room_type
                    );
                }
            }
        }
    }
}

#[test]
fn turn_words_agree_with_the_turns() {
    let f = fixture();
    let cfg = InstructionConfig::default();
    let mut turns = 0;
    for c in &f.cases {
        for g in &c.instrs {
            let kinds: Vec<TurnKind> = g.turns.iter().map(|t| t.kind).collect();
            assert_eq!(turn_words(&g.text), kinds, "{}", g.text);
            let mut last_end = 0;
            for t in &g.turns {
                turns += 1;
                assert!(t.start >= last_end && t.end <= c.poses.len(), "{t:?}");
                last_end = t.end;
                let net: f32 = (t.start..t.end)
                    .map(|i| wrap_angle(c.poses[i + 1].yaw - c.poses[i].yaw))
                    .sum::<f32>()
                    .to_degrees();
                assert_eq!(
                    TurnKind::classify(net, &cfg),
                    Some(t.kind),
                    "{t:?}: net {net}"
                );
                // The turn happens in place mostly: the range starts and ends with turns.
                assert_ne!(c.actions[t.start], Action::MoveForward);
                assert_ne!(c.actions[t.end - 1], Action::MoveForward);
            }
        }
    }
    assert!(turns > 50, "only {turns} turns named");
}

#[test]
fn enough_patterns_and_they_are_used() {
    let distinct: std::collections::BTreeSet<&str> = PATTERNS.iter().map(|p| p.template).collect();
    assert_eq!(distinct.len(), PATTERNS.len(), "duplicate templates");
    assert!(PATTERNS.len() >= 30);
    // Every segment type has several patterns.
    use PatternKind as K;
    let groups: [&[K]; 8] = [
        &[K::Exit],
        &[K::Enter, K::EnterPrefix],
        &[K::Turn, K::TurnAt, K::SlightTurn, K::TurnAround],
        &[K::Straight, K::StraightDist, K::StraightShort],
        &[K::Pass, K::PassSee],
        &[K::Traverse, K::TraverseHall],
        &[K::StopNext, K::StopNear],
        &[K::StopRoom],
    ];
    for g in groups {
        let n = PATTERNS.iter().filter(|p| g.contains(&p.kind)).count();
        assert!(n >= 3, "{g:?} has {n} patterns");
    }
    let doorway = PATTERNS
        .iter()
        .filter(|p| p.template.contains("doorway"))
        .count();
    assert!(doorway >= 3);
    let f = fixture();
    let mut used = std::collections::BTreeSet::new();
    for g in f.cases.iter().flat_map(|c| &c.instrs) {
        used.extend(g.patterns.iter().copied());
    }
    println!("{} of {} patterns used", used.len(), PATTERNS.len());
    assert!(used.len() >= 30, "only {} patterns used", used.len());
}

#[test]
fn instructions_differ_and_are_deterministic() {
    let f = fixture();
    let mut all_same = 0;
    for c in &f.cases {
        let t: Vec<&str> = c.instrs.iter().map(|g| g.text.as_str()).collect();
        if t.iter().all(|x| *x == t[0]) {
            all_same += 1;
        }
    }
    assert_eq!(all_same, 0, "paths with three identical instructions");
    for c in f.cases.iter().step_by(9) {
        let mut rng = Pcg64Mcg::seed_from_u64(c.seed);
        let again = generate_instructions(&f.worlds[c.world], &c.poses, &c.actions, &mut rng, 3);
        assert_eq!(again, c.instrs);
    }
}

#[test]
fn instructions_look_like_r2r() {
    let f = fixture();
    let mut words = Vec::new();
    for g in f.cases.iter().flat_map(|c| &c.instrs) {
        let n = g.word_count();
        assert!(
            (MIN_WORDS..=MAX_WORDS).contains(&n),
            "{n} words: {}",
            g.text
        );
        words.push(n);
        for s in g.text.split_inclusive('.') {
            let s = s.trim();
            assert!(s.ends_with('.'), "{}", g.text);
            assert!(
                s.chars().next().is_some_and(|c| c.is_uppercase()),
                "{}",
                g.text
            );
        }
        assert!(
            !g.text.contains("  ") && !g.text.contains(" ,"),
            "{}",
            g.text
        );
        let w: Vec<&str> = g.text.split_whitespace().collect();
        for pair in w.windows(2) {
            let vowel = pair[1].starts_with(['a', 'e', 'i', 'o', 'u']);
            let bad = (pair[0].eq_ignore_ascii_case("a") && vowel)
                || (pair[0].eq_ignore_ascii_case("an") && !vowel);
            assert!(!bad, "article: {}", g.text);
        }
    }
    let mean = words.iter().sum::<usize>() as f64 / words.len() as f64;
    println!("{} instructions, mean {mean:.1} words", words.len());
    assert!((12.0..=45.0).contains(&mean), "mean {mean}");
}

#[test]
fn vocabulary_is_sensible() {
    let f = fixture();
    let texts: Vec<&str> = f
        .cases
        .iter()
        .flat_map(|c| c.instrs.iter().map(|g| g.text.as_str()))
        .take(200)
        .collect();
    assert_eq!(texts.len(), 200);
    let vocab = Vocab::from_corpus(&texts, 1);
    println!("vocabulary of 200 instructions: {} words", vocab.len());
    assert!((80..=400).contains(&vocab.len()), "{}", vocab.len());
    for w in ["walk", "turn", "left", "right", "stop", "the", "kitchen"] {
        assert!(vocab.index_of(w).is_some(), "missing {w}");
    }
}

#[test]
fn degenerate_paths_do_not_panic() {
    let f = fixture();
    let world = &f.worlds[0];
    let mut rng = Pcg64Mcg::seed_from_u64(3);
    assert!(generate_instructions(world, &[], &[], &mut rng, 2).len() == 2);
    let p = f.cases[0].poses[0];
    let one = generate_instructions(world, &[p], &[Action::Stop], &mut rng, 3);
    assert_eq!(one.len(), 3);
    assert!(
        one.iter()
            .all(|g| g.text.ends_with('.') && g.turns.is_empty())
    );
}

#[test]
fn print_examples() {
    let f = fixture();
    for c in f.cases.iter().step_by(8).take(10) {
        let scene = &f.worlds[c.world].scene;
        println!(
            "[{} | {} poses] {}",
            scene.id,
            c.poses.len(),
            c.instrs[0].text
        );
    }
    let c = &f.cases[0];
    for g in &c.instrs {
        println!("  variant: {}", g.text);
    }
}

#[test]
fn visibility_counts_object_pixels() {
    let f = fixture();
    let world = &f.worlds[0];
    let lookup = ObjectLookup::new(&world.scene);
    let cam = CameraConfig::default();
    // Stand 1.2 m in front of an object's centre, facing it.
    let mut checked = 0;
    for o in &world.scene.objects {
        let c = o.center();
        for k in 0..8 {
            let yaw = k as f32 * std::f32::consts::FRAC_PI_4;
            let from = Pose::new(Vec3::new(c.x, 0.0, c.z), yaw);
            let p = from.position - from.forward() * 1.5;
            if !world.navmesh().is_navigable(p) {
                continue;
            }
            let pose = Pose::new(p, yaw);
            let seen = lookup.visible_objects(world, &pose, &cam);
            let px: u32 = seen.iter().map(|s| s.1).sum();
            assert!(px <= cam.width * cam.height);
            assert!(seen.windows(2).all(|w| w[0].1 >= w[1].1));
            if seen.iter().any(|s| s.0 == o.id && s.1 >= 12) {
                checked += 1;
            }
            assert_eq!(seen, visible_objects(world, &pose, &cam));
            break;
        }
    }
    assert!(checked >= 3, "{checked} objects seen from 1.5 m");
}
