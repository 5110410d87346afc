//! Every run config under `configs/` (all but the `dataset_*` ones, which simcore's tests load)
//! loads and validates, the configs made for the main job's checkpoints agree with it, and every
//! study plans.

use std::path::Path;

#[test]
fn every_run_config_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if name.ends_with(".toml") && !name.starts_with("dataset_") {
            run_contract::config::RunConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 3, "found {n} run configs in {}", dir.display());
}

/// The README's `[rl]` / `[rl.grpo]` reference block parses as a run config (so its key names
/// and values cannot drift from the structs).
#[test]
fn the_readme_grpo_block_parses() {
    let readme =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../README.md"))
            .unwrap();
    let block = readme
        .split("```toml\n")
        .skip(1)
        .map(|b| b.split("```").next().unwrap())
        .find(|b| b.contains("[rl.grpo]"))
        .expect("README has a ```toml block with [rl.grpo]");
    let cfg = run_contract::config::RunConfig::from_toml(block, "README.md")
        .unwrap_or_else(|e| panic!("{e}"));
    let rl = cfg.rl.expect("[rl] section");
    assert_eq!(rl.grpo.group_size, 4);
    assert_eq!(rl.grpo.lr, 2e-5);
}

/// Every study under `studies/` loads, and every run it plans is a valid run config.
#[test]
fn every_study_plans() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut n = 0;
    for entry in std::fs::read_dir(root.join("studies")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let study = learner::study::StudyFile::load(&path).unwrap_or_else(|e| panic!("{e}"));
        let base = std::fs::read_to_string(root.join(&study.base)).unwrap();
        let plan = learner::study::plan(&study, &base, Path::new("/s"), &[])
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(
            plan.runs.len() >= study.seeds.len() * study.arms.len() - study.seeds.len(),
            "{}",
            path.display()
        );
        assert!(
            study.seeds.len() >= 3,
            "{}: at least 3 seeds",
            path.display()
        );
        n += 1;
    }
    assert!(n >= 4, "found {n} studies");
}

/// The configs that take the main job's checkpoints describe its policy (a checkpoint of the
/// main job loads in them), and `quickstart_rl.toml` repeats its RL stage from one.
#[test]
fn configs_for_the_main_jobs_checkpoints_match_it() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let load = |name: &str| {
        run_contract::config::RunConfig::load(&dir.join(name)).unwrap_or_else(|e| panic!("{e}"))
    };
    let main = load("quickstart.toml");
    for name in ["eval.toml", "quickstart_rl.toml"] {
        assert_eq!(
            format!("{:?}", load(name).policy),
            format!("{:?}", main.policy),
            "{name}'s [policy]"
        );
    }
    let mut rl = load("quickstart_rl.toml").rl.expect("[rl]");
    rl.init_checkpoint = None;
    assert_eq!(
        format!("{rl:?}"),
        format!("{:?}", main.rl.expect("[rl]")),
        "quickstart_rl.toml's [rl]"
    );
}
