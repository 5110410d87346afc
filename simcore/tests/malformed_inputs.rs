//! Input decoders under corrupted input: scene files (GLB, glTF with its buffer, OBJ), episode
//! files, ground truth and predictions, each taken from a valid file and then truncated or
//! with bytes flipped, must come back as `Ok` or as an error naming the file — never a
//! panic. (A fuzzer in the proptest manner, on stable Rust.) 256 cases per decoder by default;
//! `FUZZ_CASES=1000000` for the long run whose figures are in BENCHMARKS.md.

use std::path::Path;

use proptest::prelude::*;

/// A valid file's bytes after `cut` (keep this share) and `flips` ((position share, xor)).
fn corrupt(valid: &[u8], cut: f64, flips: &[(f64, u8)]) -> Vec<u8> {
    let keep = ((valid.len() as f64 * cut).round() as usize).min(valid.len());
    let mut b = valid[..keep].to_vec();
    for &(at, x) in flips {
        if !b.is_empty() {
            let i = ((b.len() - 1) as f64 * at) as usize;
            b[i] ^= x.max(1);
        }
    }
    b
}

/// Writes `bytes` as `name` in a fresh directory and calls `read` on it; an error must name
/// the file.
fn survives<T, E: std::fmt::Display>(
    name: &str,
    bytes: &[u8],
    read: impl Fn(&Path) -> Result<T, E>,
) -> Result<(), TestCaseError> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, bytes).unwrap();
    if let Err(e) = read(&path) {
        let msg = e.to_string();
        prop_assert!(
            msg.contains(name) || msg.contains(&*dir.path().to_string_lossy()),
            "the error does not name the file: {msg}"
        );
    }
    Ok(())
}

/// Cases per test: `FUZZ_CASES`, else 256 (CI's short run).
fn cases() -> u32 {
    std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(256)
}

fn edits() -> impl Strategy<Value = (f64, Vec<(f64, u8)>)> {
    (
        prop_oneof![Just(1.0), 0.0f64..1.0],
        proptest::collection::vec((0.0f64..1.0, any::<u8>()), 0..6),
    )
}

const EPISODES: &str = r#"{"episodes": [{"episode_id": 1, "trajectory_id": 4, "scene_id": "mp3d/x/x.glb",
 "start_position": [1.0, 0.0, 2.0], "start_rotation": [0.0, 0.7071, 0.0, 0.7071],
 "info": {"geodesic_distance": 5.5},
 "goals": [{"position": [4.0, 0.0, 6.0], "radius": 3.0}],
 "instruction": {"instruction_text": "walk to the door", "instruction_tokens": [2, 3, 0]},
 "reference_path": [[1.0, 0.0, 2.0], [4.0, 0.0, 6.0]]}],
 "instruction_vocab": {"word_list": ["<pad>", "<unk>", "walk", "door"]}}"#;

const GT: &str = r#"{"1": {"locations": [[1.0, 0.0, 2.0], [1.0, 0.0, 1.75]], "forward_steps": 1, "actions": [1, 0]}}"#;

const PREDICTIONS: &str = r#"{"1": [{"position": [1.0, 0.0, 2.0], "heading": 0.0, "stop": false},
 {"position": [1.0, 0.0, 1.75], "heading": 0.0, "stop": true}]}"#;

#[test]
fn the_valid_fixtures_read() {
    let dir = tempfile::tempdir().unwrap();
    for (name, text) in [
        ("e.json", EPISODES),
        ("gt.json", GT),
        ("p.json", PREDICTIONS),
    ] {
        std::fs::write(dir.path().join(name), text).unwrap();
    }
    simcore::dataset::EpisodeDataset::read(dir.path().join("e.json")).unwrap();
    simcore::dataset::read_gt(dir.path().join("gt.json")).unwrap();
    simcore::dataset::read_predictions(dir.path().join("p.json")).unwrap();
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), ..ProptestConfig::default() })]

    #[test]
    fn corrupted_scene_files_never_panic((cut, flips) in edits()) {
        let scene = simcore::fixtures::two_rooms();
        let glb = simcore::scene_io::to_glb_bytes(&scene);
        survives("s.glb", &corrupt(&glb, cut, &flips), simcore::load_scene)?;
        let mut obj = String::new();
        for p in &scene.mesh.positions {
            obj += &format!("v {} {} {}\n", p.x, p.y, p.z);
        }
        for t in &scene.mesh.triangles {
            obj += &format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1);
        }
        survives("s.obj", &corrupt(obj.as_bytes(), cut, &flips), simcore::load_scene)?;
    }

    #[test]
    fn corrupted_gltf_json_never_panics((cut, flips) in edits()) {
        let gltf = simcore::scene_io::to_gltf_bytes(&simcore::fixtures::two_rooms());
        survives("s.gltf", &corrupt(&gltf, cut, &flips), simcore::load_scene)?;
    }

    #[test]
    fn corrupted_dataset_files_never_panic((cut, flips) in edits()) {
        let e = corrupt(EPISODES.as_bytes(), cut, &flips);
        survives("e.json", &e, |p: &Path| simcore::dataset::EpisodeDataset::read(p))?;
        survives("e.json", &e, |p: &Path| simcore::dataset::EpisodeDataset::read_rxr(p))?;
        survives("gt.json", &corrupt(GT.as_bytes(), cut, &flips), |p: &Path| simcore::dataset::read_gt(p))?;
        let p = corrupt(PREDICTIONS.as_bytes(), cut, &flips);
        survives("p.json", &p, |p: &Path| simcore::dataset::read_predictions(p))?;
        survives("p.jsonl", &p, |p: &Path| simcore::dataset::read_rxr_predictions(p))?;
        // Gzip framing too: a .gz name with plain or broken bytes.
        survives("e.json.gz", &e, |p: &Path| simcore::dataset::EpisodeDataset::read(p))?;
    }
}
