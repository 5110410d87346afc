//! End-to-end imitation learning on the CI dataset: 2 actors stream the expert's turns, the
//! learner trains, publishes a snapshot, and the actors run it greedily on val_unseen. The
//! trained policy must clearly beat the uniform-random policy on the same episodes, and its
//! checkpoint must verify.

use e2e_tests::{Sandbox, bin_dir, text};

#[test]
fn ci_sized_imitation_learning_beats_the_random_policy() {
    let sb = Sandbox::new("il");
    let body = e2e_tests::ci_config("ci_il.toml");
    let out = sb.launch(&sb.run_config(&body)).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sb.path("run/il_summary.json")).unwrap())
            .unwrap();
    let (il, random) = (
        summary["il"]["sr"].as_f64().unwrap(),
        summary["random"]["sr"].as_f64().unwrap(),
    );
    println!("val_unseen SR: IL {il:.3}, random {random:.3}");
    assert!(
        il >= random + 0.05,
        "IL SR {il} is not clearly above random {random}\n{}",
        text(&out)
    );
    let losses = e2e_tests::il_losses(&sb);
    assert!(
        losses.len() >= 10 && losses.last().unwrap() < &(losses[0] * 0.7),
        "the loss falls: {losses:?}"
    );
    // Every validation episode is scored: a policy out of context ends early, never in an
    // error that would drop it from the means.
    assert_eq!(summary["il"]["errors"], 0, "{}", summary["il"]);
    assert_eq!(summary["il"]["episodes"], 54);
    submission_scores_as_the_run(&sb, &summary["il"]);
    submission_scores_as_the_run(&sb, &summary["random"]);
    let ckpt = std::fs::read_to_string(sb.path("run/checkpoints/latest")).unwrap();
    let verify = std::process::Command::new(bin_dir().join("learner"))
        .args(["checkpoint", "verify"])
        .arg(sb.path(&format!("run/checkpoints/{}", ckpt.trim())))
        .output()
        .unwrap();
    assert!(verify.status.success(), "{}", text(&verify));
    // TensorBoard event files beside the logs, holding the IL curves and validations.
    let events: Vec<u8> = std::fs::read_dir(sb.path("run/tensorboard"))
        .unwrap()
        .flat_map(|e| std::fs::read(e.unwrap().path()).unwrap())
        .collect();
    for tag in [
        "il/loss",
        "il/accuracy",
        "il_val/sr",
        "il_val/spl",
        "random/sr",
    ] {
        assert!(
            events.windows(tag.len()).any(|w| w == tag.as_bytes()),
            "{tag} is not in run/tensorboard"
        );
    }
    let curves = image::open(sb.path("run/il_curves.png")).expect("il_curves.png drawn");
    assert!(curves.width() > 500, "a figure, not an empty file");
    // Videos of the first two episodes of each evaluation: one frame per step.
    let videos: Vec<_> = std::fs::read_dir(sb.path("run/videos"))
        .expect("run/videos")
        .map(|e| e.unwrap().path())
        .collect();
    let val = summary["il"]["log"]
        .as_str()
        .unwrap()
        .trim_end_matches(".jsonl");
    let of_val: Vec<_> = (videos.iter())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with(&format!("{val}_"))
        })
        .collect();
    assert_eq!(of_val.len(), 2, "{videos:?}");
    let gif = std::io::BufReader::new(std::fs::File::open(of_val[0]).unwrap());
    let frames = image::AnimationDecoder::into_frames(
        image::codecs::gif::GifDecoder::new(gif).expect("a GIF"),
    )
    .collect_frames()
    .unwrap();
    assert!(frames.len() > 3, "{} frames", frames.len());
}

/// The evaluation's submission file, scored by `simcore eval-predictions`, gives the
/// run's own metrics.
fn submission_scores_as_the_run(sb: &Sandbox, summary: &serde_json::Value) {
    let log = summary["log"].as_str().unwrap();
    let preds = sb.path(&format!(
        "run/{}_predictions.json",
        log.trim_end_matches(".jsonl")
    ));
    let out = std::process::Command::new(bin_dir().join("simcore"))
        .current_dir(sb.dir.path())
        .arg("eval-predictions")
        .arg("--dataset")
        .arg(sb.path("data"))
        .args(["--split", "val_unseen", "--predictions"])
        .arg(&preds)
        .arg("--out")
        .arg(sb.path("scored.json"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let scored: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sb.path("scored.json")).unwrap()).unwrap();
    let means = &scored["summary"];
    for (ours, theirs) in [
        ("sr", "success"),
        ("spl", "spl"),
        ("ndtw", "ndtw"),
        ("ne", "distance_to_goal"),
        ("osr", "oracle_success"),
    ] {
        let (a, b) = (
            summary[ours].as_f64().unwrap(),
            means[theirs].as_f64().unwrap(),
        );
        assert!(
            (a - b).abs() < 1e-5,
            "{log}: {ours} {a} in the run, {b} scored from {}",
            preds.display()
        );
    }
}

/// The IL log's training lines from `from` on: (step, loss, accuracy, lr, grad norm).
fn train_lines(sb: &Sandbox, from: u64) -> Vec<(u64, f64, f64, f64, f64)> {
    let log = std::fs::read_to_string(sb.path("run/il_log.jsonl")).unwrap();
    log.lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["kind"] == "train" && v["step"].as_u64().unwrap() >= from)
        .map(|v| {
            let f = |k: &str| v[k].as_f64().unwrap();
            (
                v["step"].as_u64().unwrap(),
                f("loss"),
                f("accuracy"),
                f("lr"),
                f("grad_norm"),
            )
        })
        .collect()
}

#[test]
fn an_interrupted_il_run_resumes_to_the_same_weights() {
    let body = format!(
        "{}{}{}",
        r#"
[run]
name = "il-resume"
actors = 2

"#,
        e2e_tests::TINY_POLICY,
        r#"
[il]
steps = 40
batch_episodes = 4
train_episodes = 60
warmup_steps = 5
val_every = 20
val_split = "val_unseen"
val_episodes = 4
random_baseline = false
"#
    );
    // The uninterrupted run.
    let whole = Sandbox::new("ilwhole");
    let out = whole.launch(&whole.run_config(&body)).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));

    // The same run, its learner dying right after the step-20 checkpoint, then resumed.
    let cut = Sandbox::new("ilcut");
    cut.launch_killed_after(&cut.run_config(&body), "20");
    assert!(cut.path("run/checkpoints/step_000020/meta.json").exists());
    assert!(!cut.path("run/checkpoints/step_000040").exists());
    cut.resume_ok("IL resumed from");
    // Same losses and gradient norms after the cut (so the same AdamW state), and the same
    // final weights, tensor by tensor (the files' bytes differ: safetensors writes its header
    // map in hash order).
    let (a, b) = (train_lines(&whole, 20), train_lines(&cut, 20));
    assert!(a.len() >= 2, "{a:?}");
    assert_eq!(
        a, b,
        "training after the resume must repeat the uninterrupted run"
    );
    e2e_tests::assert_same_weights(
        &whole.path("run/checkpoints/step_000040"),
        &cut.path("run/checkpoints/step_000040"),
    );
    // Every record once: the resumed run's logs hold what the uninterrupted run's hold (the
    // demonstrations collected again replace the first attempt's; the IL log is cut back to
    // the checkpoint and gains one `resume` line).
    let kinds_steps = |sb: &Sandbox| -> Vec<(String, u64)> {
        jsonl(&sb.path("run/il_log.jsonl"))
            .iter()
            .filter(|v| v["kind"] != "resume")
            .map(|v| {
                (
                    v["kind"].as_str().unwrap().to_string(),
                    v["step"].as_u64().unwrap(),
                )
            })
            .collect()
    };
    assert_eq!(kinds_steps(&whole), kinds_steps(&cut), "il_log.jsonl");
    let val_logs = |sb: &Sandbox| -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(sb.path("run"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("val_") && n.ends_with(".jsonl"))
            .collect();
        v.sort();
        v
    };
    let vals = val_logs(&whole);
    assert_eq!(vals, val_logs(&cut), "the same validations");
    for log in std::iter::once("demonstrations.jsonl").chain(vals.iter().map(|v| v.as_str())) {
        let tasks = |sb: &Sandbox| -> Vec<u64> {
            let mut t: Vec<u64> = jsonl(&sb.path(&format!("run/{log}")))
                .iter()
                .map(|v| v["task_id"].as_u64().unwrap())
                .collect();
            t.sort();
            t
        };
        let (a, b) = (tasks(&whole), tasks(&cut));
        assert!(!a.is_empty(), "{log} of the uninterrupted run is empty");
        assert_eq!(a, b, "{log}: the same episodes, each once");
    }
    assert!(cut.stale_shm().is_empty(), "{:?}", cut.stale_shm());
    e2e_tests::assert_records_once(&cut.path("run"));
}

/// The lines of a JSONL file.
fn jsonl(path: &std::path::Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
        .collect()
}

/// A learner killed while a validation is under way leaves that validation's records as
/// `val_<version>.jsonl.partial`, never a torn `val_<version>.jsonl`; the resumed run validates
/// again and every validation log it leaves is whole.
#[test]
fn a_learner_killed_mid_validation_leaves_no_torn_validation_log() {
    let body = format!(
        "{}{}{}",
        "\n[run]\nname = \"il-val-kill\"\nactors = 2\n[actor]\nturn_delay_ms = 20\n",
        e2e_tests::TINY_POLICY,
        "\n[il]\nsteps = 40\nbatch_episodes = 4\ntrain_episodes = 60\nwarmup_steps = 5\n\
         val_every = 20\nval_split = \"val_unseen\"\nval_episodes = 12\nrandom_baseline = false\n"
    );
    let sb = Sandbox::new("valkill");
    let child = sb.spawn_launch(&sb.run_config(&body), &[]);
    let logs = |suffix: &str| -> Vec<std::path::PathBuf> {
        std::fs::read_dir(sb.path("run"))
            .map(|d| {
                d.flatten()
                    .map(|e| e.path())
                    .filter(|p| {
                        let n = p.file_name().unwrap().to_string_lossy().into_owned();
                        n.starts_with("val_") && n.ends_with(suffix)
                    })
                    .collect()
            })
            .unwrap_or_default()
    };
    let lines = |p: &std::path::Path| {
        std::fs::read_to_string(p)
            .unwrap_or_default()
            .lines()
            .count()
    };
    // The second validation (step 40) under way: the first one's log is whole, a partial one
    // has records.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    while !(logs(".jsonl").len() == 1 && logs(".partial").iter().any(|p| lines(p) > 0)) {
        assert!(
            std::time::Instant::now() < deadline,
            "the second validation never started"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let learner = e2e_tests::learner_pid(child.id()).expect("the learner process");
    e2e_tests::signal(learner, "-9");
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success(), "{}", text(&out));
    let partial = logs(".partial");
    assert_eq!(partial.len(), 1, "{partial:?}");
    let whole = logs(".jsonl");
    assert_eq!(
        whole.len(),
        1,
        "only the finished validation has a log: {whole:?}"
    );
    assert_eq!(lines(&whole[0]), 12);

    sb.resume_ok("IL resumed from");
    let whole = logs(".jsonl");
    assert!(whole.len() >= 2, "{whole:?}");
    for p in &whole {
        assert_eq!(lines(p), 12, "{} is whole", p.display());
    }
    let (files, lines) = e2e_tests::assert_records_once(&sb.path("run"));
    assert!(files >= 4 && lines > 100, "{files} files, {lines} lines");
}
