//! A researcher's own data: the CI dataset rewritten as a released `R2R_VLNCE_v1-3` directory
//! (no ground-truth files, no simcore marker) over Matterport3D-style Z-up `.glb` scenes at
//! `scenes/mp3d/<scan>/<scan>.glb`. `launch` runs imitation learning and its validation on it
//! through `[dataset] path` + `scenes_dir`; since habitat's frame rule brings the meshes back
//! exactly and simcore's expert stands in for the missing ground truth with the very
//! trajectories the generator wrote, the run must equal the same run on the generated dataset:
//! the same validation metrics and the same final weights. An evaluation never reads the
//! reference path: with val_unseen's gt actions cut short it takes the same trajectories.

use e2e_tests::{Sandbox, text};
use simcore::dataset::EpisodeDataset;
use simcore::source::SceneSource;

const BODY: &str = r#"
[run]
name = "released"
actors = 2

[il]
steps = 20
batch_episodes = 4
train_episodes = 40
warmup_steps = 5
val_every = 20
val_split = "val_unseen"
val_episodes = 6
random_baseline = false

[eval]
split = "val_unseen"
episodes = 12
"#;

/// Writes the generated dataset under `generated` as an `R2R_VLNCE_v1-3` copy under `out`, with
/// each procedural scene exported as a Z-up MP3D-style `.glb`. Returns the number of scenes.
fn write_released_copy(generated: &std::path::Path, out: &std::path::Path) -> usize {
    let mut scenes = std::collections::BTreeSet::new();
    for split in ["train", "val_unseen"] {
        let (ep, gt) = simcore::datagen::split_files(generated, split);
        assert!(gt.exists(), "the generator wrote ground truth");
        let mut ds = EpisodeDataset::read(&ep).unwrap();
        for e in &mut ds.episodes {
            let scan = e.scene_id.replace('/', "_");
            let file = out.join(format!("scenes/mp3d/{scan}/{scan}.glb"));
            if scenes.insert(e.scene_id.clone()) {
                let scene = SceneSource::default().load(&e.scene_id).unwrap();
                std::fs::create_dir_all(file.parent().unwrap()).unwrap();
                std::fs::write(&file, simcore::fixtures::habitat_style_glb(&scene)).unwrap();
            }
            e.scene_id = format!("mp3d/{scan}/{scan}.glb");
        }
        let dir = out.join(format!("R2R_VLNCE_v1-3/{split}"));
        std::fs::create_dir_all(&dir).unwrap();
        ds.write(dir.join(format!("{split}.json.gz"))).unwrap();
    }
    scenes.len()
}

/// Launches `body` on the sandbox's released copy (`[dataset] path` + `scenes_dir`).
fn launch_released(sb: &Sandbox, body: &str) -> std::process::Output {
    let config = sb.path("run.toml");
    std::fs::write(
        &config,
        format!(
            "{body}\n[dataset]\npath = {:?}\nscenes_dir = {:?}\n",
            sb.path("R2R_VLNCE_v1-3").display().to_string(),
            sb.path("scenes").display().to_string()
        ),
    )
    .unwrap();
    sb.launch(&config).output().unwrap()
}

/// The validation lines of a run's IL log.
fn val_lines(sb: &Sandbox) -> Vec<serde_json::Value> {
    e2e_tests::jsonl(&sb.path("run/il_log.jsonl"))
        .into_iter()
        .filter(|v| v["kind"] == "val")
        .collect()
}

#[test]
fn il_and_validation_on_a_released_format_dataset_over_z_up_meshes() {
    let gen_run = Sandbox::new("relgen");
    let body = format!("{BODY}\n{}", e2e_tests::TINY_POLICY);
    let out = gen_run.launch(&gen_run.run_config(&body)).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));

    let rel = Sandbox::new("released");
    let n = write_released_copy(&gen_run.path("data"), rel.dir.path());
    assert!(n >= 2);
    let out = launch_released(&rel, &body);
    let log = text(&out);
    assert!(out.status.success(), "{log}");
    assert!(log.contains("no gt: simcore's expert stands in"), "{log}");
    // The vocabulary is saved with the run.
    let vocab: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rel.path("run/vocab.json")).unwrap())
            .unwrap();
    assert!(
        vocab["word_list"].as_array().is_some_and(|w| w.len() > 10),
        "{vocab}"
    );
    // Nothing was written into the released directory.
    assert!(!rel.path("R2R_VLNCE_v1-3/.simcore-dataset").exists());

    let (a, b) = (val_lines(&gen_run), val_lines(&rel));
    assert!(!a.is_empty(), "validation ran");
    println!("validation, generated: {a:?}\nvalidation, released copy: {b:?}\n{log}");
    for (x, y) in a.iter().zip(&b) {
        for key in ["episodes", "errors", "sr", "spl", "ndtw", "ne", "osr"] {
            let (p, q) = (&x["summary"][key], &y["summary"][key]);
            assert!(!p.is_null(), "{key} in {x}");
            assert_eq!(p, q, "{key}: generated {x} vs released {y}");
        }
    }
    assert_eq!(a.len(), b.len());
    // The [eval] stage scores the same on both.
    let eval = |sb: &Sandbox| -> serde_json::Value {
        let v: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(sb.path("run/eval_metrics.json")).unwrap(),
        )
        .unwrap();
        v[0]["summary"].clone()
    };
    let (ea, eb) = (eval(&gen_run), eval(&rel));
    assert!(!ea.is_null(), "eval ran");
    for key in ["episodes", "sr", "spl", "ndtw", "ne"] {
        assert_eq!(ea[key], eb[key], "eval {key}: {ea} vs {eb}");
    }
    e2e_tests::assert_same_weights(
        &gen_run.path("run/checkpoints/step_000020"),
        &rel.path("run/checkpoints/step_000020"),
    );
    assert!(rel.stale_shm().is_empty(), "{:?}", rel.stale_shm());
    the_reference_path_never_reaches_an_evaluation(&gen_run, &rel, &eval(&rel));

    // One validation goal moved 20 m out of the building: the run still finishes, and the
    // episode is named and counted, never averaged in silently.
    let bad = Sandbox::new("relbad");
    write_released_copy(&gen_run.path("data"), bad.dir.path());
    let val = bad.path("R2R_VLNCE_v1-3/val_unseen/val_unseen.json.gz");
    let mut ds = EpisodeDataset::read(&val).unwrap();
    ds.episodes[0].goals[0].position.x += 20.0;
    let bad_id = ds.episodes[0].episode_id.clone();
    ds.write(&val).unwrap();
    let out = launch_released(&bad, &body);
    let log = text(&out);
    assert!(out.status.success(), "{log}");
    assert!(log.contains("1 off the navmesh or unreachable"), "{log}");
    let learner_log = std::fs::read_to_string(bad.path("run/logs/learner.log")).unwrap();
    assert!(
        learner_log.contains(&format!("episode {bad_id:?}: goal off the navmesh")),
        "{learner_log}"
    );
}

/// VLN-CE's protocol: an evaluated episode runs to STOP or the step limit and never reads the
/// reference path. `rel`'s IL policy evaluated again on a copy whose val_unseen ground truth has
/// its actions cut to 2 per episode (the locations nDTW compares against kept) takes the very
/// same trajectories and scores the same, to the digit.
fn the_reference_path_never_reaches_an_evaluation(
    gen_run: &Sandbox,
    rel: &Sandbox,
    scored: &serde_json::Value,
) {
    let cut = Sandbox::new("relcutgt");
    write_released_copy(&gen_run.path("data"), cut.dir.path());
    let (_, gt_file) = simcore::datagen::split_files(&gen_run.path("data"), "val_unseen");
    let mut gt = simcore::dataset::read_gt(&gt_file).unwrap();
    for g in gt.values_mut() {
        assert!(g.actions.len() > 4, "a reference path longer than the cut");
        g.actions.truncate(2);
        g.forward_steps = g.actions.iter().filter(|&&a| a == 1).count() as u32;
    }
    let cut_gt = cut.path("R2R_VLNCE_v1-3/val_unseen/val_unseen_gt.json.gz");
    simcore::dataset::write_gt(&cut_gt, &gt).unwrap();
    let body = format!(
        "[run]\nname = \"relcutgt\"\nactors = 2\n\n{}\n[eval]\nsplit = \"val_unseen\"\nepisodes = 12\ncheckpoints = [{:?}]\n",
        e2e_tests::TINY_POLICY,
        rel.path("run/checkpoints/step_000020"),
    );
    let out = launch_released(&cut, &body);
    assert!(out.status.success(), "{}", text(&out));
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(cut.path("run/eval_metrics.json")).unwrap())
            .unwrap();
    let again = &rows[0]["summary"];
    for key in [
        "episodes",
        "errors",
        "sr",
        "osr",
        "spl",
        "ndtw",
        "ne",
        "env_steps",
    ] {
        assert!(!scored[key].is_null(), "{key} in {scored}");
        assert_eq!(scored[key], again[key], "{key}: {scored} vs cut gt {again}");
    }
    // Every position of every trajectory, from the submission files of both evaluations.
    let predictions = |sb: &Sandbox, summary: &serde_json::Value| -> serde_json::Value {
        let log = summary["log"]
            .as_str()
            .expect("the summary names its records");
        let file = sb.path(&format!(
            "run/{}_predictions.json",
            log.trim_end_matches(".jsonl")
        ));
        serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap()
    };
    let (a, b) = (predictions(rel, scored), predictions(&cut, again));
    assert_eq!(a.as_object().map(|m| m.len()), Some(12), "{a}");
    assert_eq!(
        a, b,
        "trajectories changed with the reference path's length"
    );
}
