//! Runs the built `learner` binary's `checkpoint` subcommands on small checkpoints: list,
//! inspect, verify (good and corrupted), export (re-read with the `safetensors` crate) and diff.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};

use burn::tensor::Device;
use learner::checkpoint::{Checkpoint, MODEL_FILE, RunState, Stage};
use policy::{Policy, PolicyConfig};
use safetensors::SafeTensors;

fn tiny_config() -> PolicyConfig {
    PolicyConfig {
        d_model: 32,
        n_heads: 2,
        n_layers: 2,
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

fn state(step: u64, stage: Stage, loss: f64) -> RunState {
    RunState {
        step,
        stage,
        schema_version: 3,
        metrics: BTreeMap::from([("loss".to_owned(), loss), ("spl".to_owned(), 0.5)]),
        ..RunState::default()
    }
}

fn learner(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(args)
        .output()
        .expect("run learner")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn checkpoint_subcommands() {
    let run = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let config = tiny_config();
    let p1 = Policy::new(&config, &device).unwrap();
    let p2 = Policy::new(&config, &device).unwrap();
    let (d1, _) =
        Checkpoint::save_step(run.path(), &p1, None, &state(100, Stage::Il, 1.5)).unwrap();
    let (d2, m2) =
        Checkpoint::save_step(run.path(), &p2, None, &state(200, Stage::Rl, 0.75)).unwrap();

    // list
    let o = learner(&["checkpoint", "list", s(run.path())]);
    assert!(o.status.success(), "{o:?}");
    let out = stdout(&o);
    let lines: Vec<&str> = out.lines().collect();
    let l1 = lines.iter().find(|l| l.contains("step_000100")).unwrap();
    let l2 = lines.iter().find(|l| l.contains("step_000200")).unwrap();
    assert!(
        l1.contains("100") && l1.contains(" il ") && l1.contains("loss=1.5000"),
        "{l1}"
    );
    assert!(
        l2.starts_with('*') && l2.contains(" rl ") && l2.contains("loss=0.7500"),
        "{l2}"
    );
    assert!(l1.contains("KiB"), "{l1}");
    assert!(out.contains(&format!("latest: {}", d2.display())), "{out}");

    // inspect
    let o = learner(&["checkpoint", "inspect", s(&d2)]);
    assert!(o.status.success(), "{o:?}");
    let out = stdout(&o);
    for want in [
        "step:           200",
        "stage:          rl",
        "schema version: 3",
        "d_model = 32",
        "n_layers = 2",
        "blocks.1",
        "encoder",
        "loss",
        "0.75",
    ] {
        assert!(out.contains(want), "missing {want:?} in\n{out}");
    }
    let total = p2.parameter_counts().iter().map(|(_, n)| n).sum::<usize>();
    assert!(out.contains(&total.to_string()), "{out}");

    // verify: good, then corrupted
    let o = learner(&["checkpoint", "verify", s(&d1)]);
    assert!(o.status.success(), "{o:?}");
    assert!(stdout(&o).contains("OK"));
    let model = d1.join(MODEL_FILE);
    let mut bytes = std::fs::read(&model).unwrap();
    let at = bytes.len() - 5;
    bytes[at] ^= 1;
    std::fs::write(&model, &bytes).unwrap();
    let o = learner(&["checkpoint", "verify", s(&d1)]);
    assert!(!o.status.success(), "{o:?}");
    let out = stdout(&o);
    assert!(
        out.contains("BAD  model.safetensors") && out.contains("FAILED"),
        "{out}"
    );

    // export, re-read with the safetensors crate
    let out_file = run.path().join("export/model.safetensors");
    let o = learner(&["checkpoint", "export", s(&d2), "--out", s(&out_file)]);
    assert!(o.status.success(), "{o:?}");
    let bytes = std::fs::read(&out_file).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.len(), m2.model_shape.len());
    for p in &m2.model_shape {
        let t = st.tensor(&p.name).unwrap();
        assert_eq!(t.shape(), p.shape.as_slice(), "{}", p.name);
        assert_eq!(t.dtype().to_string(), p.dtype);
    }
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().as_ref().unwrap();
    let embedded: PolicyConfig = serde_json::from_str(&meta["policy_config"]).unwrap();
    assert_eq!(embedded, config);
    assert_eq!(meta["step"], "200");
    assert_eq!(meta["stage"], "rl");
    // Exporting a corrupted checkpoint is refused, naming the file.
    let o = learner(&["checkpoint", "export", s(&d1), "--out", s(&out_file)]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("model.safetensors"));

    // diff
    let (d3, _) =
        Checkpoint::save_step(run.path(), &p1, None, &state(300, Stage::Rl, 0.5)).unwrap();
    let o = learner(&["checkpoint", "diff", s(&d2), s(&d3)]);
    assert!(o.status.success(), "{o:?}");
    let out = stdout(&o);
    for want in [
        "step: 200 -> 300",
        "blocks.0.qkv.weight",
        "head.weight",
        "loss",
        "0.75 -> 0.5 -0.25",
    ] {
        assert!(out.contains(want), "missing {want:?} in\n{out}");
    }
    assert!(out.contains("config:\n  identical"), "{out}");

    // verify: an edited meta.json (still valid JSON) fails too
    let meta = d3.join("meta.json");
    let text = std::fs::read_to_string(&meta).unwrap();
    std::fs::write(&meta, text.replacen("\"step\": 300", "\"step\": 301", 1)).unwrap();
    let o = learner(&["checkpoint", "verify", s(&d3)]);
    assert!(!o.status.success(), "{o:?}");
    let out = stdout(&o);
    assert!(
        out.contains("BAD  meta.json") && out.contains("sha256"),
        "{out}"
    );
}
