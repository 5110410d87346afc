//! Runs the `simcore` binary: the subcommands are there, scenes are written where
//! `gen-scenes` says, `render` and `topdown` write PNGs, and bad arguments fail by name.

mod common;

use common::{simcore, stdout};

#[test]
fn help_lists_every_subcommand() {
    let dir = tempfile::tempdir().unwrap();
    let help = stdout(&simcore(&["--help"], dir.path()));
    for sub in [
        "gen-scenes",
        "render",
        "topdown",
        "gen-dataset",
        "dataset-stats",
        "expert-predictions",
        "eval-predictions",
        "episode-figure",
        "bench",
    ] {
        assert!(help.contains(sub), "{sub} missing from:\n{help}");
    }
}

#[test]
fn scenes_renders_and_maps_are_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = stdout(&simcore(
        &[
            "gen-scenes",
            "--split",
            "val_unseen",
            "--count",
            "1",
            "--start",
            "2",
            "--out",
            "s",
        ],
        dir.path(),
    ));
    assert_eq!(out, "wrote 1 val_unseen scenes under s\n");
    let glb = dir.path().join("s/procgen/val_unseen/000002.glb");
    assert!(glb.exists());

    let scene = glb.to_str().unwrap();
    let out = stdout(&simcore(
        &[
            "render", "--scene", scene, "--width", "32", "--height", "32", "--out", "o.png",
        ],
        dir.path(),
    ));
    assert!(out.starts_with(&format!("rendered {scene} at (")), "{out}");
    assert!(dir.path().join("o.png").exists());
    // The RGB-D observation: the same RGB, depth as its alpha and as the grey image.
    #[rustfmt::skip]
    stdout(&simcore(
        &[
            "render", "--scene", scene, "--width", "32", "--height", "32", "--out", "o.png",
            "--depth-out", "d.png", "--observation-out", "rgbd.png",
        ],
        dir.path(),
    ));
    let rgb = image::open(dir.path().join("o.png")).unwrap().to_rgb8();
    let grey = image::open(dir.path().join("d.png")).unwrap().to_luma8();
    let rgbd = image::open(dir.path().join("rgbd.png")).unwrap();
    assert_eq!(rgbd.color(), image::ColorType::Rgba8);
    let rgbd = rgbd.to_rgba8();
    for ((o, d), g) in rgbd.pixels().zip(rgb.pixels()).zip(grey.pixels()) {
        assert_eq!(&o.0[..3], &d.0[..], "the colour is the RGB view's");
        assert_eq!(o.0[3], g.0[0], "the alpha is the depth");
    }
    assert!(grey.pixels().any(|g| g.0[0] < 255), "something within 10 m");

    let out = stdout(&simcore(
        &[
            "topdown",
            "--scene",
            scene,
            "--shortest-seed",
            "1",
            "--out",
            "m.png",
        ],
        dir.path(),
    ));
    assert!(
        out.starts_with("shortest path ")
            && out.contains("wrote m.png\n")
            && out.contains(" floors (main: "),
        "{out}"
    );
    assert!(dir.path().join("m.png").exists());
}

#[test]
fn bad_arguments_fail_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let o = simcore(&["gen-scenes", "--split", "nope", "--out", "s"], dir.path());
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--split") && err.contains("nope"), "{err}");

    let o = simcore(&["dataset-stats", "--dataset", "missing"], dir.path());
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing"));
}

#[test]
fn a_user_error_is_one_line_without_a_backtrace() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_simcore"))
        .args(["render", "--scene", "missing.glb", "--out", "x.png"])
        .current_dir(dir.path())
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(
        lines[0].starts_with("error: ") && lines[0].contains("missing.glb"),
        "{err}"
    );
    assert!(!err.contains("backtrace"), "{err}");
}
