//! `learner compare`: the table of two evaluations' paired differences, and the refusal of
//! files that do not hold the same episodes.

use std::process::Command;

fn record(id: usize, success: bool) -> String {
    format!(
        "{{\"episode_id\":\"{id}\",\"status\":\"{}\",\"success\":{success},\"oracle_success\":{success},\"spl\":{},\"ndtw\":0.5,\"distance_to_goal\":{}}}\n",
        if success { "success" } else { "failed" },
        if success { 0.9 } else { 0.0 },
        if success { 1.0 } else { 5.0 },
    )
}

#[test]
fn compare_prints_paired_differences_and_refuses_other_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("il.jsonl");
    let b = dir.path().join("rl.jsonl");
    // 20 episodes: IL succeeds on 4, RL on the same 4 and 6 more.
    std::fs::write(&a, (0..20).map(|i| record(i, i < 4)).collect::<String>()).unwrap();
    std::fs::write(&b, (0..20).map(|i| record(i, i < 10)).collect::<String>()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .arg("compare")
        .args([&a, &b])
        .args(["--resamples", "500"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("20 paired episodes"), "{text}");
    let sr = text
        .lines()
        .find(|l| l.trim_start().starts_with("SR "))
        .expect("SR row");
    let cols: Vec<&str> = sr.split_whitespace().collect();
    assert_eq!(&cols[1..4], ["0.200", "0.500", "+0.300"], "{sr}");
    let ne = text
        .lines()
        .find(|l| l.trim_start().starts_with("NE "))
        .expect("NE row");
    assert!(ne.contains("-1.200"), "{ne}");

    // One episode fewer in the second file: refused, naming both files.
    std::fs::write(&b, (0..19).map(|i| record(i, i < 10)).collect::<String>()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .arg("compare")
        .args([&a, &b])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("il.jsonl") && err.contains("rl.jsonl") && err.contains("1 only in the first"),
        "{err}"
    );
}
