//! `launch`: starts a run. It loads and validates the config (every problem listed), makes
//! sure the dataset exists (generating it once), creates the run directory with the resolved
//! config, starts the learner and N actors, shows their progress, forwards Ctrl-C, restarts a
//! crashed actor (the learner re-issues its in-flight tasks), refuses to restart one that
//! failed its schema check, reaps every child, and removes the run's shared memory at the end.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use run_contract::config::{RunConfig, TransportChoice};
use run_contract::process::{EXIT_BAD_SETUP, EXIT_SCHEMA_MISMATCH, ProcessArgs};

#[derive(Parser)]
#[command(
    name = "launch",
    version,
    about = "Start an activevln-rs run: the learner and N actors",
    after_help = run_contract::process::RUN_EXIT_CODES
)]
struct Args {
    /// Run config (TOML).
    #[arg(long, default_value = "configs/quickstart.toml")]
    config: PathBuf,
    /// Run directory (default `<runs_dir>/<name>-<timestamp>`).
    #[arg(long, conflicts_with = "resume")]
    run_dir: Option<PathBuf>,
    /// Resume an interrupted run: its own resolved config, its directory, and IL from its
    /// latest checkpoint (the remaining steps are those the uninterrupted run would take).
    #[arg(long, conflicts_with = "config")]
    resume: Option<PathBuf>,
    /// Override `run.actors`.
    #[arg(long)]
    actors: Option<u32>,
    /// Set a config key, e.g. `--set il.steps=200 --set run.seed=3` (dotted key, TOML value;
    /// missing tables are created). Repeatable; applied before `--actors`/`--transport`, and
    /// the run directory's config.toml records the result. Not with `--resume`, which continues
    /// the run's own config.
    #[arg(long = "set", value_name = "KEY=VALUE", conflicts_with = "resume")]
    set: Vec<learner::overrides::Override>,
    /// Override `run.transport` (iceoryx2 or http).
    #[arg(long)]
    transport: Option<String>,
    /// iceoryx2 file prefix (default: unique per run, so runs and test suites never meet).
    #[arg(long)]
    iox_prefix: Option<String>,
    /// iceoryx2 root directory (absolute; this user's only: created 0700, refused when another
    /// user could write in it)
    #[arg(long, default_value_os_t = transport::default_iox_root())]
    iox_root: PathBuf,
    /// Testing hook: start the learner announcing this schema layout version.
    #[arg(long, hide = true)]
    learner_layout_version: Option<u32>,
    /// Testing hook: the learner dies right after writing the checkpoint of IL step N (`N`)
    /// or RL iteration N (`rl:N`).
    #[arg(long, hide = true)]
    learner_exit_after_checkpoint: Option<String>,
}

fn main() -> ExitCode {
    run_contract::process::init_tracing();
    match run(Args::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(mut args: Args) -> Result<ExitCode> {
    let Some(mut cfg) = load_config(&mut args)? else {
        return Ok(ExitCode::from(EXIT_BAD_SETUP as u8));
    };
    // The sibling binaries first: nothing is generated or started without them.
    let bin = sibling_binaries()?;
    prepare_dataset(&mut cfg)?;
    let run_dir = create_run_dir(&args, &cfg)?;
    write_secret(&run_dir)?;
    let process = process_args(&args, &cfg, &run_dir)?;
    claim_shm_prefix(&process.iox_prefix, &run_dir)?;
    let run_id = process.run_id.clone();
    let tcfg = process.transport(&cfg);
    transport::cleanup_stale(&tcfg).context("cleaning stale shared memory")?;
    println!(
        "run {run_id}: {} actors over {:?}, logs in {}",
        cfg.run.actors,
        cfg.run.transport,
        run_dir.join("logs").display()
    );

    let interrupted = Arc::new(AtomicBool::new(false));
    {
        let flag = interrupted.clone();
        ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
            .context("installing the Ctrl-C handler")?;
    }
    let mut sup = Supervisor {
        bin,
        process,
        run_dir: run_dir.clone(),
        children: Vec::new(),
        restarts: vec![0; cfg.run.actors as usize],
    };
    let mut learner = sup.spawn(
        "learner",
        &learner_args(&args, &sup.process),
        "learner",
        true,
        &LEARNER_ENV,
    )?;
    for i in 0..cfg.run.actors {
        let child = sup.spawn_actor(i)?;
        sup.children.push(child);
    }
    let outcome = sup.supervise(&mut learner, &cfg, &interrupted, &tcfg);
    sup.stop_all();
    transport::cleanup_stale(&tcfg).ok();
    remove_shm_files(&sup.process.iox_prefix);
    match outcome {
        Ok(code) => {
            let restarts: u32 = sup.restarts.iter().sum();
            let ended = if code == 0 { "finished" } else { "failed" };
            println!(
                "run {run_id} {ended} (learner exit {code}, {restarts} actor restarts); results in {}",
                run_dir.display()
            );
            if code != 0 {
                print_learner_error(&run_dir.join("logs").join("learner.log"));
            }
            Ok(ExitCode::from(code.clamp(0, 255) as u8))
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            Ok(ExitCode::FAILURE)
        }
    }
}

/// The run config with the command-line overrides, validated; `None` (after printing every
/// problem) when it is unusable.
fn load_config(args: &mut Args) -> Result<Option<RunConfig>> {
    if let Some(dir) = &args.resume {
        args.config = dir.join("config.toml");
        args.run_dir = Some(dir.clone());
        if !args.config.exists() {
            bail!(
                "--resume {}: no config.toml there (not a run directory)",
                dir.display()
            );
        }
    }
    let loaded = if args.set.is_empty() {
        RunConfig::load(&args.config)
    } else {
        with_overrides(&args.config, &args.set)?
    };
    let mut cfg = match loaded {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(None);
        }
    };
    if let Some(n) = args.actors {
        cfg.run.actors = n;
    }
    if let Some(t) = &args.transport {
        cfg.run.transport = match t.as_str() {
            "iceoryx2" => TransportChoice::Iceoryx2,
            "http" => TransportChoice::Http,
            "zenoh" => TransportChoice::Zenoh,
            other => bail!("--transport {other:?}: expected iceoryx2, http or zenoh"),
        };
    }
    if let Err(p) = cfg.validate() {
        eprintln!(
            "error: {} with the command-line overrides:\n  - {}",
            args.config.display(),
            p.join("\n  - ")
        );
        return Ok(None);
    }
    Ok(Some(cfg))
}

/// The config at `path` with `sets` applied, parsed and validated as one (its problems name
/// the file and the overrides).
fn with_overrides(
    path: &Path,
    sets: &[learner::overrides::Override],
) -> Result<run_contract::Result<RunConfig>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut table: toml::Table =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    for o in sets {
        o.set(&mut table).map_err(anyhow::Error::msg)?;
    }
    let keys: Vec<&str> = sets.iter().map(|o| o.key.as_str()).collect();
    let origin = format!("{} with --set {}", path.display(), keys.join(", "));
    Ok(RunConfig::from_toml(&toml::to_string(&table)?, &origin))
}

/// The directory holding launch, which must also hold the learner and actor binaries.
fn sibling_binaries() -> Result<PathBuf> {
    let bin = std::env::current_exe()?
        .parent()
        .context("locating the binaries")?
        .to_path_buf();
    for exe in ["learner", "actor"] {
        if !bin.join(exe).exists() {
            bail!(
                "{} is missing next to launch: build every binary with `cargo build --release`",
                bin.join(exe).display()
            );
        }
    }
    Ok(bin)
}

/// The dataset, checked before any process starts. A generated one is generated once, then
/// reused while its config is unchanged; an existing one (R2R-CE / RxR-CE) is opened, its splits
/// and ground truth listed, and every scene file its episodes name must exist. Makes the
/// section's paths absolute (every process reads them from the run directory's config).
fn prepare_dataset(cfg: &mut RunConfig) -> Result<()> {
    cfg.dataset.canonicalize()?;
    if let Some(gen_cfg) = cfg.dataset.generator()? {
        let total: u64 = gen_cfg.splits.iter().map(|s| s.scenes as u64).sum();
        let pb = indicatif::ProgressBar::new(total);
        pb.set_message("dataset scenes");
        let report = simcore::datagen::generate(&gen_cfg, false, &|done, _| pb.set_position(done))?;
        pb.finish_and_clear();
        let episodes: usize = report.splits.iter().map(|s| s.3).sum();
        println!(
            "dataset {} {} ({episodes} episodes) at {}",
            gen_cfg.name,
            if report.cached { "cached" } else { "generated" },
            gen_cfg.out_dir.display()
        );
        return Ok(());
    }
    let b = cfg.dataset.open()?;
    let mut missing = std::collections::BTreeSet::new();
    let mut lines = Vec::new();
    for split in b.present_splits() {
        let data = b.split(split)?;
        for e in &data.dataset.episodes {
            if simcore::source::parse_procgen_id(&e.scene_id)?.is_none() {
                let file = b.scenes.resolve(&e.scene_id);
                if !file.is_file() {
                    missing.insert(file);
                }
            }
        }
        lines.push(format!(
            "{split} {} episodes{}",
            data.dataset.episodes.len(),
            match data.gt_source {
                simcore::benchmark::GtSource::Dataset => "",
                simcore::benchmark::GtSource::Expert => " (no gt: simcore's expert stands in)",
            }
        ));
    }
    if !missing.is_empty() {
        let list: Vec<String> = missing
            .iter()
            .take(5)
            .map(|p| p.display().to_string())
            .collect();
        bail!(
            "{} scene files the dataset's episodes need are missing (dataset.scenes_dir {}): {}{}",
            missing.len(),
            b.scenes
                .scenes_dir
                .as_deref()
                .unwrap_or(Path::new("."))
                .display(),
            list.join(", "),
            if missing.len() > 5 { ", ..." } else { "" }
        );
    }
    println!(
        "dataset {} ({:?}): {}; vocabulary {} words",
        b.dir.display(),
        b.layout,
        lines.join(", "),
        b.vocab()?.len()
    );
    Ok(())
}

/// Creates the run directory (and `logs/`) and writes the resolved config into it. A fresh run
/// never reuses a directory: `--run-dir` of an existing run is refused (`--resume` continues
/// it), and two launches in the same second get distinct default names (the directory itself
/// is the lock: creating it fails for the second).
fn create_run_dir(args: &Args, cfg: &RunConfig) -> Result<PathBuf> {
    let run_dir = match (&args.run_dir, &args.resume) {
        (Some(d), Some(_)) => d.clone(),
        (Some(d), None) => {
            if let Some(parent) = d.parent().filter(|p| !p.as_os_str().is_empty()) {
                std::fs::create_dir_all(parent)
                    .with_context(|| format!("creating {}", parent.display()))?;
            }
            match std::fs::create_dir(d) {
                Ok(()) => {}
                // An empty directory (made for the run by its caller) is still fresh.
                Err(e)
                    if e.kind() == std::io::ErrorKind::AlreadyExists
                        && std::fs::read_dir(d).is_ok_and(|mut r| r.next().is_none()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => bail!(
                    "--run-dir {}: that directory exists and holds files; `launch --resume {}` continues its run, or name another directory",
                    d.display(),
                    d.display()
                ),
                Err(e) => return Err(e).with_context(|| format!("creating {}", d.display())),
            }
            d.clone()
        }
        (None, _) => unique_run_dir(
            &cfg.run.runs_dir,
            &format!("{}-{}", cfg.run.name, timestamp()),
        )?,
    };
    std::fs::create_dir_all(run_dir.join("logs"))
        .with_context(|| format!("creating {}", run_dir.display()))?;
    let run_dir = std::fs::canonicalize(&run_dir)?;
    let config_path = run_dir.join("config.toml");
    std::fs::write(&config_path, cfg.to_toml())
        .with_context(|| format!("writing {}", config_path.display()))?;
    Ok(run_dir)
}

/// The command line every process of the run gets: config, directory, run id, transport.
fn process_args(args: &Args, cfg: &RunConfig, run_dir: &Path) -> Result<ProcessArgs> {
    let run_id = run_id_of(run_dir);
    let http_addr = match cfg.run.transport {
        TransportChoice::Http => {
            let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
            l.local_addr()?.to_string()
        }
        TransportChoice::Iceoryx2 | TransportChoice::Zenoh => "127.0.0.1:0".into(),
    };
    // Zenoh: `[remote] listen`, or a free loopback port when only local actors use Zenoh; a
    // run without a Zenoh plane never reads it.
    let zenoh_endpoint = match (&cfg.remote, cfg.run.transport) {
        (Some(r), _) => transport::zenoh_listen_endpoint(&r.listen)?,
        (None, TransportChoice::Zenoh) => transport::zenoh_listen_endpoint("tcp/127.0.0.1:0")?,
        (None, _) => "tcp/127.0.0.1:0".into(),
    };
    Ok(ProcessArgs {
        config: run_dir.join("config.toml"),
        run_dir: run_dir.to_path_buf(),
        iox_prefix: match &args.iox_prefix {
            Some(p) => p.clone(),
            None => iox_prefix_for_this_start(run_dir)?,
        },
        run_id,
        iox_root: args.iox_root.clone(),
        http_addr,
        zenoh_endpoint,
        secret_file: None,
        layout_version: None,
    })
}

/// The file recording the iceoryx2 prefix of the run's latest start.
const IOX_PREFIX_FILE: &str = "iox_prefix";

/// A fresh iceoryx2 prefix for this start, drawn at random so that no other user can name the
/// run's shared memory ahead of it (a prefix derived from the run's path could be pre-created
/// by anyone), recorded in `<run>/iox_prefix`; the previous start's leftovers, if any, are
/// removed first.
fn iox_prefix_for_this_start(run_dir: &Path) -> Result<String> {
    let record = run_dir.join(IOX_PREFIX_FILE);
    if let Ok(old) = std::fs::read_to_string(&record) {
        let old = old.trim();
        if !old.is_empty() && old.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
            remove_shm_files(old);
        }
    }
    let prefix = format!(
        "avln{}_",
        transport::random_hex(6).context("drawing the iceoryx2 prefix")?
    );
    std::fs::write(&record, &prefix).with_context(|| format!("writing {}", record.display()))?;
    Ok(prefix)
}

/// Refuses to start when a shared-memory file named with this run's prefix was made by another
/// user: it would make iceoryx2 hang, then fail (`UnableToGenerateUniqueNodeId`). Named, never
/// waited on; files of this user are a previous start's, which the transport cleans.
fn claim_shm_prefix(prefix: &str, run_dir: &Path) -> Result<()> {
    use std::os::unix::fs::MetadataExt;
    let me = std::fs::metadata(run_dir)?.uid();
    for e in std::fs::read_dir("/dev/shm")
        .into_iter()
        .flatten()
        .flatten()
    {
        let name = e.file_name().to_string_lossy().into_owned();
        let Ok(meta) = e.metadata() else { continue };
        if name.starts_with(prefix) && meta.uid() != me {
            anyhow::bail!(
                "/dev/shm/{name} is named with this run's iceoryx2 prefix but belongs to another user (uid {}): start again without --iox-prefix (a fresh prefix is drawn), or pass another",
                meta.uid()
            );
        }
    }
    Ok(())
}

/// A new run secret in `<run>/secret`, readable by this user only (a resumed run gets a new
/// one: its processes are all new). The transports require it from every peer.
fn write_secret(run_dir: &Path) -> Result<()> {
    use std::io::Write;
    use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
    let hex = transport::random_hex(32).context("drawing the run secret")?;
    let path = run_dir.join(run_contract::process::SECRET_FILE);
    if path.exists() {
        // An old one's mode is narrowed before it is overwritten.
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
            .with_context(|| format!("restricting {}", path.display()))?;
    }
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(&path)
        .with_context(|| format!("creating {}", path.display()))?;
    f.write_all(hex.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// `learner run` with the process arguments and the testing hooks asked for.
fn learner_args(args: &Args, process: &ProcessArgs) -> Vec<String> {
    let mut v = vec!["run".to_string()];
    v.extend(process.to_args());
    if let Some(l) = args.learner_layout_version {
        v.extend(["--layout-version".into(), l.to_string()]);
    }
    if args.resume.is_some() {
        v.push("--resume".into());
    }
    if let Some(step) = &args.learner_exit_after_checkpoint {
        v.extend(["--exit-after-checkpoint".into(), step.clone()]);
    }
    v
}

/// The learner's environment unless the caller set it: mimalloc never hands freed memory back
/// to the OS. burn allocates and frees its buffers per tensor op; with mimalloc's default
/// (purge after 1 s) every RL rollout returns the update's half gigabyte and the next update
/// faults it back in, so about a fifth of the learner's CPU time went to the kernel.
const LEARNER_ENV: [(&str, &str); 1] = [("MIMALLOC_PURGE_DELAY", "-1")];

struct Supervisor {
    bin: PathBuf,
    process: ProcessArgs,
    run_dir: PathBuf,
    children: Vec<Child>,
    restarts: Vec<u32>,
}

impl Supervisor {
    /// Starts `exe` with `args`, logging to `logs/<log>.log`, with each of `defaults` in its
    /// environment unless the caller's environment sets that variable.
    fn spawn(
        &self,
        exe: &str,
        args: &[String],
        log: &str,
        inherit_stdout: bool,
        defaults: &[(&str, &str)],
    ) -> Result<Child> {
        let path = self.bin.join(exe);
        let log_path = self.run_dir.join("logs").join(format!("{log}.log"));
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)?;
        let stdout = if inherit_stdout {
            Stdio::inherit()
        } else {
            Stdio::from(file.try_clone()?)
        };
        let mut cmd = Command::new(&path);
        for &(key, value) in defaults {
            if std::env::var_os(key).is_none() {
                cmd.env(key, value);
            }
        }
        cmd.args(args)
            .stdout(stdout)
            .stderr(Stdio::from(file))
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("starting {}", path.display()))
    }

    fn spawn_actor(&self, i: u32) -> Result<Child> {
        let mut args = self.process.to_args();
        args.extend(["--actor-id".into(), i.to_string()]);
        self.spawn("actor", &args, &format!("actor-{i}"), false, &[])
    }

    /// Watches the children until the learner exits; returns its exit code.
    fn supervise(
        &mut self,
        learner: &mut Child,
        cfg: &RunConfig,
        interrupted: &AtomicBool,
        tcfg: &transport::TransportConfig,
    ) -> Result<i32> {
        let mut forwarded: Option<Instant> = None;
        let code = loop {
            if interrupted.load(Ordering::SeqCst) && forwarded.is_none() {
                eprintln!("interrupted: asking the learner to stop");
                let _ = kill(Pid::from_raw(learner.id() as i32), Signal::SIGINT);
                forwarded = Some(Instant::now());
            }
            if let Some(t) = forwarded
                && t.elapsed() > Duration::from_secs(15)
            {
                let _ = learner.kill();
            }
            if let Some(st) = learner.try_wait()? {
                break exit_code(&st);
            }
            for i in 0..self.children.len() {
                let Some(st) = self.children[i].try_wait()? else {
                    continue;
                };
                if forwarded.is_some() {
                    continue;
                }
                let log = self.run_dir.join("logs").join(format!("actor-{i}.log"));
                match st.code() {
                    Some(c) if c == EXIT_SCHEMA_MISMATCH || c == EXIT_BAD_SETUP => {
                        let _ = learner.kill();
                        let _ = learner.wait();
                        bail!("actor {i} refused to run (exit {c}):\n{}", tail(&log, 5));
                    }
                    Some(0) => continue,
                    _ => {
                        self.restarts[i] += 1;
                        if self.restarts[i] > cfg.run.max_restarts {
                            let _ = learner.kill();
                            let _ = learner.wait();
                            bail!(
                                "actor {i} died {} times (last: {st}); giving up:\n{}",
                                self.restarts[i],
                                tail(&log, 5)
                            );
                        }
                        eprintln!(
                            "actor {i} exited ({st}); restarting ({}/{})",
                            self.restarts[i], cfg.run.max_restarts
                        );
                        transport::cleanup_stale(tcfg).ok();
                        self.children[i] = self.spawn_actor(i as u32)?;
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        Ok(code)
    }

    /// Waits up to `within` for every child to exit.
    fn wait_children(&mut self, within: Duration) {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline
            && self
                .children
                .iter_mut()
                .any(|c| matches!(c.try_wait(), Ok(None)))
        {
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Gives actors time to take the learner's shutdown, then terminates and reaps them.
    fn stop_all(&mut self) {
        self.wait_children(Duration::from_secs(10));
        for c in &mut self.children {
            if matches!(c.try_wait(), Ok(None)) {
                let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGTERM);
            }
        }
        self.wait_children(Duration::from_secs(3));
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The last `n` lines of a log file.
fn tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// A run id from the run directory's name: `[A-Za-z0-9_-]`, at most 48 bytes, plus a hash of
/// the full path so two directories of the same name never share services.
fn run_id_of(dir: &Path) -> String {
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let clean: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .take(48)
        .collect();
    let clean = clean.trim_start_matches(['-', '_']).to_string();
    format!(
        "{}-{:08x}",
        if clean.is_empty() { "run" } else { &clean },
        fnv(&dir.display().to_string()) as u32
    )
}

fn fnv(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

/// `<runs_dir>/<base>`, or `<base>-2`, `-3`, … when a run of the same second took it.
fn unique_run_dir(runs_dir: &Path, base: &str) -> Result<PathBuf> {
    std::fs::create_dir_all(runs_dir)
        .with_context(|| format!("creating {}", runs_dir.display()))?;
    for k in 1..1000 {
        let name = if k == 1 {
            base.to_string()
        } else {
            format!("{base}-{k}")
        };
        let dir = runs_dir.join(name);
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("creating {}", dir.display())),
        }
    }
    bail!(
        "{}: no free run directory named {base}-<k>",
        runs_dir.display()
    )
}

fn timestamp() -> String {
    chrono::Utc::now().format("%Y%m%d-%H%M%S").to_string()
}

/// Removes the run's own files from /dev/shm (its prefix is unique to the run).
fn remove_shm_files(prefix: &str) {
    if let Ok(rd) = std::fs::read_dir("/dev/shm") {
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// Echoes the `error:` lines a failed learner left in its log, so the cause is on the terminal.
fn print_learner_error(log: &std::path::Path) {
    let Ok(text) = std::fs::read_to_string(log) else {
        return;
    };
    let lines: Vec<&str> = text.lines().collect();
    for (i, line) in lines.iter().enumerate() {
        if line.starts_with("error:") {
            eprintln!("learner {line}");
        } else if line.contains("panicked at") {
            // A panic's location, then its message on the next line.
            eprintln!("learner {line}");
            if let Some(msg) = lines.get(i + 1) {
                eprintln!("learner   {msg}");
            }
        }
    }
}

/// A child's exit code, 128 + N for a death by signal N, which is named on the terminal
/// (an out-of-memory abort is SIGABRT, a kill -9 SIGKILL).
fn exit_code(st: &std::process::ExitStatus) -> i32 {
    use std::os::unix::process::ExitStatusExt;
    if let Some(code) = st.code() {
        return code;
    }
    let sig = st.signal().unwrap_or(9);
    let name = Signal::try_from(sig).map_or_else(|_| format!("signal {sig}"), |s| s.to_string());
    eprintln!("learner killed by {name}");
    128 + sig
}
