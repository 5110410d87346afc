//! The CLI on released layouts written by the test in their exact shapes: an RxR_VLNCE_v0 role
//! file (no tokens, no vocabulary) whose expert predictions go out as RxR's JSON lines and come
//! back through `eval-predictions`; an R2R_VLNCE_v1-3 copy without ground truth; a prediction
//! whose STOP moves, or that jumps to the goal in one step, is refused by name.

mod common;

use std::path::Path;

use common::{simcore, stdout as ok};
use serde_json::Value;
use simcore::datagen::{DatasetConfig, generate, split_files};

/// The SR column of `eval-predictions`' table.
fn sr(stdout: &str) -> f64 {
    let row = stdout
        .lines()
        .skip_while(|l| !l.contains("NE"))
        .nth(1)
        .unwrap_or_else(|| panic!("no table in {stdout}"));
    row.split_whitespace().nth(2).unwrap().parse().unwrap()
}

fn write_gz(path: &Path, v: &Value) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    simcore::dataset::write_json(path, v).unwrap();
}

#[test]
fn rxr_round_trip_and_r2r_without_gt() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = DatasetConfig::one_split(&d.join("gen"), "val_unseen", 2, 2);
    generate(&cfg, false, &|_, _| {}).unwrap();
    let (ep, gt) = split_files(&d.join("gen"), "val_unseen");
    let episodes = simcore::dataset::read_json(&ep).unwrap();

    // RxR: no tokens, no vocabulary, an instruction id and a language per instruction.
    let mut rxr = episodes.clone();
    rxr.as_object_mut().unwrap().remove("instruction_vocab");
    for (i, e) in rxr["episodes"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .enumerate()
    {
        let ins = e["instruction"].as_object_mut().unwrap();
        ins.remove("instruction_tokens");
        ins.insert("instruction_id".into(), Value::from(5000 + i));
        ins.insert("language".into(), Value::from("en-US"));
    }
    let rxr_dir = d.join("RxR_VLNCE_v0");
    write_gz(&rxr_dir.join("val_unseen/val_unseen_guide.json.gz"), &rxr);
    let gt_value = simcore::dataset::read_json(&gt).unwrap();
    write_gz(
        &rxr_dir.join("val_unseen/val_unseen_guide_gt.json.gz"),
        &gt_value,
    );
    let rxr_s = rxr_dir.to_str().unwrap();
    ok(&simcore(
        &[
            "expert-predictions",
            "--dataset",
            rxr_s,
            "--out",
            "preds.jsonl",
        ],
        d,
    ));
    let lines = std::fs::read_to_string(d.join("preds.jsonl")).unwrap();
    assert!(
        lines
            .lines()
            .all(|l| l.starts_with("{\"instruction_id\":50")),
        "{lines}"
    );
    let out = ok(&simcore(
        &[
            "eval-predictions",
            "--dataset",
            rxr_s,
            "--predictions",
            "preds.jsonl",
        ],
        d,
    ));
    assert!(sr(&out) >= 0.99, "{out}");
    let stats = ok(&simcore(&["dataset-stats", "--dataset", rxr_s], d));
    assert!(stats.contains("ground truth: dataset file"), "{stats}");
    assert!(
        stats.contains("on the navmesh and reachable: 12 of 12"),
        "{stats}"
    );

    // R2R_VLNCE_v1-3: the episode file alone.
    let r2r = d.join("R2R_VLNCE_v1-3");
    write_gz(&r2r.join("val_unseen/val_unseen.json.gz"), &episodes);
    let r2r_s = r2r.to_str().unwrap();
    ok(&simcore(
        &[
            "expert-predictions",
            "--dataset",
            r2r_s,
            "--out",
            "preds.json",
        ],
        d,
    ));
    let o = simcore(
        &[
            "eval-predictions",
            "--dataset",
            r2r_s,
            "--predictions",
            "preds.json",
        ],
        d,
    );
    let out = ok(&o);
    assert!(sr(&out) >= 0.99, "{out}");
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no ground-truth file"),
        "the stand-in is announced"
    );

    // A STOP entry that moved.
    let mut preds: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("preds.json")).unwrap()).unwrap();
    let (id, steps) = preds.as_object_mut().unwrap().iter_mut().next().unwrap();
    let id = id.clone();
    let last = steps.as_array_mut().unwrap().last_mut().unwrap();
    last["position"][0] = Value::from(last["position"][0].as_f64().unwrap() + 1.0);
    std::fs::write(d.join("moved.json"), preds.to_string()).unwrap();
    let o = simcore(
        &[
            "eval-predictions",
            "--dataset",
            r2r_s,
            "--predictions",
            "moved.json",
        ],
        d,
    );
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!("{id:?}")) && err.contains("STOP"),
        "{err}"
    );
    // A teleport: the start, then the goal's final position in one step, STOP there. Refused
    // at step 1, never scored as a success.
    let mut preds: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("preds.json")).unwrap()).unwrap();
    let steps = preds[&id].as_array_mut().unwrap();
    let (first, last) = (steps[0].clone(), steps.last().unwrap().clone());
    let mut jump = last.clone();
    jump["stop"] = Value::from(false);
    *steps = vec![first, jump, last];
    std::fs::write(d.join("teleport.json"), preds.to_string()).unwrap();
    let o = simcore(
        &[
            "eval-predictions",
            "--dataset",
            r2r_s,
            "--predictions",
            "teleport.json",
        ],
        d,
    );
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!("{id:?}, step 1")) && err.contains("one action moves at most"),
        "{err}"
    );
    // gen-dataset into the released copy is refused and leaves it untouched.
    let before = std::fs::read(r2r.join("val_unseen/val_unseen.json.gz")).unwrap();
    let toml = format!(
        "out_dir = {:?}\n[[splits]]\nsplit = \"val_unseen\"\nscenes = 1\npaths_per_scene = 1\n",
        r2r_s
    );
    std::fs::write(d.join("into.toml"), toml).unwrap();
    let o = simcore(&["gen-dataset", "--config", "into.toml"], d);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains(".simcore-dataset"));
    assert_eq!(
        std::fs::read(r2r.join("val_unseen/val_unseen.json.gz")).unwrap(),
        before
    );
}
