//! End-to-end GRPO on the CI dataset (2 actors): IL, then RL iterations through policy
//! snapshots. Every logged advantage must follow from the logged rewards of its group (verl's
//! unbiased-std normalisation), the per-iteration log must carry the documented fields, the
//! training curves must be drawn, and the training reward must rise.

use std::collections::BTreeMap;

use e2e_tests::{Sandbox, text};

#[test]
fn ci_sized_grpo_run_logs_consistent_advantages_and_improves_reward() {
    let sb = Sandbox::new("rl");
    let full = std::fs::read_to_string(e2e_tests::workspace().join("configs/ci_rl.toml")).unwrap();
    let body = full.replace("[dataset]\nconfig = \"configs/dataset_ci.toml\"\n", "");
    let out = sb.launch(&sb.run_config(&body)).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));

    // Advantages vs rewards, group by group.
    let trajs: Vec<serde_json::Value> =
        std::fs::read_to_string(sb.path("run/rl_trajectories.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
    let mut groups: BTreeMap<(u64, u64), Vec<(f64, f64)>> = BTreeMap::new();
    for t in &trajs {
        let key = (
            t["iteration"].as_u64().unwrap(),
            t["group_id"].as_u64().unwrap(),
        );
        groups.entry(key).or_default().push((
            t["reward"].as_f64().unwrap(),
            t["advantage"].as_f64().unwrap(),
        ));
    }
    assert!(!groups.is_empty());
    for (key, g) in &groups {
        let n = g.len() as f64;
        let mean = g.iter().map(|x| x.0).sum::<f64>() / n;
        let std = if g.len() > 1 {
            (g.iter().map(|x| (x.0 - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            1.0
        };
        let m = if g.len() > 1 { mean } else { 0.0 };
        for &(r, a) in g {
            let want = (r - m) / (std + 1e-6);
            assert!(
                (a - want).abs() < 1e-4,
                "group {key:?}: reward {r} has advantage {a}, expected {want}"
            );
        }
    }

    // The per-iteration log and the curves.
    let iters: Vec<serde_json::Value> = std::fs::read_to_string(sb.path("run/rl_log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    for field in [
        "reward_mean",
        "reward_std",
        "success_rate",
        "mean_steps",
        "early_stop_rate",
        "groups_rerolled",
        "policy_lag",
        "seconds_rollout",
        "seconds_update",
        "seconds_publish",
    ] {
        assert!(
            iters.iter().all(|it| it.get(field).is_some()),
            "rl_log.jsonl lacks {field}"
        );
    }
    assert!(
        sb.path("run/rl_curves.png").exists(),
        "training curves drawn"
    );
    let rewards: Vec<f64> = iters
        .iter()
        .map(|it| it["reward_mean"].as_f64().unwrap())
        .collect();
    let k = (rewards.len() / 3).max(1);
    let first = rewards[..k].iter().sum::<f64>() / k as f64;
    let last = rewards[rewards.len() - k..].iter().sum::<f64>() / k as f64;
    println!(
        "training reward: first {k} iterations {first:.2}, last {k} {last:.2}; all {rewards:.2?}"
    );
    assert!(
        last > first,
        "mean training reward over the last {k} iterations ({last:.2}) does not exceed the first {k} ({first:.2}): {rewards:?}"
    );
}
