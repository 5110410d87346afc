//! Released layouts written in their exact shapes (field names and nesting of R2R_VLNCE_v1-3,
//! its `_preprocessed` variant and RxR_VLNCE_v0), then read through [`Benchmark`].

use super::*;
use crate::dataset::write_json;
use serde_json::{Value, json};

fn r2r_episode(id: u64, tokens: bool) -> Value {
    let mut instruction = json!({ "instruction_text": "Walk past the table, then stop." });
    if tokens {
        let mut t = vec![5u32, 6, 7];
        t.resize(200, 0);
        instruction["instruction_tokens"] = json!(t);
    }
    json!({
        "episode_id": id,
        "trajectory_id": 4,
        "scene_id": "mp3d/7y3sRwLe3Va/7y3sRwLe3Va.glb",
        "start_position": [-16.267, 0.152, 0.721],
        "start_rotation": [-0.0, 0.707, -0.0, -0.707],
        "info": { "geodesic_distance": 6.43 },
        "goals": [{ "position": [-12.337, 0.152, 4.214], "radius": 3.0 }],
        "instruction": instruction,
        "reference_path": [[-16.267, 0.152, 0.721], [-12.337, 0.152, 4.214]]
    })
}

fn vocab() -> Value {
    let words = [
        "<pad>", "<s>", "</s>", "<unk>", "walk", "past", "the", "table",
    ];
    json!({
        "word_list": words,
        "word2idx_dict": {}, "itos": words, "stoi": {},
        "num_vocab": words.len(), "UNK_INDEX": 3, "PAD_INDEX": 0
    })
}

fn write_split(dir: &Path, rel: &str, value: &Value) {
    let p = dir.join(rel);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    write_json(&p, value).unwrap();
}

fn gt(ids: &[u64]) -> Value {
    let mut m = serde_json::Map::new();
    for id in ids {
        m.insert(
            id.to_string(),
            json!({ "locations": [[-16.267, 0.152, 0.721]], "actions": [1, 0], "forward_steps": 1 }),
        );
    }
    Value::Object(m)
}

#[test]
fn r2r_v1_3_without_gt_and_preprocessed_without_test_gt_load() {
    let dir = tempfile::tempdir().unwrap();
    // R2R_VLNCE_v1-3: no gt files at all.
    let v13 = dir.path().join("R2R_VLNCE_v1-3");
    for split in ["train", "val_unseen"] {
        let eps = json!({ "episodes": [r2r_episode(1, true), r2r_episode(2, true)], "instruction_vocab": vocab() });
        write_split(&v13, &format!("{split}/{split}.json.gz"), &eps);
    }
    let b = Benchmark::open(&v13, None, UpAxisChoice::Auto).unwrap();
    assert_eq!(b.layout, Layout::R2r);
    assert_eq!(b.present_splits(), ["train", "val_unseen"]);
    let s = b.split("val_unseen").unwrap();
    assert_eq!(s.gt_source, GtSource::Expert);
    assert_eq!(s.dataset.episodes.len(), 2);
    assert_eq!(
        s.dataset.episodes[0].instruction.unpadded_tokens(),
        [5, 6, 7]
    );
    assert_eq!(b.vocab().unwrap().len(), 8);
    let e = b.split("test").unwrap_err().to_string();
    assert!(
        e.contains("test.json.gz") && e.contains("train, val_unseen"),
        "{e}"
    );

    // _preprocessed: gt beside every split but test.
    let pre = dir.path().join("R2R_VLNCE_v1-3_preprocessed");
    for split in ["train", "val_seen", "test"] {
        let eps = json!({ "episodes": [r2r_episode(1, true), r2r_episode(9, true)], "instruction_vocab": vocab() });
        write_split(&pre, &format!("{split}/{split}.json.gz"), &eps);
        if split != "test" {
            write_split(&pre, &format!("{split}/{split}_gt.json.gz"), &gt(&[1, 9]));
        }
    }
    let b = Benchmark::open(&pre, None, UpAxisChoice::Auto).unwrap();
    assert_eq!(b.split("val_seen").unwrap().gt_source, GtSource::Dataset);
    assert_eq!(b.split("val_seen").unwrap().gt["9"].actions, [1, 0]);
    assert_eq!(b.split("test").unwrap().gt_source, GtSource::Expert);
}

fn rxr_episode(id: u64, instruction_id: u64, language: &str, text: &str) -> Value {
    json!({
        "episode_id": id,
        "trajectory_id": 100 + id,
        "scene_id": "mp3d/7y3sRwLe3Va/7y3sRwLe3Va.glb",
        "start_position": [-16.267, 0.152, 0.721],
        "start_rotation": [0.0, 0.0, 0.0, 1.0],
        "info": { "geodesic_distance": 7.1, "role": "guide" },
        "goals": [{ "position": [-12.337, 0.152, 4.214], "radius": 3.0 }],
        "instruction": {
            "instruction_id": instruction_id,
            "instruction_text": text,
            "language": language,
            "annotator_id": 12,
            "edit_distance": 0.07,
            "timed_instruction": [{ "word": "walk", "start_time": 1.0, "end_time": 1.4 }]
        },
        "reference_path": [[-16.267, 0.152, 0.721], [-12.337, 0.152, 4.214]]
    })
}

#[test]
fn rxr_role_files_load_tokenised_by_a_vocabulary_built_from_train() {
    let dir = tempfile::tempdir().unwrap();
    let rxr = dir.path().join("RxR_VLNCE_v0");
    let train = json!({ "episodes": [
        rxr_episode(1, 11, "en-US", "Walk to the red sofa."),
        rxr_episode(2, 12, "hi-IN", "लाल सोफे तक चलो"),
        rxr_episode(3, 13, "en-IN", "Turn left at the sofa."),
    ]});
    write_split(&rxr, "train/train_guide.json.gz", &train);
    let val = json!({ "episodes": [rxr_episode(7, 71, "en-US", "Walk to the zebra sofa.")] });
    write_split(&rxr, "val_unseen/val_unseen_guide.json.gz", &val);
    write_split(&rxr, "val_unseen/val_unseen_guide_gt.json.gz", &gt(&[7]));
    write_split(&rxr, "test_challenge/test_challenge_guide.json.gz", &val);

    let spec = ReleasedDataset {
        path: rxr.clone(),
        scenes_dir: dir.path().join("scenes"),
        languages: vec!["en-US".into(), "en-IN".into()],
        ..Default::default()
    };
    let b = Benchmark::released(&spec).unwrap();
    assert_eq!(
        b.layout,
        Layout::Rxr {
            role: "guide".into()
        }
    );
    assert_eq!(b.present_splits(), ["train", "val_unseen", "test"]);
    let t = b.split("train").unwrap();
    assert_eq!(t.dataset.episodes.len(), 2, "hi-IN filtered out");
    assert_eq!(
        t.dataset.episodes[0].instruction.instruction_id.as_deref(),
        Some("11")
    );
    let vocab = b.vocab().unwrap();
    assert!(vocab.index_of("sofa").is_some() && vocab.index_of("zebra").is_none());
    let v = b.split("val_unseen").unwrap();
    let tokens = v.dataset.episodes[0].instruction.unpadded_tokens();
    assert_eq!(tokens.len(), 5);
    assert!(tokens.contains(&vocab.unk_index()), "zebra is unknown");
    assert_eq!(
        v.dataset.episodes[0].instruction.instruction_tokens.len(),
        200
    );
    assert_eq!(v.gt_source, GtSource::Dataset);

    // A submission in RxR's format: JSON lines keyed by instruction id.
    assert_eq!(b.submission_name("val_0003"), "val_0003_predictions.jsonl");
    let step = |z: f32, stop: bool| crate::dataset::PredictionStep {
        position: glam::Vec3::new(1.0, 0.0, z),
        heading: 0.0,
        stop,
    };
    let id = v.dataset.episodes[0].episode_id.clone();
    let trajectories = BTreeMap::from([(id, vec![step(2.0, false), step(1.75, true)])]);
    let out = dir.path().join("preds.jsonl");
    b.write_submission("val_unseen", &out, &trajectories)
        .unwrap();
    let back = crate::dataset::read_rxr_predictions(&out).unwrap();
    assert_eq!(back.keys().collect::<Vec<_>>(), ["71"]);
    assert_eq!(back["71"].len(), 2);

    // The same directory read as R2R is refused, naming what was looked for.
    let e = Benchmark::released(&ReleasedDataset {
        format: DatasetFormat::R2r,
        ..spec.clone()
    })
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("RxR_VLNCE_v0") && e.contains("{split}.json.gz"),
        "{e}"
    );
    // A follower role that is not there is named too.
    let e = Benchmark::released(&ReleasedDataset {
        role: "follower".into(),
        ..spec
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("follower"), "{e}");
}

#[test]
fn rxr_predictions_round_trip_as_json_lines() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("preds.jsonl");
    let mut p = BTreeMap::new();
    let a = glam::Vec3::new(1.0, 0.1, 2.0);
    let b2 = glam::Vec3::new(1.5, 0.1, 2.0);
    p.insert("11".to_string(), vec![a, a, b2, b2]);
    p.insert("12".to_string(), vec![b2]);
    crate::dataset::write_rxr_predictions(&path, &p).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(text.lines().count(), 2);
    assert!(text.starts_with("{\"instruction_id\":11,"), "{text}");
    let back = crate::dataset::read_rxr_predictions(&path).unwrap();
    assert_eq!(back["11"], vec![a, b2], "consecutive repeats removed");
    assert_eq!(back["12"], vec![b2]);
    std::fs::write(
        &path,
        "{\"instruction_id\": 3, \"path\": [[0,0,0]]}\n{\"path\": []}\n",
    )
    .unwrap();
    let e = crate::dataset::read_rxr_predictions(&path)
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 2") && e.contains("instruction_id"), "{e}");
}

#[test]
fn nothing_is_written_into_a_directory_simcore_did_not_create() {
    let dir = tempfile::tempdir().unwrap();
    let released = dir.path().join("R2R_VLNCE_v1-3");
    write_split(
        &released,
        "val_unseen/val_unseen.json.gz",
        &json!({ "episodes": [r2r_episode(1, true)], "instruction_vocab": vocab() }),
    );
    let before = std::fs::read(released.join("val_unseen/val_unseen.json.gz")).unwrap();
    let cfg = DatasetConfig {
        out_dir: released.clone(),
        splits: vec![crate::datagen::SplitSpec {
            split: "val_unseen".into(),
            scenes: 1,
            paths_per_scene: 1,
        }],
        ..Default::default()
    };
    let e = crate::datagen::generate(&cfg, true, &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("R2R_VLNCE_v1-3") && e.contains(MARKER_FILE),
        "{e}"
    );
    assert_eq!(
        std::fs::read(released.join("val_unseen/val_unseen.json.gz")).unwrap(),
        before,
        "the released file is untouched"
    );
    // A fresh directory is fine, and marked.
    let fresh = dir.path().join("mine");
    crate::datagen::generate(
        &DatasetConfig {
            out_dir: fresh.clone(),
            ..cfg
        },
        false,
        &|_, _| {},
    )
    .unwrap();
    assert!(fresh.join(MARKER_FILE).exists());
    assert!(check_writable(&fresh).is_ok());
}
