//! Tests of the VLN-CE dataset readers and writers.

use super::*;
use serde_json::json;

fn episode(i: usize) -> Episode {
    let f = i as f32;
    Episode {
        episode_id: (i + 1).to_string(),
        trajectory_id: if i.is_multiple_of(2) {
            format!("{}", 4 + i)
        } else {
            format!("traj-{i}")
        },
        scene_id: "mp3d/7y3sRwLe3Va/7y3sRwLe3Va.glb".into(),
        start_position: Vec3::new(-16.267 + f, 0.152, 0.721),
        start_rotation: [-0.0, 0.707, -0.0, -0.707],
        info: EpisodeInfo {
            geodesic_distance: 6.43 + i as f64,
        },
        goals: vec![Goal {
            position: Vec3::new(-12.337, 0.152, 4.214 + f),
            radius: Some(3.0),
        }],
        instruction: Instruction {
            instruction_text: format!("Walk past the table number {i} and stop."),
            instruction_tokens: pad_tokens(vec![5, 6, 7 + i as u32], 12),
            instruction_id: None,
            language: None,
        },
        reference_path: vec![
            Vec3::new(-16.267, 0.152, 0.721),
            Vec3::new(-12.337, 0.152, 4.214),
        ],
    }
}

fn dataset(n: usize) -> EpisodeDataset {
    EpisodeDataset {
        episodes: (0..n).map(episode).collect(),
        instruction_vocab: Vocab::new(vec!["<pad>".into(), "<unk>".into(), "walk".into()]),
    }
}

#[test]
fn episodes_round_trip_gz_and_plain() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(5);
    for name in ["val_unseen.json.gz", "val_unseen.json"] {
        let path = dir.path().join(name);
        ds.write(&path).unwrap();
        let back = EpisodeDataset::read(&path).unwrap();
        assert_eq!(back, ds, "{name}");
    }
    // The .gz really is gzip, the plain one really is JSON with integer ids.
    let raw = std::fs::read(dir.path().join("val_unseen.json.gz")).unwrap();
    assert_eq!(&raw[..2], &[0x1f, 0x8b]);
    let plain: Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("val_unseen.json")).unwrap())
            .unwrap();
    assert_eq!(plain["episodes"][0]["episode_id"], json!(1));
    assert_eq!(plain["episodes"][0]["trajectory_id"], json!(4));
    assert_eq!(plain["episodes"][1]["trajectory_id"], json!("traj-1"));
    assert_eq!(
        plain["instruction_vocab"],
        json!({"word_list": ["<pad>", "<unk>", "walk"]})
    );
}

#[test]
fn gt_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("val_unseen_gt.json.gz");
    let mut gt = BTreeMap::new();
    for i in 0..4u32 {
        gt.insert(
            (i + 1).to_string(),
            GtEpisode {
                locations: (0..=i)
                    .map(|k| Vec3::new(k as f32 * 0.25, 0.152, -1.5))
                    .collect(),
                actions: vec![1; i as usize].into_iter().chain([0]).collect(),
                forward_steps: i,
            },
        );
    }
    write_gt(&path, &gt).unwrap();
    assert_eq!(read_gt(&path).unwrap(), gt);
    // actions / forward_steps may be absent; locations may not.
    let p2 = dir.path().join("gt.json");
    std::fs::write(&p2, r#"{"7": {"locations": [[0, 0, 0]]}}"#).unwrap();
    let g = read_gt(&p2).unwrap();
    assert_eq!(g["7"].locations, vec![Vec3::ZERO]);
    assert!(g["7"].actions.is_empty());
    std::fs::write(&p2, r#"{"7": {"actions": [0]}}"#).unwrap();
    let msg = read_gt(&p2).unwrap_err().to_string();
    assert!(
        msg.contains("\"7\"") && msg.contains("`locations`") && msg.contains("gt.json"),
        "{msg}"
    );
}

#[test]
fn missing_goals_names_field_episode_and_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken.json.gz");
    let mut v = dataset(5).to_json_value();
    v["episodes"][3].as_object_mut().unwrap().remove("goals");
    write_json(&path, &v).unwrap();
    let err = EpisodeDataset::read(&path).unwrap_err();
    assert!(matches!(err, Error::BadDataset { .. }));
    let msg = err.to_string();
    assert!(msg.contains("goals"), "{msg}");
    assert!(msg.contains("episode #3") && msg.contains("\"4\""), "{msg}");
    assert!(msg.contains("broken.json.gz"), "{msg}");

    // An empty goal list is refused at load, never indexed later.
    let mut v = dataset(3).to_json_value();
    v["episodes"][2]["goals"] = json!([]);
    write_json(&path, &v).unwrap();
    let msg = EpisodeDataset::read(&path).unwrap_err().to_string();
    assert!(
        msg.contains("episode #2") && msg.contains("`goals`: empty"),
        "{msg}"
    );

    // Nested and type errors are named too.
    let mut v = dataset(2).to_json_value();
    v["episodes"][1]["goals"][0]["position"] = json!([1.0, "x", 2.0]);
    write_json(&path, &v).unwrap();
    let msg = EpisodeDataset::read(&path).unwrap_err().to_string();
    assert!(
        msg.contains("goals[0].position") && msg.contains("episode #1"),
        "{msg}"
    );
    let mut v = dataset(2).to_json_value();
    v["episodes"][0]["instruction"]
        .as_object_mut()
        .unwrap()
        .remove("instruction_text");
    write_json(&path, &v).unwrap();
    let msg = EpisodeDataset::read(&path).unwrap_err().to_string();
    assert!(msg.contains("instruction.instruction_text"), "{msg}");
    let mut v = dataset(2).to_json_value();
    v["episodes"][0]
        .as_object_mut()
        .unwrap()
        .remove("episode_id");
    write_json(&path, &v).unwrap();
    let msg = EpisodeDataset::read(&path).unwrap_err().to_string();
    assert!(
        msg.contains("episode #0") && msg.contains("episode_id"),
        "{msg}"
    );
    // instruction_vocab is required.
    let mut v = dataset(1).to_json_value();
    v.as_object_mut().unwrap().remove("instruction_vocab");
    write_json(&path, &v).unwrap();
    let msg = EpisodeDataset::read(&path).unwrap_err().to_string();
    assert!(msg.contains("instruction_vocab"), "{msg}");
    // Bad JSON and missing files.
    std::fs::write(dir.path().join("bad.json"), "{\"episodes\": [").unwrap();
    let err = EpisodeDataset::read(dir.path().join("bad.json")).unwrap_err();
    assert!(
        matches!(err, Error::BadDataset { .. }) && err.to_string().contains("bad.json"),
        "{err}"
    );
    let err = EpisodeDataset::read(dir.path().join("absent.json.gz")).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err}");
    // Not gzip although named .gz.
    std::fs::write(dir.path().join("fake.json.gz"), "{}").unwrap();
    let err = EpisodeDataset::read(dir.path().join("fake.json.gz")).unwrap_err();
    assert!(err.to_string().contains("fake.json.gz"), "{err}");
}

#[test]
fn integer_and_string_ids_both_load() {
    let v = json!({
        "episodes": [
            {"episode_id": 12, "trajectory_id": "t-3", "scene_id": "s", "start_position": [0, 0, 0],
             "start_rotation": [0, 0, 0, 1], "info": {"geodesic_distance": 1.0},
             "goals": [{"position": [1, 0, 0], "radius": 3.0}],
             "instruction": {"instruction_text": "go", "instruction_tokens": [2]},
             "reference_path": [[0, 0, 0], [1, 0, 0]]},
            {"episode_id": "abc", "trajectory_id": 7, "scene_id": "s", "start_position": [0, 0, 0],
             "start_rotation": [0, 0, 0, 1], "info": {"geodesic_distance": 1.0},
             "goals": [{"position": [1, 0, 0], "radius": null}],
             "instruction": {"instruction_text": "go", "instruction_tokens": []},
             "reference_path": []},
            {"episode_id": "0012", "trajectory_id": -3, "scene_id": "s", "start_position": [0, 0, 0],
             "start_rotation": [0, 0, 0, 1], "info": {"geodesic_distance": 1.0},
             "goals": [{"position": [1, 0, 0]}],
             "instruction": {"instruction_text": "go", "instruction_tokens": []},
             "reference_path": []}
        ],
        "instruction_vocab": {"word_list": []}
    });
    let ds = EpisodeDataset::from_json_value(&v).unwrap();
    let ids: Vec<(&str, &str)> = ds
        .episodes
        .iter()
        .map(|e| (e.episode_id.as_str(), e.trajectory_id.as_str()))
        .collect();
    assert_eq!(ids, [("12", "t-3"), ("abc", "7"), ("0012", "-3")]);
    assert_eq!(ds.episodes[1].goals[0].radius, None);
    // `<unk>` prepended to the empty word list.
    assert_eq!(ds.instruction_vocab.word_list(), ["<unk>"]);
    // Write keeps the form: integers stay integers, "0012" stays a string.
    let w = ds.to_json_value();
    assert_eq!(w["episodes"][0]["episode_id"], json!(12));
    assert_eq!(w["episodes"][2]["episode_id"], json!("0012"));
    assert_eq!(w["episodes"][2]["trajectory_id"], json!(-3));
    assert_eq!(EpisodeDataset::from_json_value(&w).unwrap(), ds);
    // A bool id is refused.
    let mut bad = v.clone();
    bad["episodes"][0]["episode_id"] = json!(true);
    let msg = EpisodeDataset::from_json_value(&bad).unwrap_err();
    assert!(
        msg.contains("episode_id") && msg.contains("episode #0"),
        "{msg}"
    );
}

/// A record shaped like the real R2R_VLNCE_v1-3 val_unseen episode 1 (trajectory 4), with
/// fields real files carry that this reader does not model.
#[test]
fn real_r2r_vlnce_record_loads() {
    let text = r#"{
      "episodes": [{
        "episode_id": 1,
        "trajectory_id": 4,
        "scene_id": "mp3d/7y3sRwLe3Va/7y3sRwLe3Va.glb",
        "start_position": [-16.267000198364258, 0.15200000256299973, 0.7210000157356262],
        "start_rotation": [-0.0, 0.7071067811865476, -0.0, -0.7071067811865476],
        "info": {"geodesic_distance": 6.4300000000000002},
        "goals": [{"position": [-12.337000370025635, 0.15200000256299973, 4.214000225067139],
                   "radius": 3.0}],
        "instruction": {
          "instruction_text": "Walk out of the bedroom and turn left. Stop at the stairs.",
          "instruction_tokens": [2384, 1576, 1543, 2175, 277, 96, 2306, 1221, 2133, 195, 2175,
                                 2063, 0, 0, 0]
        },
        "reference_path": [[-16.267000198364258, 0.15200000256299973, 0.7210000157356262],
                           [-13.918000221252441, 0.15200000256299973, 2.1210000514984131],
                           [-12.337000370025635, 0.15200000256299973, 4.214000225067139]],
        "shortest_paths": null,
        "start_room": null
      }],
      "instruction_vocab": {
        "word_list": ["<pad>", "<s>", "</s>", "<unk>", "exit"],
        "word2idx_dict": {"<pad>": 0, "<s>": 1, "</s>": 2, "<unk>": 3, "exit": 4},
        "itos": ["<pad>", "<s>", "</s>", "<unk>", "exit"],
        "stoi": {"<pad>": 0}, "num_vocab": 5, "UNK_INDEX": 3, "PAD_INDEX": 0
      }
    }"#;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("val_unseen.json");
    std::fs::write(&path, text).unwrap();
    let ds = EpisodeDataset::read(&path).unwrap();
    let e = &ds.episodes[0];
    assert_eq!(
        (e.episode_id.as_str(), e.trajectory_id.as_str()),
        ("1", "4")
    );
    assert_eq!(e.scene_id, "mp3d/7y3sRwLe3Va/7y3sRwLe3Va.glb");
    assert!((e.start_position - Vec3::new(-16.267, 0.152, 0.721)).length() < 1e-5);
    assert!((e.goals[0].position - Vec3::new(-12.337, 0.152, 4.214)).length() < 1e-5);
    assert_eq!(e.goals[0].radius, Some(3.0));
    assert!((e.info.geodesic_distance - 6.43).abs() < 1e-12);
    assert_eq!(e.reference_path.len(), 3);
    assert_eq!(e.instruction.instruction_tokens.len(), 15);
    // Rotation [-0, 0.707, -0, -0.707] is a yaw of ±90°.
    let yaw = e.start_pose().yaw;
    assert!(
        (yaw.abs() - std::f32::consts::FRAC_PI_2).abs() < 1e-4,
        "{yaw}"
    );
    // The dumped vocab has <unk> at 3, so nothing is prepended.
    assert_eq!(ds.instruction_vocab.len(), 5);
    assert_eq!(ds.instruction_vocab.unk_index(), 3);
    assert_eq!(
        resolve_scene_path("data/scene_datasets", &e.scene_id),
        PathBuf::from("data/scene_datasets/mp3d/7y3sRwLe3Va/7y3sRwLe3Va.glb")
    );
}

#[test]
fn predictions_round_trip_and_errors_name_episode_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("preds.json");
    let mut preds = BTreeMap::new();
    preds.insert(
        "1".to_string(),
        vec![
            PredictionStep {
                position: Vec3::new(-16.267, 0.152, 0.721),
                heading: 1.25,
                stop: false,
            },
            PredictionStep {
                position: Vec3::new(-16.017, 0.152, 0.721),
                heading: 1.25,
                stop: true,
            },
        ],
    );
    preds.insert("22".to_string(), vec![]);
    write_predictions(&path, &preds).unwrap();
    assert_eq!(read_predictions(&path).unwrap(), preds);
    let gz = dir.path().join("preds.json.gz");
    write_predictions(&gz, &preds).unwrap();
    assert_eq!(read_predictions(&gz).unwrap(), preds);

    std::fs::write(
        &path,
        r#"{"1": [{"position": [0, 0, 0], "heading": 0.0, "stop": false}],
            "57": [{"position": [0, 0, 0], "heading": 0.0, "stop": false},
                   {"position": [0, 0, 0], "heading": 0.0, "stop": "yes"}]}"#,
    )
    .unwrap();
    let err = read_predictions(&path).unwrap_err();
    assert!(matches!(err, Error::BadDataset { .. }));
    let msg = err.to_string();
    assert!(
        msg.contains("\"57\"") && msg.contains("`stop`") && msg.contains("step 1"),
        "{msg}"
    );
    assert!(msg.contains("preds.json"), "{msg}");

    std::fs::write(&path, r#"{"3": [{"position": [0, 0, 0], "stop": true}]}"#).unwrap();
    let msg = read_predictions(&path).unwrap_err().to_string();
    assert!(msg.contains("\"3\"") && msg.contains("`heading`"), "{msg}");
    std::fs::write(&path, r#"{"3": {"position": [0, 0, 0]}}"#).unwrap();
    let msg = read_predictions(&path).unwrap_err().to_string();
    assert!(msg.contains("\"3\"") && msg.contains("array"), "{msg}");
    std::fs::write(
        &path,
        r#"{"3": [{"position": [0, 0], "heading": 0, "stop": true}]}"#,
    )
    .unwrap();
    let msg = read_predictions(&path).unwrap_err().to_string();
    assert!(msg.contains("\"3\"") && msg.contains("`position`"), "{msg}");
    std::fs::write(&path, r#"{"3": [ "#).unwrap();
    let msg = read_predictions(&path).unwrap_err().to_string();
    assert!(
        msg.contains("invalid JSON") && msg.contains("preds.json"),
        "{msg}"
    );
}

#[test]
fn vocab_tokenize_and_pad() {
    let vocab = Vocab::from_corpus(
        [
            "Walk to the door.",
            "Walk past THE table, then stop!",
            "the end",
        ],
        1,
    );
    // Specials first, then by frequency (the: 3, walk: 2), then alphabetically.
    assert_eq!(
        &vocab.word_list()[..8],
        [
            "<pad>", "<unk>", "<s>", "</s>", "the", "walk", "door", "end"
        ]
    );
    assert_eq!(vocab.unk_index(), 1);
    assert_eq!(vocab.len(), 4 + 9);
    let walk = vocab.index_of("walk").unwrap();
    let the = vocab.index_of("the").unwrap();
    assert_eq!(
        vocab.tokenize("WALK to the  kitchen"),
        [walk, vocab.index_of("to").unwrap(), the, 1]
    );
    let enc = vocab.encode("walk the", 6);
    assert_eq!(enc, [walk, the, 0, 0, 0, 0]);
    assert_eq!(vocab.encode("walk the walk", 2), [walk, the]);
    assert_eq!(
        vocab.encode("", VLNCE_PAD_LEN),
        vec![Vocab::PAD; VLNCE_PAD_LEN]
    );
    // min_count drops rare words; the result is deterministic.
    let frequent = Vocab::from_corpus(["a b b c c c", "c b"], 3);
    assert_eq!(
        frequent.word_list(),
        ["<pad>", "<unk>", "<s>", "</s>", "c", "b"]
    );
    assert_eq!(
        frequent,
        Vocab::from_corpus(vec!["a b b c c c".to_string(), "c b".into()], 3)
    );
    assert_eq!(
        split_words("Turn left, then go up-stairs; it's 2nd."),
        [
            "turn", "left", "then", "go", "up", "stairs", "it", "s", "2nd"
        ]
    );
    // habitat prepends <unk> when missing.
    let v = Vocab::new(vec!["<pad>".into(), "go".into()]);
    assert_eq!(v.word_list(), ["<unk>", "<pad>", "go"]);
    assert_eq!(v.tokenize("go away"), [2, 0]);
    // Serde form.
    let back: Vocab = serde_json::from_value(serde_json::to_value(&vocab).unwrap()).unwrap();
    assert_eq!(back, vocab);
}

#[test]
fn scene_paths_join_like_habitat() {
    assert_eq!(
        resolve_scene_path("/data/scenes", "mp3d/7y3sRwLe3Va/7y3sRwLe3Va.glb"),
        PathBuf::from("/data/scenes/mp3d/7y3sRwLe3Va/7y3sRwLe3Va.glb")
    );
    assert_eq!(
        resolve_scene_path("/data/scenes", "data/scene_datasets/mp3d/x/x.glb"),
        PathBuf::from("/data/scenes/mp3d/x/x.glb")
    );
    assert_eq!(
        resolve_scene_path("/data/scenes", "/abs/x.glb"),
        PathBuf::from("/abs/x.glb")
    );
}
