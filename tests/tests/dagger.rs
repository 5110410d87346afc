//! DAgger end to end at CI size (`configs/ci_dagger.toml`): a short IL on 24 training episodes,
//! then three rounds of labelled rollouts through the actors, aggregated with the
//! demonstrations and trained on. On those training episodes DAgger must do clearly better than
//! its IL start, every rollout must come back labelled, and β must decay as configured.

use e2e_tests::{Sandbox, jsonl, text};

#[test]
fn dagger_improves_on_its_il_start_on_its_training_episodes() {
    let sb = Sandbox::new("dagger");
    let body = e2e_tests::ci_config("ci_dagger.toml");
    let out = sb.launch(&sb.run_config(&body)).output().unwrap();
    let log = text(&out);
    assert!(out.status.success(), "{log}");
    assert!(log.contains("IL+DAgger"), "{log}");

    let lines = jsonl(&sb.path("run/dagger_log.jsonl"));
    let rounds: Vec<_> = lines.iter().filter(|l| l["kind"] == "round").collect();
    assert_eq!(rounds.len(), 3, "{lines:?}");
    let mut env_steps = 0;
    for (r, line) in rounds.iter().enumerate() {
        let beta = line["beta"].as_f64().unwrap();
        assert!((beta - 0.5 / f64::from(1 << r)).abs() < 1e-12, "{line}");
        // Every rollout ran (no errors) and came back as a complete labelled episode.
        assert_eq!(line["rollouts"]["episodes"], 24, "{line}");
        assert_eq!(line["rollouts"]["errors"], 0, "{line}");
        assert_eq!(line["added"], 24, "{line}");
        assert_eq!(line["aggregate"], 24 + 24 * (r as u64 + 1), "{line}");
        assert!(line["labelled_turns"].as_u64().unwrap() >= 24);
        let d = line["disagreed"].as_f64().unwrap();
        assert!(d > 0.0 && d <= 1.0, "{line}");
        let steps = line["env_steps"].as_u64().unwrap();
        assert!(steps > env_steps, "{line}");
        env_steps = steps;
    }
    let vals: Vec<_> = lines.iter().filter(|l| l["kind"] == "val").collect();
    assert_eq!(vals.len(), 4, "the start and each round");

    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sb.path("run/final_metrics.json")).unwrap())
            .unwrap();
    let (il, dagger) = (
        m["il"]["sr"].as_f64().unwrap(),
        m["il_dagger"]["sr"].as_f64().unwrap(),
    );
    assert_eq!(
        vals[0]["summary"]["sr"].as_f64().unwrap(),
        il,
        "round 0 is the IL policy"
    );
    assert!(dagger >= il + 0.2, "IL SR {il} -> DAgger {dagger}\n{log}");
    assert_eq!(m["dagger_env_steps"].as_u64().unwrap(), env_steps);
    let meta =
        std::fs::read_to_string(sb.path("run/checkpoints/dagger_round_003/meta.json")).unwrap();
    assert!(meta.contains("\"dagger\""), "{meta}");
    assert!(sb.stale_shm().is_empty(), "{:?}", sb.stale_shm());
}
