//! The harness of the end-to-end tests: locating (or building) the real binaries, a private
//! run directory and iceoryx2 prefix/root per test so parallel test binaries never meet, a
//! CI-sized dataset written into the test's directory, and checks that nothing is left in
//! shared memory.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Once;

use simcore::datagen::{DatasetConfig, split_files};
use simcore::dataset::EpisodeDataset;
use simcore::metrics::MetricsConfig;
use simcore::source::SceneSource;

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
}

/// The directory holding `launch`, `learner` and `actor`, built first if missing.
pub fn bin_dir() -> PathBuf {
    static BUILD: Once = Once::new();
    // Test binaries live in target/<profile>/deps; the binaries one level up.
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>")
        .to_path_buf();
    BUILD.call_once(|| {
        if ["launch", "learner", "actor", "drive"]
            .iter()
            .all(|b| dir.join(b).exists())
        {
            return;
        }
        let profile = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let mut cmd = Command::new(env!("CARGO"));
        cmd.current_dir(workspace())
            .args(["build", "-p", "learner", "-p", "actor", "--bins"]);
        if profile == "release" {
            cmd.arg("--release");
        }
        let st = cmd.status().expect("running cargo build");
        assert!(st.success(), "building the binaries failed");
    });
    dir
}

/// One test's private world: a temporary directory with a dataset and configs, and a unique
/// iceoryx2 prefix and root.
pub struct Sandbox {
    /// The temporary directory (removed on drop).
    pub dir: tempfile::TempDir,
    /// iceoryx2 file prefix unique to this sandbox.
    pub iox_prefix: String,
}

impl Sandbox {
    /// A sandbox with the CI dataset config copied in (its output under the sandbox).
    pub fn new(name: &str) -> Self {
        let dir = tempfile::Builder::new()
            .prefix(&format!("avln-{name}-"))
            .tempdir()
            .expect("temp dir");
        let suffix: String = dir
            .path()
            .file_name()
            .unwrap()
            .to_string_lossy()
            .chars()
            .rev()
            .take(6)
            .collect();
        let iox_prefix = format!(
            "t{}_{}_",
            name.chars()
                .filter(|c| c.is_ascii_alphanumeric())
                .take(8)
                .collect::<String>(),
            suffix.replace(|c: char| !c.is_ascii_alphanumeric(), "x")
        );
        let sb = Self { dir, iox_prefix };
        let text = std::fs::read_to_string(workspace().join("configs/dataset_ci.toml"))
            .expect("configs/dataset_ci.toml");
        let mut value: toml::Table = toml::from_str(&text).expect("valid TOML");
        value.insert(
            "out_dir".into(),
            toml::Value::String(sb.path("data").display().to_string()),
        );
        std::fs::write(sb.path("dataset.toml"), toml::to_string(&value).unwrap()).unwrap();
        std::fs::create_dir_all(sb.iox_root()).unwrap();
        sb
    }

    /// A path inside the sandbox.
    pub fn path(&self, rel: &str) -> PathBuf {
        self.dir.path().join(rel)
    }

    /// The sandbox's iceoryx2 root.
    pub fn iox_root(&self) -> PathBuf {
        self.path("iox/")
    }

    /// Writes a run config: `body` with a `[dataset]` section pointing at the sandbox dataset.
    pub fn run_config(&self, body: &str) -> PathBuf {
        let text = format!(
            "{body}\n[dataset]\nconfig = {:?}\n",
            self.path("dataset.toml").display().to_string()
        );
        let p = self.path("run.toml");
        std::fs::write(&p, text).unwrap();
        p
    }

    /// `launch` in the sandbox with its iceoryx2 isolation, before the run's own arguments.
    fn launch_command(&self) -> Command {
        let mut c = Command::new(bin_dir().join("launch"));
        c.current_dir(self.dir.path())
            .arg("--iox-prefix")
            .arg(&self.iox_prefix)
            .arg("--iox-root")
            .arg(format!("{}/", self.iox_root().display()));
        c
    }

    /// The `meta.json` of the run's newest checkpoint (`run/checkpoints/latest`).
    pub fn latest_checkpoint_meta(&self) -> String {
        let latest = std::fs::read_to_string(self.path("run/checkpoints/latest")).unwrap();
        let meta = format!("run/checkpoints/{}/meta.json", latest.trim());
        std::fs::read_to_string(self.path(&meta)).unwrap()
    }

    /// The `launch` command for `config` with the sandbox's run directory and iceoryx2
    /// isolation.
    pub fn launch(&self, config: &Path) -> Command {
        let mut c = self.launch_command();
        c.arg("--config")
            .arg(config)
            .arg("--run-dir")
            .arg(self.path("run"));
        c
    }

    /// [`Sandbox::launch`] of `config` with `args` added, started in the background with its
    /// output captured (for tests that act on the run while it goes).
    pub fn spawn_launch(&self, config: &Path, args: &[&str]) -> std::process::Child {
        self.launch(config)
            .args(args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("starting launch")
    }

    /// `launch --resume` of the sandbox's run directory, with its iceoryx2 isolation.
    fn resume(&self) -> Command {
        let mut c = self.launch_command();
        c.arg("--resume").arg(self.path("run"));
        c
    }

    /// Launches `config` with the learner dying (exit 137) right after the checkpoint `hook`
    /// names (`N`: IL step N, `rl:N`: RL iteration N), and checks the run failed.
    pub fn launch_killed_after(&self, config: &Path, hook: &str) {
        let out = self
            .launch(config)
            .args(["--learner-exit-after-checkpoint", hook])
            .output()
            .unwrap();
        assert!(
            !out.status.success(),
            "the learner was meant to die\n{}",
            text(&out)
        );
    }

    /// Resumes the run and checks it succeeded and printed `marker`.
    pub fn resume_ok(&self, marker: &str) {
        let out = self.resume().output().unwrap();
        assert!(out.status.success(), "{}", text(&out));
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(stdout.contains(marker), "{}", text(&out));
    }

    /// Exports `run_dir`'s latest checkpoint into `<run_dir>-export` (`learner checkpoint
    /// export`), checks the manifest's file sizes, and, where PyTorch is installed, that
    /// `benches/torch_export.py` rebuilds the policy and reproduces the export's log-probs.
    pub fn export_and_check_in_torch(&self, run_dir: &str) {
        let export = self.path(&format!("{run_dir}-export"));
        let latest =
            std::fs::read_to_string(self.path(&format!("{run_dir}/checkpoints/latest"))).unwrap();
        let out = Command::new(bin_dir().join("learner"))
            .args(["checkpoint", "export"])
            .arg(self.path(&format!("{run_dir}/checkpoints/{}", latest.trim())))
            .arg("--out")
            .arg(&export)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", text(&out));
        let manifest: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(export.join("manifest.json")).unwrap())
                .unwrap();
        assert_eq!(manifest["format"], "activevln-policy-export");
        for file in ["model.safetensors", "vocab.json", "check_episode.json"] {
            let bytes = std::fs::metadata(export.join(file)).unwrap().len();
            assert_eq!(manifest["files"][file]["bytes"], bytes, "{file}");
        }
        let has_torch = Command::new("python3")
            .args(["-c", "import torch"])
            .output()
            .is_ok_and(|o| o.status.success());
        if !has_torch {
            println!(
                "PyTorch is not installed (pip install torch): the PyTorch loader is not checked"
            );
            return;
        }
        let out = Command::new("python3")
            .arg(workspace().join("benches/torch_export.py"))
            .arg(&export)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "PyTorch does not reproduce the log-probs: {}",
            text(&out)
        );
        println!("{}", String::from_utf8_lossy(&out.stdout));
    }

    /// The run's `episodes.jsonl`, parsed.
    pub fn episodes(&self) -> Vec<serde_json::Value> {
        let text = std::fs::read_to_string(self.path("run/episodes.jsonl")).unwrap_or_default();
        text.lines()
            .map(|l| serde_json::from_str(l).expect("valid JSON line"))
            .collect()
    }

    /// Shared-memory files left with this sandbox's prefix.
    pub fn stale_shm(&self) -> Vec<String> {
        std::fs::read_dir("/dev/shm")
            .map(|rd| {
                rd.flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.starts_with(&self.iox_prefix))
                    .collect()
            })
            .unwrap_or_default()
    }
}

/// stdout and stderr of a finished command, for assertion messages.
pub fn text(out: &Output) -> String {
    format!(
        "status {}\n--- stdout\n{}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// A policy small enough for end-to-end runs of a few seconds (a `[policy]` section).
pub const TINY_POLICY: &str = "[policy]
max_instruction_len = 96
d_model = 48
n_layers = 1
d_ff = 96
encoder_channels = [8, 8, 8, 8]
";

/// Asserts, through `learner checkpoint diff`, that two checkpoints hold the same weights
/// tensor by tensor (their files' bytes may differ: safetensors writes its header map in hash
/// order).
pub fn assert_same_weights(a: &Path, b: &Path) {
    let diff = Command::new(bin_dir().join("learner"))
        .args(["checkpoint", "diff"])
        .arg(a)
        .arg(b)
        .output()
        .unwrap();
    assert!(diff.status.success(), "{}", text(&diff));
    let report = String::from_utf8_lossy(&diff.stdout).into_owned();
    let rows: Vec<&str> = report
        .lines()
        .skip_while(|l| !l.starts_with("tensors:"))
        .skip(2)
        .take_while(|l| l.starts_with("  "))
        .collect();
    assert!(rows.len() > 10, "{report}");
    for row in rows {
        let max_diff: f64 = row.split_whitespace().nth(2).unwrap().parse().unwrap();
        assert_eq!(max_diff, 0.0, "weights differ: {row}\n{report}");
    }
}

/// `configs/<name>` without its `[dataset]` section (a sandbox's run config supplies its own).
pub fn ci_config(name: &str) -> String {
    let path = workspace().join("configs").join(name);
    let full = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    full.replace("[dataset]\nconfig = \"configs/dataset_ci.toml\"\n", "")
}

/// The training losses of a run's IL log (`run/il_log.jsonl`, its `train` lines), in order.
pub fn il_losses(sb: &Sandbox) -> Vec<f64> {
    jsonl(&sb.path("run/il_log.jsonl"))
        .into_iter()
        .filter(|v| v["kind"] == "train")
        .map(|v| v["loss"].as_f64().expect("a train line has a loss"))
        .collect()
}

/// The lines of a JSONL file in the sandbox, parsed.
pub fn jsonl(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Fifty expert episodes of the CI train split on 2 actors.
pub const COLLECT_50: &str = "[run]\nname = \"e2e\"\nactors = 2\n[collect]\npolicy = \"expert\"\nsplit = \"train\"\nepisodes = 50\n";

/// Every one of the 50 episodes of [`COLLECT_50`] arrives exactly once and its metrics equal running the same
/// episode in-process.
pub fn check_fifty(sb: &Sandbox) {
    let eps = sb.episodes();
    let tasks: BTreeSet<u64> = eps.iter().map(|e| e["task_id"].as_u64().unwrap()).collect();
    assert_eq!(eps.len(), 50, "one line per episode");
    assert_eq!(tasks, (1..=50).collect(), "each task exactly once");
    let dcfg = DatasetConfig::load(&sb.path("dataset.toml")).unwrap();
    let (ep_path, gt_path) = split_files(&dcfg.out_dir, "train");
    let ds = EpisodeDataset::read(&ep_path).unwrap();
    let gt = simcore::dataset::read_gt(&gt_path).unwrap();
    let first: Vec<_> = ds.episodes.iter().take(50).cloned().collect();
    let worlds =
        simcore::evaluate::load_worlds(&first, &SceneSource::default(), &dcfg.navmesh).unwrap();
    let sub = EpisodeDataset {
        episodes: first.clone(),
        instruction_vocab: ds.instruction_vocab.clone(),
    };
    let preds = simcore::evaluate::expert_predictions(&sub, &worlds, &dcfg.motion, &dcfg.expert);
    for e in &eps {
        let id = e["episode_id"].as_str().unwrap();
        let episode = first.iter().find(|x| x.episode_id == id).unwrap();
        let m = simcore::evaluate::score_episode(
            &worlds[&episode.scene_id],
            episode,
            &gt[id],
            &preds[id],
            MetricsConfig::default(),
        );
        let close = |field: &str, want: f64| {
            let got = e[field].as_f64().unwrap();
            assert!(
                (got - want).abs() < 1e-4,
                "episode {id} {field}: actor {got}, in-process {want}"
            );
        };
        close("distance_to_goal", m.distance_to_goal);
        close("spl", m.spl);
        close("ndtw", m.ndtw);
        close("path_length", m.path_length);
        assert_eq!(
            e["success"].as_bool().unwrap(),
            m.success > 0.5,
            "episode {id} success"
        );
        assert_eq!(
            e["steps"].as_u64().unwrap(),
            m.steps_taken as u64,
            "episode {id} steps"
        );
    }
}

/// The learner of the run `launch` (process `launch_pid`) started: its child whose command
/// line is `learner run …`.
pub fn learner_pid(launch_pid: u32) -> Option<u32> {
    std::fs::read_dir("/proc")
        .ok()?
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .find(|pid| {
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
            let ppid = stat.rsplit(") ").next().and_then(|r| r.split(' ').nth(1));
            let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            let cmd = String::from_utf8_lossy(&cmd);
            ppid == Some(&launch_pid.to_string()) && cmd.contains("learner") && cmd.contains("run")
        })
}

/// Every record of a run once: in each JSON-lines file under `run_dir` (subfolders included),
/// no line repeats and no `task_id` appears twice (each task's episode is recorded once, a
/// resume included). Returns how many files and lines it checked.
pub fn assert_records_once(run_dir: &Path) -> (usize, usize) {
    fn files(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                files(&p, out);
            } else if p.extension().is_some_and(|x| x == "jsonl") {
                out.push(p);
            }
        }
    }
    let mut all = Vec::new();
    files(run_dir, &mut all);
    let mut lines_checked = 0;
    for path in &all {
        let text = std::fs::read_to_string(path).unwrap();
        let mut seen_lines = BTreeSet::new();
        let mut seen_tasks = BTreeSet::new();
        for line in text.lines().filter(|l| !l.trim().is_empty()) {
            lines_checked += 1;
            assert!(
                seen_lines.insert(line.to_string()),
                "{} holds a line twice: {line}",
                path.display()
            );
            let v: serde_json::Value = serde_json::from_str(line).unwrap_or_else(|e| {
                panic!("{}: a torn or invalid line ({e}): {line}", path.display())
            });
            if let Some(t) = v.get("task_id").and_then(|t| t.as_u64()) {
                assert!(
                    seen_tasks.insert(t),
                    "{} records task {t} twice",
                    path.display()
                );
            }
        }
    }
    (all.len(), lines_checked)
}

/// Sends `signal` (`-9`, `-STOP`, …) to process `pid` with `kill`.
pub fn signal(pid: u32, signal: &str) {
    let status = Command::new("kill")
        .args([signal, &pid.to_string()])
        .status()
        .expect("running kill");
    assert!(status.success(), "kill {signal} {pid} failed");
}
