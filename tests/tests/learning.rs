//! End-to-end imitation learning on the CI dataset: 2 actors stream the expert's turns, the
//! learner trains, publishes a snapshot, and the actors run it greedily on val_unseen. The
//! trained policy must clearly beat the uniform-random policy on the same episodes, and its
//! checkpoint must verify.

use e2e_tests::{Sandbox, bin_dir, text};

#[test]
fn ci_sized_imitation_learning_beats_the_random_policy() {
    let sb = Sandbox::new("il");
    // configs/ci_il.toml without its [dataset] section (the sandbox supplies its own).
    let full = std::fs::read_to_string(e2e_tests::workspace().join("configs/ci_il.toml")).unwrap();
    let body: String = full.replace("[dataset]\nconfig = \"configs/dataset_ci.toml\"\n", "");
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
    let log = std::fs::read_to_string(sb.path("run/il_log.jsonl")).unwrap();
    let losses: Vec<f64> = log
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["kind"] == "train")
        .map(|v| v["loss"].as_f64().unwrap())
        .collect();
    assert!(
        losses.len() >= 10 && losses.last().unwrap() < &(losses[0] * 0.7),
        "the loss falls: {losses:?}"
    );
    let ckpt = std::fs::read_to_string(sb.path("run/checkpoints/latest")).unwrap();
    let verify = std::process::Command::new(bin_dir().join("learner"))
        .args(["checkpoint", "verify"])
        .arg(sb.path(&format!("run/checkpoints/{}", ckpt.trim())))
        .output()
        .unwrap();
    assert!(verify.status.success(), "{}", text(&verify));
}
