//! End-to-end GRPO on the CI dataset (2 actors): IL, then RL iterations through policy
//! snapshots. Every logged advantage must follow from the logged rewards of its group (verl's
//! unbiased-std normalisation), the per-iteration log must carry the documented fields, the
//! training curves must be drawn, and the training reward must rise clearly (the run draws its
//! prompts from a pool of 16, `rl.train_episodes`). A second run exercises staleness 1 (batches
//! generated while the previous one trains), the DAPO filter and the KL term to the IL policy.
//! A third kills the learner after an RL checkpoint and resumes it: the rest of the run must
//! repeat the uninterrupted one exactly (weight EMA and gradient shards included), and an `[eval]` run of its saved
//! policies must reproduce the stage's own validations of them.

use std::collections::BTreeMap;

use e2e_tests::{Sandbox, text};

#[test]
fn ci_sized_grpo_run_logs_consistent_advantages_and_improves_reward() {
    let sb = Sandbox::new("rl");
    let body = e2e_tests::ci_config("ci_rl.toml");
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
    assert!(
        sb.path("run/rl_episode_lengths.png").exists(),
        "rollout against expert lengths drawn"
    );
    let log = text(&out);
    assert!(
        log.contains("early-stopped ("),
        "the early-stopped share printed\n{log}"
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
    // On its pool of 16 prompts GRPO raised the last third's mean reward over the first
    // third's by 1.53 (1.22 -> 2.75) from the initial weights before Policy::new drew them in
    // module order, and by 0.74 (2.59 -> 3.33) from today's, whose IL start is better; the
    // iterations' means scatter by about 1 around the trend. Ask for half a reward point.
    assert!(
        last > first + 0.5,
        "mean training reward over the last {k} iterations ({last:.2}) is not clearly above the first {k} ({first:.2}): {rewards:?}"
    );
}

#[test]
fn stale_batches_dapo_filter_and_progress_credit_run_end_to_end() {
    let sb = Sandbox::new("rlstale");
    let body = format!(
        "{}{}{}",
        r#"
[run]
name = "rl-stale"
actors = 2
tasks_per_actor = 8

"#,
        e2e_tests::TINY_POLICY,
        r#"
[il]
steps = 60
batch_episodes = 8
lr = 1e-3
warmup_steps = 5
val_every = 60
val_split = "val_unseen"
val_episodes = 4
random_baseline = false

[rl]
iterations = 6
val_every = 6
val_episodes = 4

[rl.grpo]
lr = 1e-4
staleness = 1
kl_coef = 0.01
dapo_filter = true
dapo_max_rounds = 20
reward = { kind = "path_alignment", w_succ = 10.0, w_ndtw = 5.0 }
progress_weight = 0.5
"#
    );
    let out = sb.launch(&sb.run_config(&body)).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let iters: Vec<serde_json::Value> = std::fs::read_to_string(sb.path("run/rl_log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(iters.len(), 6);
    let lags: Vec<u64> = iters
        .iter()
        .map(|it| it["policy_lag"].as_u64().unwrap())
        .collect();
    // Iteration 1's batch starts with it; each later one was generated while its predecessor
    // trained, by the policy one version older.
    assert_eq!(lags[0], 0, "{lags:?}");
    assert!(
        lags.iter().all(|&l| l <= 1),
        "lag beyond the bound: {lags:?}"
    );
    assert!(lags.contains(&1), "no batch ran ahead: {lags:?}");
    // The turn-level progress credit is on: the actors' turn records carried geodesic
    // distances (all unknown would make every turn's progress exactly 0).
    let progress: Vec<f64> = iters
        .iter()
        .map(|it| it["progress_per_turn"].as_f64().unwrap())
        .collect();
    assert!(
        progress.iter().all(|p| p.is_finite()) && progress.iter().any(|&p| p != 0.0),
        "{progress:?}"
    );
    // The k3 KL to the frozen IL policy: 0 before the first update, then positive.
    let kls: Vec<f64> = iters
        .iter()
        .map(|it| {
            it["ref_kl"]
                .as_f64()
                .expect("ref_kl logged with kl_coef > 0")
        })
        .collect();
    assert!(
        kls[0].abs() < 1e-6,
        "the first batch is scored by the reference itself: {kls:?}"
    );
    assert!(kls.iter().all(|&k| k >= 0.0) && kls[5] > 0.0, "{kls:?}");
    // DAPO: every group trained on has rewards that are not all equal.
    let mut groups: BTreeMap<(u64, u64), Vec<f64>> = BTreeMap::new();
    for l in std::fs::read_to_string(sb.path("run/rl_trajectories.jsonl"))
        .unwrap()
        .lines()
    {
        let t: serde_json::Value = serde_json::from_str(l).unwrap();
        groups
            .entry((
                t["iteration"].as_u64().unwrap(),
                t["group_id"].as_u64().unwrap(),
            ))
            .or_default()
            .push(t["reward"].as_f64().unwrap());
    }
    assert_eq!(groups.len(), 6 * 8, "8 groups kept per iteration");
    for (key, rewards) in &groups {
        assert!(
            rewards.iter().any(|r| r != &rewards[0]),
            "group {key:?} has zero reward variance: {rewards:?}"
        );
    }
    let rounds: u64 = iters
        .iter()
        .map(|it| it["generation_rounds"].as_u64().unwrap())
        .sum();
    let dropped: u64 = iters
        .iter()
        .map(|it| it["groups_dapo_dropped"].as_u64().unwrap())
        .sum();
    println!("lags {lags:?}, generation rounds {rounds}, groups dropped {dropped}");
    assert!(rounds >= 6);
}

/// A log line without its wall-clock fields, its per-actor split and record-file names.
fn untimed(mut v: serde_json::Value) -> serde_json::Value {
    if let Some(m) = v.as_object_mut() {
        // Timings, which actor ran which episode (the scheduler's choice, by timing too), and
        // the name of the file an evaluation's records went to (another file for each
        // evaluation of the same policy).
        m.retain(|k, _| {
            !k.starts_with("seconds") && k != "env_steps_per_s" && k != "log" && k != "actors"
        });
        for inner in m.values_mut() {
            *inner = untimed(inner.take());
        }
    }
    v
}

#[test]
fn an_interrupted_rl_run_resumes_to_the_same_weights_and_logs() {
    let body = format!(
        "{}{}{}",
        r#"
[run]
name = "rl-resume"
actors = 2
# IL steps and RL mini-batches in three gradient shards (threads): the resume must still be exact.
grad_shards = 3

"#,
        e2e_tests::TINY_POLICY,
        r#"
[il]
steps = 40
batch_episodes = 8
lr = 1e-3
warmup_steps = 5
val_every = 40
val_split = "val_unseen"
val_episodes = 4
random_baseline = false

[rl]
iterations = 6
val_every = 2
val_episodes = 6
# Model selection on a split of its own (the CI dataset's other split is train).
select_split = "train"
select_episodes = 6
# A weight EMA, scored at every validation and saved beside each checkpoint.
ema_decay = 0.5

[rl.grpo]
lr = 1e-4
min_lr_ratio = 0.1
mini_batches = 2
kl_coef = 0.01
# The nDTW term gives every group reward variance, so every iteration updates.
reward = { kind = "path_alignment", w_succ = 10.0, w_ndtw = 5.0 }

# After RL, the run's policies on a split of their own (here the selection split's episodes).
[eval]
split = "train"
episodes = 6
"#
    );
    let whole = Sandbox::new("rlwhole");
    let out = whole.launch(&whole.run_config(&body)).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));

    // The learner dies right after the iteration-4 checkpoint; the resume runs 5 and 6.
    let cut = Sandbox::new("rlcut");
    cut.launch_killed_after(&cut.run_config(&body), "rl:4");
    assert!(cut.path("run/checkpoints/rl_iter_00004/meta.json").exists());
    assert!(!cut.path("run/checkpoints/rl_iter_00006").exists());
    cut.resume_ok("RL resumed from");

    // Logs (rewards, advantages, losses, versions, validations) as the uninterrupted run's.
    for log in ["rl_log.jsonl", "rl_trajectories.jsonl", "rl_val.jsonl"] {
        let read = |sb: &Sandbox| -> Vec<serde_json::Value> {
            e2e_tests::jsonl(&sb.path(&format!("run/{log}")))
                .into_iter()
                .map(untimed)
                .collect()
        };
        let (a, b) = (read(&whole), read(&cut));
        assert!(!a.is_empty(), "{log} is empty");
        assert_eq!(a, b, "{log} differs after the resume");
    }
    let iters = e2e_tests::jsonl(&cut.path("run/rl_log.jsonl"));
    assert_eq!(iters.len(), 6);
    // The cosine lr schedule, a function of the iteration alone: 1e-4 at the first, 1e-5 at
    // the last.
    let lrs: Vec<f64> = iters.iter().map(|it| it["lr"].as_f64().unwrap()).collect();
    assert!(
        (lrs[0] - 1e-4).abs() < 1e-12 && (lrs[5] - 1e-5).abs() < 1e-12,
        "{lrs:?}"
    );
    assert!(lrs.windows(2).all(|w| w[1] < w[0]), "{lrs:?}");
    // Model selection: the policy with the best SR on the selection split (the earliest of
    // equals) among the validations at iterations 0, 2, 4 and 6, the resumed run's included.
    let vals = e2e_tests::jsonl(&cut.path("run/rl_val.jsonl"));
    assert_eq!(vals.len(), 4);
    let sr = |v: &serde_json::Value| v["select"]["sr"].as_f64().expect("select logged");
    let best = vals
        .iter()
        .fold(&vals[0], |b, v| if sr(v) > sr(b) { v } else { b });
    let finals = |sb: &Sandbox| -> serde_json::Value {
        let text = std::fs::read_to_string(sb.path("run/final_metrics.json")).unwrap();
        untimed(serde_json::from_str(&text).unwrap())
    };
    let sel = &finals(&cut)["selected"];
    assert_eq!(sel["iteration"], best["iteration"], "{sel}");
    assert_eq!(sel["val"], untimed(best["summary"].clone()), "{sel}");
    assert_eq!(sel["select"], untimed(best["select"].clone()), "{sel}");
    assert_eq!(
        finals(&whole),
        finals(&cut),
        "final_metrics.json after the resume"
    );
    assert!(
        iters[4..]
            .iter()
            .all(|it| it["optimizer_steps"].as_u64() == Some(2)),
        "the resumed iterations must update: {iters:?}"
    );
    let ids = |sb: &Sandbox| -> Vec<u64> {
        let mut v: Vec<u64> = e2e_tests::jsonl(&sb.path("run/rl_episodes.jsonl"))
            .iter()
            .map(|e| e["task_id"].as_u64().unwrap())
            .collect();
        v.sort_unstable();
        v
    };
    assert_eq!(ids(&whole), ids(&cut), "each RL episode logged once");
    for ckpt in ["rl_iter_00006", "rl_ema_00006"] {
        e2e_tests::assert_same_weights(
            &whole.path(&format!("run/checkpoints/{ckpt}")),
            &cut.path(&format!("run/checkpoints/{ckpt}")),
        );
    }
    // The weight EMA is scored at every validation but the start's, and reported.
    let emas: Vec<bool> = vals.iter().map(|v| v.get("ema").is_some()).collect();
    assert_eq!(emas, [false, true, true, true]);
    assert_eq!(finals(&cut)["ema"], untimed(vals[3]["ema"].clone()));
    // The closing [eval] on the selection split's episodes repeats the stage's own scores there.
    let evals = &finals(&cut)["eval"]["policies"];
    let on_select = |v: &serde_json::Value| untimed(v["select"].clone());
    assert_eq!(evals["IL"], on_select(&vals[0]), "{evals}");
    assert_eq!(evals["IL+RL"], on_select(&vals[3]), "{evals}");
    assert_eq!(evals["IL+RL*"], sel["select"], "{evals}");
    assert!(evals["IL+RL-EMA"]["sr"].is_number(), "{evals}");
    assert!(cut.stale_shm().is_empty(), "{:?}", cut.stale_shm());

    // An [eval] run of the saved policies reproduces the stage's own validations of them; the
    // mean of one checkpoint (`learner checkpoint average`) scores as that checkpoint.
    let eval = Sandbox::new("rleval");
    let mean_of_one = eval.path("avg");
    let avg = std::process::Command::new(e2e_tests::bin_dir().join("learner"))
        .args(["checkpoint", "average"])
        .arg(whole.path("run/checkpoints/rl_iter_00006"))
        .arg("-o")
        .arg(&mean_of_one)
        .output()
        .unwrap();
    assert!(avg.status.success(), "{}", text(&avg));
    let body = format!(
        "{}{}\n[eval]\nsplit = \"val_unseen\"\nepisodes = 6\ncheckpoints = [{:?}, {:?}, {:?}]\n",
        "[run]\nname = \"rl-eval\"\nactors = 2\n\n",
        e2e_tests::TINY_POLICY,
        whole.path("run/checkpoints/rl_iter_00006"),
        whole.path("run/checkpoints/rl_ema_00006"),
        mean_of_one,
    );
    let out = eval.launch(&eval.run_config(&body)).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let text = std::fs::read_to_string(eval.path("run/eval_metrics.json")).unwrap();
    let rows: Vec<serde_json::Value> = serde_json::from_str(&text).unwrap();
    let last = &vals[3];
    assert_eq!(
        untimed(rows[0]["summary"].clone()),
        untimed(last["summary"].clone())
    );
    assert_eq!(
        untimed(rows[1]["summary"].clone()),
        untimed(last["ema"].clone())
    );
    assert_eq!(rows[1]["iteration"], 6);
    assert_eq!(
        untimed(rows[2]["summary"].clone()),
        untimed(last["summary"].clone())
    );
    e2e_tests::assert_records_once(&cut.path("run"));
}
