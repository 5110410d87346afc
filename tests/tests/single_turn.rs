//! The single-turn paradigm end to end (`configs/ci_single_turn.toml`): IL from the expert and
//! GRPO through the same actors, with a policy that sees only the last few frames. The IL loss
//! must fall, every RL iteration must log, and the checkpoints must be single-turn ones, whose
//! export PyTorch loads (where it is installed).

use e2e_tests::{Sandbox, text};

#[test]
fn single_turn_il_then_grpo_through_the_actors() {
    let sb = Sandbox::new("single");
    let body = e2e_tests::ci_config("ci_single_turn.toml");
    let out = sb.launch(&sb.run_config(&body)).output().unwrap();
    let log = text(&out);
    assert!(out.status.success(), "{log}");
    let losses = e2e_tests::il_losses(&sb);
    assert!(
        losses.len() >= 5 && losses.last().unwrap() < &(losses[0] * 0.7),
        "the IL loss falls: {losses:?}"
    );
    let iters = e2e_tests::jsonl(&sb.path("run/rl_log.jsonl"));
    let rl_lines: Vec<_> = iters
        .iter()
        .filter(|v| v.get("reward_mean").is_some())
        .collect();
    assert_eq!(rl_lines.len(), 4, "{iters:?}");
    assert!(rl_lines.iter().all(|v| v["reward_mean"].as_f64().is_some()));
    let meta = sb.latest_checkpoint_meta();
    assert!(meta.contains("single_turn"), "{meta}");
    assert!(sb.stale_shm().is_empty(), "{:?}", sb.stale_shm());
    // The exported single-turn policy, rebuilt in PyTorch, reproduces its log-probs.
    sb.export_and_check_in_torch("run");
}
