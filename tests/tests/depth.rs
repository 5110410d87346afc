//! An RGB-D policy end to end (`policy.depth`): the actors render depth and stream four-channel
//! frames, IL and GRPO train on them, the checkpoint says so, and its export rebuilt in PyTorch
//! (where it is installed) reproduces the log-probs of RGB-D frames. An RGB frame reaching the
//! policy would fail the run (`policy::Error::FrameSize`), so its success is the check that
//! every frame carried depth.

use e2e_tests::{Sandbox, text};

#[test]
fn an_rgbd_policy_trains_through_the_actors_and_exports() {
    let sb = Sandbox::new("depth");
    let body = e2e_tests::ci_config("ci_single_turn.toml").replace(
        "paradigm = \"single_turn\"\nhistory_frames = 4\n",
        "depth = true\n",
    );
    assert!(body.contains("depth = true"), "{body}");
    let out = sb.launch(&sb.run_config(&body)).output().unwrap();
    let log = text(&out);
    assert!(out.status.success(), "{log}");
    let losses = e2e_tests::il_losses(&sb);
    assert!(
        losses.len() >= 5 && losses.last().unwrap() < &(losses[0] * 0.7),
        "the IL loss falls: {losses:?}"
    );
    let resolved = std::fs::read_to_string(sb.path("run/config.toml")).unwrap();
    let camera = resolved.split("[actor.camera]").nth(1).unwrap();
    assert!(
        camera
            .lines()
            .take_while(|l| !l.starts_with('['))
            .any(|l| l == "depth = true"),
        "the camera renders what the policy sees: {resolved}"
    );
    let meta = sb.latest_checkpoint_meta();
    assert!(meta.contains("\"depth\": true"), "{meta}");
    assert!(sb.stale_shm().is_empty(), "{:?}", sb.stale_shm());
    sb.export_and_check_in_torch("run");
}
