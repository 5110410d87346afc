//! `learner study` end to end on a CI-sized study: two seeds, IL shared per seed, an IL-only,
//! an RL and a DAgger arm. One IL run is interrupted before the study starts and must be
//! resumed; the table's numbers must be the means of the runs' own episode records; a second
//! invocation must skip every finished run.

use std::process::Command;

use e2e_tests::{Sandbox, bin_dir, jsonl, text};

const BASE: &str = r#"
[run]
name = "e2e-study"
actors = 2

[policy]
max_instruction_len = 96
d_model = 48
n_layers = 1
d_ff = 192
encoder_channels = [16, 16, 16, 16]

[il]
steps = 20
batch_episodes = 4
lr = 1e-3
warmup_steps = 5
val_every = 10
val_split = "val_unseen"
val_episodes = 12
train_episodes = 12
random_baseline = false

[rl]
iterations = 2
val_every = 2
val_split = "val_unseen"
val_episodes = 12
train_episodes = 8

[rl.grpo]
prompts_per_iteration = 2
group_size = 4

[eval]
split = "val_unseen"
episodes = 12
"#;

const STUDY: &str = r#"
name = "e2e"
base = "run.toml"
seeds = [0, 1]
reference = "rl"
shared_il = true

[[arms]]
name = "il"
label = "IL"
remove = ["rl"]

[[arms]]
name = "rl"
label = "IL+RL"

[[arms]]
name = "dagger"
label = "IL+DAgger"
remove = ["rl"]
[arms.overlay.dagger]
rounds = 1
episodes_per_round = 12
train_episodes = 12
steps_per_round = 10
val_split = "val_unseen"
val_episodes = 12
"#;

fn study(sb: &Sandbox, extra: &[&str]) -> std::process::Output {
    Command::new(bin_dir().join("learner"))
        .current_dir(sb.dir.path())
        .args(["study", "study.toml", "--out", "study", "--iox-root"])
        .arg(format!("{}/", sb.iox_root().display()))
        .args(extra)
        .output()
        .unwrap()
}

/// SR of the episode records of validation `version` in `dir`.
fn sr_of(dir: &std::path::Path, version: u64) -> f64 {
    let eps = jsonl(&dir.join(format!("val_{version:04}.jsonl")));
    assert!(!eps.is_empty());
    eps.iter().filter(|e| e["success"] == true).count() as f64 / eps.len() as f64
}

/// The policy version of the last validation line of a log (`kind` "val" or any line).
fn last_val_version(path: &std::path::Path) -> u64 {
    let lines = jsonl(path);
    let v = lines
        .iter()
        .rev()
        .find(|l| l.get("kind").is_none_or(|k| k == "val"))
        .unwrap_or_else(|| panic!("no validation in {}", path.display()));
    v["policy_version"].as_u64().unwrap()
}

#[test]
fn a_study_runs_resumes_skips_and_tabulates_its_runs_own_records() {
    let sb = Sandbox::new("study");
    sb.run_config(BASE);
    std::fs::write(sb.path("study.toml"), STUDY).unwrap();

    let dry = study(&sb, &["--dry-run"]);
    assert!(dry.status.success(), "{}", text(&dry));
    let out = String::from_utf8_lossy(&dry.stdout).to_string();
    assert!(
        out.contains("6 runs (3 arms × 2 seeds, IL shared per seed), 6 to run"),
        "{out}"
    );

    // Seed 1's IL run dies after its step-10 checkpoint: the study must resume it.
    let killed = Command::new(bin_dir().join("launch"))
        .current_dir(sb.dir.path())
        .args([
            "--config",
            "study/configs/il-seed_1.toml",
            "--run-dir",
            "study/il/seed_1",
        ])
        .arg("--iox-root")
        .arg(format!("{}/", sb.iox_root().display()))
        .args(["--learner-exit-after-checkpoint", "10"])
        .output()
        .unwrap();
    assert!(!killed.status.success(), "{}", text(&killed));

    let run = study(&sb, &[]);
    let log = text(&run);
    assert!(run.status.success(), "{log}");
    assert!(log.contains("il seed 1: interrupted, resuming"), "{log}");
    assert_eq!(log.matches(": starting (").count(), 5, "{log}");

    // The table's val-split SR of every arm is the mean over seeds of the SR of the records of
    // the run's last validation, found here through each stage's own log.
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sb.path("study/study.json")).unwrap())
            .unwrap();
    let arms = result["arms"].as_array().unwrap();
    assert_eq!(arms.len(), 3);
    for arm in arms {
        let name = arm["arm"].as_str().unwrap();
        let mut srs = Vec::new();
        for seed in [0, 1] {
            let dir = match name {
                "il" => sb.path(&format!("study/il/seed_{seed}")),
                other => sb.path(&format!("study/{other}/seed_{seed}")),
            };
            let version = match name {
                "il" => last_val_version(&dir.join("il_log.jsonl")),
                "rl" => last_val_version(&dir.join("rl_val.jsonl")),
                _ => last_val_version(&dir.join("dagger_log.jsonl")),
            };
            srs.push(sr_of(&dir, version));
        }
        let mean = (srs[0] + srs[1]) / 2.0;
        let table = arm["splits"][0]["after"][2]["mean"].as_f64().unwrap();
        assert!(
            (table - mean).abs() < 1e-9,
            "{name}: table {table}, records {srs:?}"
        );
        assert_eq!(
            arm["splits"].as_array().unwrap().len(),
            2,
            "val and [eval] splits"
        );
        let gain = arm["splits"][0]["gain"]["mean"].as_f64().unwrap();
        let before = arm["splits"][0]["before"][2]["mean"].as_f64().unwrap();
        assert!((gain - 100.0 * (table - before)).abs() < 1e-9, "{name}");
        assert_eq!(
            arm["splits"][0]["vs_reference"].is_null(),
            name == "rl",
            "{name}"
        );
    }
    // The post-training arms start from their seed's IL policy: the same "before" as IL.
    let il_sr = arms[0]["splits"][0]["after"][2]["mean"].as_f64().unwrap();
    for arm in &arms[1..] {
        assert_eq!(
            arm["splits"][0]["before"][2]["mean"].as_f64().unwrap(),
            il_sr
        );
    }
    let md = std::fs::read_to_string(sb.path("study/study.md")).unwrap();
    for want in [
        "| IL+RL | before |",
        "| IL+DAgger | before |",
        "(reference)",
        "Post-training cost",
    ] {
        assert!(md.contains(want), "{want:?} not in\n{md}");
    }

    // Again: every run is finished and skipped, the table unchanged.
    let again = study(&sb, &[]);
    let log2 = text(&again);
    assert!(again.status.success(), "{log2}");
    assert_eq!(log2.matches("finished, skipped").count(), 6, "{log2}");
    assert_eq!(
        std::fs::read_to_string(sb.path("study/study.md")).unwrap(),
        md
    );

    // With a run of seed 1 unfinished, --table-only tabulates seed 0 alone and says so.
    std::fs::remove_file(sb.path("study/dagger/seed_1/study_run.json")).unwrap();
    let partial = study(&sb, &["--table-only"]);
    let log3 = text(&partial);
    assert!(partial.status.success(), "{log3}");
    assert!(log3.contains("seeds [1] have unfinished runs"), "{log3}");
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sb.path("study/study.json")).unwrap())
            .unwrap();
    assert_eq!(result["seeds"], serde_json::json!([0]));
}
