//! Checkpoint tests: save → load gives identical log-probs, optimiser state round-trips,
//! truncated, bit-flipped, newer-format and wrong-shape checkpoints are refused, and a crash
//! mid-save leaves no visible partial checkpoint; averaging is the per-parameter mean.

use std::fs::File;

use super::meta::rfc3339;
use super::*;
use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use policy::Sequence;
use policy::actions::{END_OF_TURN, FORWARD_25, LEFT_30, STOP};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn tiny_config() -> PolicyConfig {
    PolicyConfig {
        d_model: 32,
        n_heads: 2,
        n_layers: 1,
        d_ff: 64,
        visual_tokens: 2,
        image_size: 16,
        encoder_channels: vec![8, 8],
        vocab_size: 20,
        max_instruction_len: 6,
        max_seq_len: 64,
        ..PolicyConfig::default()
    }
}

fn run_state(step: u64) -> RunState {
    RunState {
        step,
        epoch: 3,
        iteration: 7,
        stage: Stage::Rl,
        rng_state: vec![0xdead_beef, 42, u64::MAX],
        schema_version: 5,
        policy_version: 9,
        next_task: 1234,
        metrics: BTreeMap::from([("loss".to_owned(), 0.25), ("success".to_owned(), 0.5)]),
    }
}

/// A random batch: frames and one multi-turn sequence over them.
fn batch(config: &PolicyConfig, seed: u64) -> (Vec<Vec<u8>>, Vec<Sequence>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let frames: Vec<Vec<u8>> = (0..3)
        .map(|_| (0..config.frame_bytes()).map(|_| rng.random()).collect())
        .collect();
    let seq = Sequence::multi_turn(
        &[3, 9, 4, 1],
        &[0, 1, 2],
        &[
            vec![FORWARD_25, LEFT_30, END_OF_TURN],
            vec![FORWARD_25, END_OF_TURN],
            vec![STOP],
        ],
    );
    (frames, vec![seq])
}

fn log_probs(policy: &Policy, frames: &[Vec<u8>], seqs: &[Sequence]) -> Vec<Vec<f32>> {
    let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
    policy
        .forward_sequence(seqs, &refs)
        .unwrap()
        .per_sequence_log_probs(1.0)
}

fn weights(policy: &Policy) -> Vec<(String, Vec<f32>)> {
    collect_tensors(policy)
        .into_iter()
        .map(|t| (t.path, t.data.convert::<f32>().try_to_vec::<f32>().unwrap()))
        .collect()
}

fn err_text(r: Result<(Policy, Option<OptimizerState>, Meta)>) -> String {
    match r {
        Ok(_) => panic!("load should have failed"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn save_load_gives_identical_log_probs_and_meta() {
    let config = tiny_config();
    let device = Device::flex();
    let policy = Policy::new(&config, &device).unwrap();
    let (frames, seqs) = batch(&config, 1);
    let before = log_probs(&policy, &frames, &seqs);
    let run = tempfile::tempdir().unwrap();
    let mut state = run_state(500);
    state.metrics.insert("diverged".to_owned(), f64::NAN);
    let (dir, saved) = Checkpoint::save_step(run.path(), &policy, None, &state).unwrap();
    assert!(dir.ends_with("checkpoints/step_000500"));
    assert!(!saved.has_optimizer());

    let (loaded, optim, meta) = Checkpoint::load(&dir, &device).unwrap();
    assert!(optim.is_none());
    assert_eq!(log_probs(&loaded, &frames, &seqs), before);
    assert_eq!(loaded.config(), &config);
    assert_eq!(meta.config, config);
    assert_eq!(meta.format_version, FORMAT_VERSION);
    assert_eq!(meta.run.step, 500);
    assert_eq!(meta.run.stage, Stage::Rl);
    assert_eq!(meta.run.rng_state, state.rng_state);
    assert_eq!(meta.run.schema_version, 5);
    assert_eq!(meta.run.metrics["loss"], 0.25);
    assert!(meta.run.metrics["diverged"].is_nan());
    assert_eq!(meta.model_shape, model_shape(&policy));
    assert_eq!(meta.model_shape_hash, shape_hash(&meta.model_shape));
    assert!(meta.created_at.ends_with('Z') && meta.created_at.len() == 20);
    assert_eq!(
        Checkpoint::latest(run.path()).unwrap().as_deref(),
        Some(dir.as_path())
    );
    // Tensor names are module paths.
    let names: Vec<&str> = meta.model_shape.iter().map(|p| p.name.as_str()).collect();
    for want in ["encoder.convs.0.weight", "blocks.0.qkv.weight", "head.bias"] {
        assert!(names.contains(&want), "{want} not in {names:?}");
    }
    let (latest, resumed, _, _) = Checkpoint::load_latest(run.path(), &device)
        .unwrap()
        .unwrap();
    assert_eq!(latest, dir);
    assert_eq!(log_probs(&resumed, &frames, &seqs), before);
    let empty = tempfile::tempdir().unwrap();
    assert!(
        Checkpoint::load_latest(empty.path(), &device)
            .unwrap()
            .is_none()
    );
    assert_eq!(meta.run.policy_version, 9);
    assert_eq!(meta.run.next_task, 1234);
    // Loading on the autodiff device works too.
    let (ad, _, _) = Checkpoint::load(&dir, &device.clone().autodiff()).unwrap();
    assert_eq!(log_probs(&ad.valid(), &frames, &seqs), before);
}

/// One AdamW step on the batch's negative log-likelihood.
fn train_step(
    policy: Policy,
    optim: &mut ModuleOptimizer,
    frames: &[Vec<u8>],
    seqs: &[Sequence],
) -> Policy {
    let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
    let out = policy.forward_sequence(seqs, &refs).unwrap();
    let loss = out.target_log_probs(1.0).sum().neg();
    let grads = GradientsParams::from_grads(loss.backward(), &policy);
    optim.step(1e-2, policy, grads)
}

#[test]
fn optimizer_state_round_trips() {
    let config = tiny_config();
    let device = Device::flex().autodiff();
    let (frames, seqs) = batch(&config, 2);
    let mut policy = Policy::new(&config, &device).unwrap();
    let mut optim = AdamWConfig::new().init();
    for _ in 0..2 {
        policy = train_step(policy, &mut optim, &frames, &seqs);
    }
    let run = tempfile::tempdir().unwrap();
    let (dir, meta) =
        Checkpoint::save_step(run.path(), &policy, Some(&optim), &run_state(2)).unwrap();
    assert!(meta.has_optimizer());
    let continued = train_step(policy, &mut optim, &frames, &seqs);

    let (loaded, state, _) = Checkpoint::load(&dir, &device).unwrap();
    let mut resumed_optim = state
        .expect("optimizer state saved")
        .apply(AdamWConfig::new().init());
    let resumed = train_step(loaded, &mut resumed_optim, &frames, &seqs);
    assert_eq!(weights(&continued), weights(&resumed));

    // Without the state the step differs, so the comparison above means something.
    let (loaded, _, _) = Checkpoint::load(&dir, &device).unwrap();
    let fresh = train_step(loaded, &mut AdamWConfig::new().init(), &frames, &seqs);
    assert_ne!(weights(&continued), weights(&fresh));
}

/// A tiny policy after one AdamW step on batch `seed`, with its optimiser.
fn trained(seed: u64) -> (Policy, ModuleOptimizer) {
    let config = tiny_config();
    let device = Device::flex().autodiff();
    let (frames, seqs) = batch(&config, seed);
    let mut optim = AdamWConfig::new().init();
    let policy = train_step(
        Policy::new(&config, &device).unwrap(),
        &mut optim,
        &frames,
        &seqs,
    );
    (policy, optim)
}

#[test]
fn a_meta_listing_a_path_outside_the_checkpoint_is_refused() {
    let (_run, dir) = saved_checkpoint();
    let path = dir.join(META_FILE);
    let mut meta = Checkpoint::read_meta(&dir).unwrap();
    for name in ["../../escape", "/etc/passwd", "a/b", ".."] {
        let mut crafted = meta.clone();
        crafted.files.insert(
            name.to_owned(),
            FileDigest {
                sha256: "0".repeat(64),
                bytes: 1,
            },
        );
        // A valid self-hash, as anyone can compute one.
        crafted.meta_sha256 = super::meta::PLACEHOLDER_HASH.to_owned();
        fs::write(&path, super::meta::encode(&mut crafted).unwrap()).unwrap();
        let e = Checkpoint::read_meta(&dir).unwrap_err().to_string();
        assert!(e.contains("not a plain file name"), "{name}: {e}");
    }
    meta.meta_sha256 = super::meta::PLACEHOLDER_HASH.to_owned();
    fs::write(&path, super::meta::encode(&mut meta).unwrap()).unwrap();
    Checkpoint::read_meta(&dir).expect("the untouched meta reads");
}

fn saved_checkpoint() -> (tempfile::TempDir, PathBuf) {
    let (policy, optim) = trained(3);
    let run = tempfile::tempdir().unwrap();
    let (dir, _) =
        Checkpoint::save_step(run.path(), &policy, Some(&optim), &run_state(10)).unwrap();
    (run, dir)
}

#[test]
fn truncated_file_is_refused_with_its_name() {
    for file in [MODEL_FILE, OPTIMIZER_FILE, META_FILE] {
        let (_run, dir) = saved_checkpoint();
        let path = dir.join(file);
        let len = fs::metadata(&path).unwrap().len();
        File::options()
            .write(true)
            .open(&path)
            .unwrap()
            .set_len(len - 7)
            .unwrap();
        let msg = err_text(Checkpoint::load(&dir, &Device::flex()));
        assert!(msg.contains(file), "{file}: {msg}");
        let verified = Checkpoint::verify(&dir);
        if file == META_FILE {
            assert!(verified.unwrap_err().to_string().contains(META_FILE));
        } else {
            let v = verified.unwrap();
            assert!(!v.is_ok());
            let bad: Vec<&str> = v
                .files
                .iter()
                .filter(|(_, s)| *s != FileStatus::Ok)
                .map(|(n, _)| n.as_str())
                .collect();
            assert_eq!(bad, [file]);
        }
    }
}

#[test]
fn single_bit_flip_is_refused_with_its_name() {
    for file in [MODEL_FILE, OPTIMIZER_FILE, META_FILE] {
        let (_run, dir) = saved_checkpoint();
        let path = dir.join(file);
        let mut bytes = fs::read(&path).unwrap();
        // In meta.json flip a bit of a metric digit so the JSON stays valid.
        let at = if file == META_FILE {
            let text = String::from_utf8(bytes.clone()).unwrap();
            text.find("\"loss\": 0.25").unwrap() + "\"loss\": 0.2".len()
        } else {
            bytes.len() * 2 / 3
        };
        bytes[at] ^= 0x04;
        fs::write(&path, &bytes).unwrap();
        let msg = err_text(Checkpoint::load(&dir, &Device::flex()));
        assert!(
            msg.contains(file) && msg.contains("sha256"),
            "{file}: {msg}"
        );
    }
}

#[test]
fn different_model_shape_is_refused_naming_both_shapes() {
    let (_run, dir) = saved_checkpoint();
    let wider = PolicyConfig {
        d_model: 64,
        ..tiny_config()
    };
    let msg = err_text(Checkpoint::load_with_config(&dir, &wider, &Device::flex()));
    assert!(
        msg.contains("blocks.0.qkv.weight: checkpoint [32, 96] vs model [64, 192]"),
        "{msg}"
    );
    assert!(msg.contains("d_model: checkpoint 32 vs model 64"), "{msg}");
    let deeper = PolicyConfig {
        n_layers: 2,
        ..tiny_config()
    };
    let msg = err_text(Checkpoint::load_with_config(&dir, &deeper, &Device::flex()));
    assert!(
        msg.contains("blocks.1.qkv.weight: checkpoint absent vs model [32, 96]"),
        "{msg}"
    );
    // A config that differs only in shape-free fields loads, with the caller's config.
    let frozen = PolicyConfig {
        freeze_encoder: true,
        ..tiny_config()
    };
    let (policy, _, meta) = Checkpoint::load_with_config(&dir, &frozen, &Device::flex()).unwrap();
    assert!(policy.config().freeze_encoder);
    assert!(!meta.config.freeze_encoder);
}

#[test]
fn newer_format_is_refused() {
    let (_run, dir) = saved_checkpoint();
    let path = dir.join(META_FILE);
    let text = fs::read_to_string(&path).unwrap();
    let text = text.replacen(
        &format!("\"format_version\": {FORMAT_VERSION}"),
        "\"format_version\": 99",
        1,
    );
    fs::write(&path, text).unwrap();
    let msg = err_text(Checkpoint::load(&dir, &Device::flex()));
    assert!(msg.contains("format version 99 is newer"), "{msg}");
}

#[test]
fn crash_mid_save_leaves_no_partial_checkpoint() {
    let config = tiny_config();
    let device = Device::flex();
    let policy = Policy::new(&config, &device).unwrap();
    let run = tempfile::tempdir().unwrap();
    let (first, _) = Checkpoint::save_step(run.path(), &policy, None, &run_state(1)).unwrap();
    let ckpts = run.path().join(CHECKPOINTS_DIR);
    for (step, crash) in [(2, CrashPoint::AfterModel), (3, CrashPoint::BeforeRename)] {
        let target = Checkpoint::step_dir(run.path(), step);
        let r = Checkpoint::save_inner(&target, &policy, None, &run_state(step), Some(crash), true);
        assert!(r.is_err());
        assert!(!target.exists(), "{crash:?}: partial checkpoint visible");
        assert_eq!(
            Checkpoint::latest(run.path()).unwrap().as_deref(),
            Some(first.as_path())
        );
        let listed: Vec<u64> = Checkpoint::list(run.path())
            .unwrap()
            .iter()
            .map(|e| e.meta.as_ref().unwrap().run.step)
            .collect();
        assert_eq!(listed, [1], "{crash:?}");
    }
    // The debris is hidden and, where incomplete, does not load.
    let debris: Vec<PathBuf> = fs::read_dir(&ckpts)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with(".tmp-step_000002")
        })
        .collect();
    assert_eq!(debris.len(), 1);
    assert!(Checkpoint::load(&debris[0], &device).is_err());

    // Renamed but `latest` not yet updated: the new checkpoint is complete, `latest` is old.
    let target = Checkpoint::step_dir(run.path(), 4);
    let r = Checkpoint::save_inner(
        &target,
        &policy,
        None,
        &run_state(4),
        Some(CrashPoint::BeforeLatest),
        true,
    );
    assert!(r.is_err());
    assert!(Checkpoint::load(&target, &device).is_ok());
    assert_eq!(
        Checkpoint::latest(run.path()).unwrap().as_deref(),
        Some(first.as_path())
    );

    // Saving over an existing checkpoint replaces it and moves `latest`.
    let other = Policy::new(&config, &device).unwrap();
    Checkpoint::save(&first, &other, None, &run_state(1)).unwrap();
    let (reloaded, _, _) = Checkpoint::load(&first, &device).unwrap();
    assert_eq!(weights(&reloaded), weights(&other));
    assert_eq!(
        Checkpoint::latest(run.path()).unwrap().as_deref(),
        Some(first.as_path())
    );
    let names: Vec<String> = Checkpoint::list(run.path())
        .unwrap()
        .into_iter()
        .map(|e| e.name)
        .collect();
    assert_eq!(names, ["step_000001", "step_000004"]);
}

#[test]
fn diff_reports_tensor_and_metric_changes() {
    let (run, dir) = saved_checkpoint();
    let (policy, optim, _) = Checkpoint::load(&dir, &Device::flex()).unwrap();
    assert!(optim.is_some());
    let same = Checkpoint::diff(&dir, &dir).unwrap();
    assert!(same.config.is_empty() && same.run.is_empty());
    assert!(same.tensors.iter().all(
        |t| matches!(t, TensorDiff::Values { l2, max_abs, .. } if *l2 == 0.0 && *max_abs == 0.0)
    ));
    let other = Policy::new(&tiny_config(), &Device::flex()).unwrap();
    let mut state = run_state(20);
    state.metrics.insert("loss".to_owned(), 0.125);
    let (dir2, _) = Checkpoint::save_step(run.path(), &other, None, &state).unwrap();
    let d = Checkpoint::diff(&dir, &dir2).unwrap();
    assert!(
        d.run
            .iter()
            .any(|(k, a, b)| k == "step" && a == "10" && b == "20")
    );
    assert!(
        d.tensors
            .iter()
            .any(|t| matches!(t, TensorDiff::Values { l2, .. } if *l2 > 0.0))
    );
    assert!(
        d.metrics
            .contains(&("loss".to_owned(), Some(0.25), Some(0.125)))
    );
    drop(policy);
}

#[test]
fn rfc3339_formats_known_instants() {
    assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
    assert_eq!(rfc3339(951_782_400), "2000-02-29T00:00:00Z");
    assert_eq!(rfc3339(1_700_000_000), "2023-11-14T22:13:20Z");
    assert_eq!(rfc3339(946_684_799), "1999-12-31T23:59:59Z");
    assert_eq!(rfc3339(1_797_463_141), "2026-12-16T23:19:01Z");
}

#[test]
fn each_stage_resumes_from_its_own_newest_checkpoint() {
    let (policy, optim) = trained(4);
    let run = tempfile::tempdir().unwrap();
    let none = Checkpoint::latest_of_stage(run.path(), Stage::Il).unwrap();
    assert!(none.is_none(), "no checkpoints directory yet");
    let il = |step| RunState {
        step,
        stage: Stage::Il,
        ..RunState::default()
    };
    Checkpoint::save_step(run.path(), &policy, Some(&optim), &il(20)).unwrap();
    Checkpoint::save_step(run.path(), &policy, Some(&optim), &il(10)).unwrap();
    let rl_dir = |it: u64| run.path().join(format!("checkpoints/rl_iter_{it:05}"));
    let rl = |it: u64| RunState {
        step: it,
        iteration: it,
        stage: Stage::Rl,
        ..RunState::default()
    };
    for it in [4, 2] {
        Checkpoint::save(&rl_dir(it), &policy, Some(&optim), &rl(it)).unwrap();
    }
    // Newer, but without optimiser state (a weight EMA, an average): nothing to resume from.
    let ema = run.path().join("checkpoints/rl_ema_00006");
    Checkpoint::save_detached(&ema, &policy, &rl(6)).unwrap();
    // `latest` names the last resumable one written; each stage still finds its newest.
    assert_eq!(Checkpoint::latest(run.path()).unwrap(), Some(rl_dir(2)));
    assert_eq!(
        Checkpoint::latest_of_stage(run.path(), Stage::Il).unwrap(),
        Some(Checkpoint::step_dir(run.path(), 20))
    );
    assert_eq!(
        Checkpoint::latest_of_stage(run.path(), Stage::Rl).unwrap(),
        Some(rl_dir(4))
    );
}

#[test]
fn average_is_the_per_parameter_mean_and_leaves_latest_alone() {
    let device = Device::flex();
    let run = tempfile::tempdir().unwrap();
    let a = Policy::new(&tiny_config(), &device).unwrap();
    let b = Policy::new(&tiny_config(), &device).unwrap();
    let (dir_a, _) = Checkpoint::save_step(run.path(), &a, None, &run_state(1)).unwrap();
    let (dir_b, _) = Checkpoint::save_step(run.path(), &b, None, &run_state(2)).unwrap();
    let out = run.path().join("checkpoints").join("avg");
    let meta = Checkpoint::average(&[dir_a.clone(), dir_b.clone()], &out, &device).unwrap();
    assert_eq!(meta.run.step, 2);
    assert_eq!(
        meta.run.metrics,
        BTreeMap::from([("averaged_checkpoints".to_owned(), 2.0)])
    );
    assert!(!meta.has_optimizer());
    assert_eq!(
        Checkpoint::latest(run.path()).unwrap().as_deref(),
        Some(dir_b.as_path())
    );
    let (mean, _, _) = Checkpoint::load(&out, &device).unwrap();
    let (wa, wb, wm) = (weights(&a), weights(&b), weights(&mean));
    assert_eq!(wm.len(), wa.len());
    let mut moved = 0.0f32;
    for (((name, x), (_, y)), (name_m, m)) in wa.iter().zip(&wb).zip(&wm) {
        assert_eq!(name, name_m);
        for ((x, y), m) in x.iter().zip(y).zip(m) {
            assert!((m - (x + y) / 2.0).abs() <= 1e-6, "{name}: {m} vs {x}, {y}");
            moved = moved.max((x - y).abs());
        }
    }
    assert!(
        moved > 0.0,
        "the two policies must differ for the test to mean anything"
    );
    // The mean of one checkpoint is that checkpoint, to the bit.
    let one = run.path().join("one");
    Checkpoint::average(std::slice::from_ref(&dir_a), &one, &device).unwrap();
    let d = Checkpoint::diff(&dir_a, &one).unwrap();
    assert!(
        d.tensors
            .iter()
            .all(|t| matches!(t, TensorDiff::Values { max_abs, .. } if *max_abs == 0.0))
    );
    // Another shape is refused, naming the checkpoint and both shapes; none is refused too.
    let wide_cfg = PolicyConfig {
        d_model: 64,
        ..tiny_config()
    };
    let wide = Policy::new(&wide_cfg, &device).unwrap();
    let wide_dir = run.path().join("wide");
    Checkpoint::save(&wide_dir, &wide, None, &run_state(3)).unwrap();
    let msg = Checkpoint::average(&[wide_dir, dir_b], &run.path().join("x"), &device)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("wide"), "{msg}");
    assert!(
        msg.contains("blocks.0.qkv.weight: checkpoint [64, 192] vs model [32, 96]"),
        "{msg}"
    );
    assert!(Checkpoint::average(&[], &run.path().join("y"), &device).is_err());
}

#[test]
fn non_finite_weights_are_never_saved_and_the_last_good_checkpoint_stays_latest() {
    let config = tiny_config();
    let device = Device::flex();
    let policy = Policy::new(&config, &device).unwrap();
    let run = tempfile::tempdir().unwrap();
    let (good, _) = Checkpoint::save_step(run.path(), &policy, None, &run_state(10)).unwrap();
    let mut w = float_weights(&policy);
    w[0].values[0] = f32::NAN;
    let nan = with_float_weights(policy, &w, run.path()).unwrap();
    let e = Checkpoint::save_step(run.path(), &nan, None, &run_state(20))
        .unwrap_err()
        .to_string();
    assert!(e.contains("not finite") && e.contains(&w[0].name), "{e}");
    assert!(!Checkpoint::step_dir(run.path(), 20).exists());
    assert_eq!(Checkpoint::latest(run.path()).unwrap(), Some(good));
    // Training's own guard names the place, the values and that checkpoint.
    let e = crate::il::ensure_finite("IL step 7", f64::NAN, 1.0, run.path())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("IL step 7") && e.contains("NaN") && e.contains("step_000010"),
        "{e}"
    );
    assert!(crate::il::ensure_finite("ok", 0.5, 2.0, run.path()).is_ok());
}
