use super::*;

const BASE: &str = r#"
[run]
name = "base"
actors = 2

[dataset]
config = "configs/dataset_ci.toml"

[il]
steps = 40
val_split = "val_unseen"

[rl]
iterations = 2
val_every = 2

[rl.grpo]
lr = 3e-4
kl_coef = 0.05

[eval]
split = "val_unseen"
"#;

fn study(text: &str) -> Result<StudyFile> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.toml");
    std::fs::write(&path, text).unwrap();
    StudyFile::load(&path)
}

const STUDY: &str = r#"
name = "t"
base = "base.toml"
seeds = [0, 1]
reference = "rl"
shared_il = true

[[arms]]
name = "il_only"
label = "IL"
remove = ["rl"]

[[arms]]
name = "rl"
label = "IL+RL"

[[arms]]
name = "rl_nokl"
remove = ["rl.grpo.kl_coef"]
[arms.overlay.rl.grpo]
lr = 1e-4

[[arms]]
name = "dagger"
remove = ["rl"]
[arms.overlay.dagger]
rounds = 2
"#;

#[test]
fn overlays_merge_key_by_key_and_removals_reach_dotted_keys() {
    let mut base: toml::Table = toml::from_str(BASE).unwrap();
    let overlay: toml::Table =
        toml::from_str("[rl.grpo]\nlr = 1e-4\n[dagger]\nrounds = 2").unwrap();
    assert!(remove_key(&mut base, "rl.grpo.kl_coef"));
    assert!(!remove_key(&mut base, "rl.grpo.nothing"));
    assert!(!remove_key(&mut base, "nothing.at.all"));
    merge(&mut base, &overlay);
    let grpo = base["rl"]["grpo"].as_table().unwrap();
    assert_eq!(grpo["lr"].as_float(), Some(1e-4));
    assert!(!grpo.contains_key("kl_coef"));
    // Untouched keys of a merged table stay.
    assert_eq!(base["rl"]["iterations"].as_integer(), Some(2));
    assert_eq!(base["dagger"]["rounds"].as_integer(), Some(2));
}

#[test]
fn a_study_file_lists_every_problem() {
    let err = study(
        r#"
name = "bad name"
base = "b.toml"
seeds = [1, 1]
reference = "missing"
shared_il = true
[[arms]]
name = "a"
[arms.overlay.il]
steps = 3
[[arms]]
name = "a"
"#,
    )
    .unwrap_err()
    .to_string();
    for want in [
        "name \"bad name\"",
        "repeat a seed",
        "listed twice",
        "reference \"missing\"",
        "may not change what IL depends on",
    ] {
        assert!(err.contains(want), "{want:?} missing from {err}");
    }
    assert!(study("name = \"x\"\nbase = \"b\"\nseeds = [0]\nreference = \"a\"\nbogus = 1\n[[arms]]\nname = \"a\"\n").is_err());
}

#[test]
fn shared_il_plans_one_il_run_per_seed_before_the_arms_that_start_from_it() {
    let s = study(STUDY).unwrap();
    let out = Path::new("/studies/t");
    let p = plan(&s, BASE, out, &[]).unwrap();
    let names: Vec<(String, u64)> = p.runs.iter().map(|r| (r.arm.clone(), r.seed)).collect();
    let want: Vec<(String, u64)> = [0, 1]
        .into_iter()
        .flat_map(|seed| ["il", "rl", "rl_nokl", "dagger"].map(|a| (a.to_string(), seed)))
        .collect();
    assert_eq!(names, want, "the IL-only arm is the shared run itself");
    assert_eq!(
        p.dirs[&("il_only".to_string(), 1)],
        out.join("il/seed_1"),
        "its results are the shared IL run's"
    );
    for r in &p.runs {
        let cfg = run_contract::RunConfig::from_toml(&r.config, "planned").unwrap();
        assert_eq!(cfg.run.seed, r.seed);
        assert_eq!(cfg.run.name, format!("t-{}-s{}", r.arm, r.seed));
        match r.arm.as_str() {
            "il" => {
                assert!(cfg.il.is_some() && cfg.rl.is_none() && cfg.dagger.is_none());
                assert!(
                    cfg.eval.is_some(),
                    "the IL run is evaluated like the others"
                );
                assert_eq!(r.from_il, None);
            }
            arm => {
                assert!(cfg.il.is_none(), "{arm} trains no IL of its own");
                let start = out.join(format!("il/seed_{}", r.seed));
                assert_eq!(r.from_il.as_deref(), Some(start.as_path()));
                let init = (cfg.rl.as_ref().and_then(|x| x.init_checkpoint.clone()))
                    .or(cfg.dagger.as_ref().and_then(|x| x.init_checkpoint.clone()));
                assert_eq!(init, Some(start.join("checkpoints/step_000040")), "{arm}");
            }
        }
        if r.arm == "rl_nokl" {
            let g = &cfg.rl.as_ref().unwrap().grpo;
            assert_eq!(
                (g.lr, g.kl_coef),
                (1e-4, 0.0),
                "overlay and removal applied"
            );
        }
        if r.arm == "dagger" {
            assert!(cfg.rl.is_none());
            assert_eq!(cfg.dagger.as_ref().unwrap().rounds, 2);
        }
    }
    // An arm whose overlay makes an invalid run config is refused before anything runs.
    let bad = STUDY.replace("rounds = 2", "rounds = 0");
    let err = plan(&study(&bad).unwrap(), BASE, out, &[])
        .unwrap_err()
        .to_string();
    assert!(err.contains("dagger.rounds"), "{err}");
}

#[test]
fn run_status_reads_the_marker_and_refuses_a_changed_config() {
    let tmp = tempfile::tempdir().unwrap();
    let run = PlannedRun {
        arm: "a".into(),
        seed: 3,
        dir: tmp.path().join("a/seed_3"),
        config: "x = 1\n".into(),
        from_il: None,
    };
    assert_eq!(run.status().unwrap(), RunStatus::Fresh);
    std::fs::create_dir_all(&run.dir).unwrap();
    std::fs::write(run.dir.join("config.toml"), "resolved").unwrap();
    assert_eq!(run.status().unwrap(), RunStatus::Interrupted);
    let marker = DoneMarker {
        arm: "a".into(),
        seed: 3,
        config_sha256: config_digest(&run.config),
        seconds: 1.0,
    };
    std::fs::write(
        run.dir.join(DONE_FILE),
        serde_json::to_string(&marker).unwrap(),
    )
    .unwrap();
    assert_eq!(run.status().unwrap(), RunStatus::Done);
    let changed = PlannedRun {
        config: "x = 2\n".into(),
        ..run
    };
    let err = changed.status().unwrap_err().to_string();
    assert!(err.contains("another config"), "{err}");
}

#[test]
fn cells_are_means_with_standard_errors_across_seeds() {
    let c = Cell::of(&[0.1, 0.2, 0.3]);
    assert!((c.mean - 0.2).abs() < 1e-12);
    assert!((c.se - 0.1 / 3f64.sqrt()).abs() < 1e-12);
    assert!(Cell::of(&[0.4]).se.is_nan(), "one seed has no spread");
}

#[test]
fn overrides_set_keys_where_their_table_exists_and_must_apply_somewhere() {
    let s = study(STUDY).unwrap();
    let out = Path::new("/studies/t");
    let sets: Vec<Override> = [
        "rl.iterations=7",
        "dagger.beta = 0.25",
        "il.val_split=train",
    ]
    .iter()
    .map(|t| t.parse().unwrap())
    .collect();
    assert_eq!(sets[1].value, toml::Value::Float(0.25));
    assert_eq!(
        sets[2].value,
        toml::Value::String("train".into()),
        "a bare word"
    );
    let p = plan(&s, BASE, out, &sets).unwrap();
    for r in &p.runs {
        let cfg = run_contract::RunConfig::from_toml(&r.config, "planned").unwrap();
        if let Some(rl) = &cfg.rl {
            assert_eq!(rl.iterations, 7);
        }
        if let Some(d) = &cfg.dagger {
            assert_eq!(d.beta, 0.25);
        }
        assert!(
            cfg.dagger.is_none() || cfg.rl.is_none(),
            "no section is created"
        );
        if let Some(il) = &cfg.il {
            assert_eq!(il.val_split, "train");
        }
    }
    let typo: Override = "rl.grpo.nope.deeper=1".parse().unwrap();
    let err = plan(&s, BASE, out, &[typo]).unwrap_err().to_string();
    assert!(err.contains("no run of the study"), "{err}");
    assert!("noequals".parse::<Override>().is_err());
}

#[test]
fn costs_are_compared_with_the_reference_seed_by_seed() {
    let c = relative_change(&[Some(11.0), Some(30.0)], &[Some(10.0), Some(20.0)]).unwrap();
    assert!((c.mean - 30.0).abs() < 1e-9, "+10 % and +50 %: {c:?}");
    assert!((c.se - 20.0).abs() < 1e-9, "sd 28.3 over two seeds: {c:?}");
    assert_eq!(
        relative_change(&[Some(1.0), None], &[Some(1.0), Some(1.0)]),
        None
    );
    assert_eq!(
        relative_change(&[Some(1.0)], &[Some(0.0)]),
        None,
        "no reference time"
    );

    let arm = |name: &str, rollout: f64, vs: Option<Cell>| ArmResult {
        arm: name.into(),
        label: format!("{name} label"),
        post: true,
        paper: None,
        splits: Vec::new(),
        rl_rollout_s: Some(Cell::of(&[rollout, rollout])),
        rl_update_s: Some(Cell::of(&[1.0, 1.0])),
        rl_iteration_s: Some(Cell::of(&[rollout + 1.0, rollout + 1.0])),
        rollout_vs_reference: vs,
        iteration_vs_reference: vs,
        early_stopped: Some(Cell::of(&[0.1, 0.1])),
        post_env_steps: Some(Cell::of(&[100.0, 100.0])),
        runs: Default::default(),
    };
    let result = StudyResult {
        name: "costs".into(),
        description: String::new(),
        reference: "on".into(),
        seeds: vec![0, 1],
        arms: vec![
            arm("on", 2.0, None),
            arm("off", 2.2, Some(Cell::of(&[10.0, 10.0]))),
        ],
        overrides: Vec::new(),
    };
    let md = markdown(&result);
    for want in [
        "| arm | env steps of rollouts | rollout s / RL iteration | rollout vs on label |",
        "| on label | 100 ± 0 | 2.00 ± 0.00 | (reference) | 1.00 ± 0.00 | 3.00 ± 0.00 | (reference) | 10.0 ± 0.0 % |",
        "| off label | 100 ± 0 | 2.20 ± 0.00 | +10.0 ± 0.0 % | 1.00 ± 0.00 | 3.20 ± 0.00 | +10.0 ± 0.0 % | 10.0 ± 0.0 % |",
    ] {
        assert!(md.contains(want), "{want:?} not in\n{md}");
    }
}
