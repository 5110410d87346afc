//! `learner checkpoint …`: list a run's checkpoints, inspect, verify, export, average and diff
//! them.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use burn::tensor::Device;
use clap::Subcommand;
use learner::checkpoint::{Checkpoint, FileStatus, META_FILE, Meta, TensorDiff};
use policy::Policy;

/// `learner checkpoint` subcommands.
#[derive(Debug, Subcommand)]
pub enum CheckpointCommand {
    /// List a run's checkpoints: step, stage, metrics, size, which is latest
    List {
        /// Run directory (holding `checkpoints/`) or the checkpoints directory itself
        run_dir: PathBuf,
    },
    /// Show a checkpoint's config, step, stage, parameter counts, metrics and schema version;
    /// exits non-zero when a data file is missing or altered
    Inspect {
        /// Checkpoint directory
        ckpt_dir: PathBuf,
    },
    /// Re-hash every file; exits non-zero when any is missing or altered
    Verify {
        /// Checkpoint directory
        ckpt_dir: PathBuf,
    },
    /// Export for use outside this project: a directory with the weights (safetensors), the
    /// vocabulary, manifest.json (config, tokenizer, action table, preprocessing, schema
    /// version) and a check episode; with an --out ending in .safetensors, the weights alone
    Export {
        /// Checkpoint directory
        ckpt_dir: PathBuf,
        /// Output directory (or .safetensors file)
        #[arg(long, short)]
        out: PathBuf,
        /// The vocabulary; default: vocab.json of the checkpoint's run
        #[arg(long)]
        vocab: Option<PathBuf>,
    },
    /// Average checkpoints of one model shape parameter by parameter into a new checkpoint
    /// (no optimiser state; `latest` files are left alone); score it with an `[eval]` run
    Average {
        /// Checkpoint directories (the run state is taken from the last)
        #[arg(required = true)]
        ckpt_dirs: Vec<PathBuf>,
        /// Output checkpoint directory
        #[arg(long, short)]
        out: PathBuf,
    },
    /// Compare two checkpoints: config, run state, per-tensor differences, metrics
    Diff {
        /// First checkpoint directory
        a: PathBuf,
        /// Second checkpoint directory
        b: PathBuf,
    },
}

/// Runs one `checkpoint` subcommand, writing its report to `out`.
pub fn run(cmd: CheckpointCommand, out: &mut dyn Write) -> Result<ExitCode> {
    match cmd {
        CheckpointCommand::List { run_dir } => list(out, &run_dir),
        CheckpointCommand::Inspect { ckpt_dir } => inspect(out, &ckpt_dir),
        CheckpointCommand::Verify { ckpt_dir } => verify(out, &ckpt_dir),
        CheckpointCommand::Export {
            ckpt_dir,
            out: to,
            vocab,
        } => export(out, &ckpt_dir, &to, vocab.as_deref()),
        CheckpointCommand::Average {
            ckpt_dirs,
            out: dir,
        } => average(out, &ckpt_dirs, &dir),
        CheckpointCommand::Diff { a, b } => diff(out, &a, &b),
    }
}

fn list(out: &mut dyn Write, run_dir: &Path) -> Result<ExitCode> {
    let entries = Checkpoint::list(run_dir)
        .with_context(|| format!("listing checkpoints of {}", run_dir.display()))?;
    if entries.is_empty() {
        writeln!(out, "no checkpoints in {}", run_dir.display())?;
        return Ok(ExitCode::SUCCESS);
    }
    writeln!(
        out,
        "{:<2}{:<20} {:>10} {:<5} {:>10}  metrics",
        "", "checkpoint", "step", "stage", "size"
    )?;
    for e in entries {
        let mark = if e.is_latest { "*" } else { " " };
        match &e.meta {
            Ok(m) => writeln!(
                out,
                "{mark} {:<20} {:>10} {:<5} {:>10}  {}",
                e.name,
                m.run.step,
                m.run.stage,
                human_bytes(e.bytes),
                metrics_summary(m, 4)
            )?,
            Err(why) => writeln!(
                out,
                "{mark} {:<20} {:>10} {:<5} {:>10}  unreadable: {why}",
                e.name,
                "?",
                "?",
                human_bytes(e.bytes)
            )?,
        }
    }
    if let Some(latest) = Checkpoint::latest(run_dir)? {
        writeln!(out, "latest: {}", latest.display())?;
    }
    Ok(ExitCode::SUCCESS)
}

fn inspect(out: &mut dyn Write, dir: &Path) -> Result<ExitCode> {
    let meta = Checkpoint::read_meta(dir).with_context(|| format!("reading {}", dir.display()))?;
    writeln!(out, "checkpoint:     {}", dir.display())?;
    writeln!(out, "format version: {}", meta.format_version)?;
    writeln!(out, "created at:     {}", meta.created_at)?;
    writeln!(out, "stage:          {}", meta.run.stage)?;
    writeln!(out, "step:           {}", meta.run.step)?;
    writeln!(out, "epoch:          {}", meta.run.epoch)?;
    writeln!(out, "iteration:      {}", meta.run.iteration)?;
    writeln!(out, "schema version: {}", meta.run.schema_version)?;
    writeln!(out, "rng state:      {:?}", meta.run.rng_state)?;
    writeln!(
        out,
        "optimizer:      {}",
        if meta.has_optimizer() { "yes" } else { "no" }
    )?;
    writeln!(out, "model shape:    {}", meta.model_shape_hash)?;
    writeln!(out, "files:")?;
    for (name, f) in &meta.files {
        writeln!(
            out,
            "  {name:<20} {:>10}  sha256 {}",
            human_bytes(f.bytes),
            f.sha256
        )?;
    }
    writeln!(out, "config:")?;
    let config = toml::to_string(&meta.config).context("formatting the config")?;
    for line in config.lines() {
        writeln!(out, "  {line}")?;
    }
    let policy = Policy::new(&meta.config, &Device::flex())
        .context("building the policy from the checkpoint's config")?;
    writeln!(out, "parameters:")?;
    let counts = policy.parameter_counts();
    let total: usize = counts.iter().map(|(_, n)| n).sum();
    for (module, n) in &counts {
        writeln!(out, "  {module:<20} {n:>10}")?;
    }
    writeln!(out, "  {:<20} {total:>10}", "total")?;
    writeln!(out, "metrics:")?;
    if meta.run.metrics.is_empty() {
        writeln!(out, "  (none)")?;
    }
    for (k, v) in &meta.run.metrics {
        writeln!(out, "  {k:<20} {v}")?;
    }
    // The data files are hashed too: an inspection of a damaged checkpoint says so.
    let v = Checkpoint::verify(dir).with_context(|| format!("verifying {}", dir.display()))?;
    let bad: Vec<_> = (v.files.iter())
        .filter(|(_, s)| !matches!(s, FileStatus::Ok))
        .collect();
    if bad.is_empty() {
        writeln!(out, "data files:     ok")?;
        return Ok(ExitCode::SUCCESS);
    }
    for (name, status) in bad {
        writeln!(out, "data files:     BAD {name}: {status}")?;
    }
    Ok(ExitCode::FAILURE)
}

fn verify(out: &mut dyn Write, dir: &Path) -> Result<ExitCode> {
    let v = match Checkpoint::verify(dir) {
        Ok(v) => v,
        Err(e) => {
            writeln!(out, "BAD  {META_FILE}: {e}")?;
            writeln!(out, "{}: FAILED", dir.display())?;
            return Ok(ExitCode::FAILURE);
        }
    };
    writeln!(out, "ok   {META_FILE}")?;
    for (name, status) in &v.files {
        match status {
            FileStatus::Ok => writeln!(out, "ok   {name}")?,
            bad => writeln!(out, "BAD  {name}: {bad}")?,
        }
    }
    if v.is_ok() {
        writeln!(out, "{}: OK", dir.display())?;
        Ok(ExitCode::SUCCESS)
    } else {
        writeln!(out, "{}: FAILED", dir.display())?;
        Ok(ExitCode::FAILURE)
    }
}

fn export(out: &mut dyn Write, dir: &Path, to: &Path, vocab: Option<&Path>) -> Result<ExitCode> {
    if to.extension().is_none_or(|e| e != "safetensors") {
        let vocab_path = match vocab {
            Some(p) => p.to_path_buf(),
            None => super::serve::default_vocab(dir)?,
        };
        let vocab = super::serve::read_vocab(&vocab_path)?;
        let manifest = learner::export::export_dir(dir, &vocab, to)
            .with_context(|| format!("exporting {} to {}", dir.display(), to.display()))?;
        writeln!(
            out,
            "wrote {}: model.safetensors, vocab.json, check_episode.json, manifest.json (policy version {})",
            to.display(),
            manifest["checkpoint"]["policy_version"]
        )?;
        return Ok(ExitCode::SUCCESS);
    }
    let file = to;
    let meta = Checkpoint::export(dir, file)
        .with_context(|| format!("exporting {} to {}", dir.display(), file.display()))?;
    writeln!(
        out,
        "wrote {} ({} tensors, step {}, stage {})",
        file.display(),
        meta.model_shape.len(),
        meta.run.step,
        meta.run.stage
    )?;
    Ok(ExitCode::SUCCESS)
}

fn average(out: &mut dyn Write, dirs: &[PathBuf], to: &Path) -> Result<ExitCode> {
    let meta = Checkpoint::average(dirs, to, &Device::flex())
        .with_context(|| format!("averaging {} checkpoints into {}", dirs.len(), to.display()))?;
    writeln!(
        out,
        "wrote {}: the mean of {} checkpoints ({} tensors; run state of the last, step {}, stage {})",
        to.display(),
        dirs.len(),
        meta.model_shape.len(),
        meta.run.step,
        meta.run.stage
    )?;
    Ok(ExitCode::SUCCESS)
}

fn diff(out: &mut dyn Write, a: &Path, b: &Path) -> Result<ExitCode> {
    let d = Checkpoint::diff(a, b)
        .with_context(|| format!("comparing {} and {}", a.display(), b.display()))?;
    writeln!(out, "a: {}", a.display())?;
    writeln!(out, "b: {}", b.display())?;
    writeln!(out, "config:")?;
    if d.config.is_empty() {
        writeln!(out, "  identical")?;
    }
    for (k, x, y) in &d.config {
        writeln!(out, "  {k}: {x} -> {y}")?;
    }
    writeln!(out, "run:")?;
    if d.run.is_empty() {
        writeln!(out, "  identical")?;
    }
    for (k, x, y) in &d.run {
        writeln!(out, "  {k}: {x} -> {y}")?;
    }
    writeln!(out, "tensors:")?;
    writeln!(
        out,
        "  {:<32} {:>12} {:>12} {:>12}",
        "name", "l2(b-a)", "max|b-a|", "l2(a)"
    )?;
    for t in &d.tensors {
        match t {
            TensorDiff::Values {
                name,
                l2,
                max_abs,
                norm_a,
            } => writeln!(
                out,
                "  {name:<32} {l2:>12.6e} {max_abs:>12.6e} {norm_a:>12.6e}"
            )?,
            TensorDiff::Shape { name, a, b } => writeln!(out, "  {name:<32} shape {a:?} -> {b:?}")?,
            TensorDiff::OnlyA(name) => writeln!(out, "  {name:<32} only in a")?,
            TensorDiff::OnlyB(name) => writeln!(out, "  {name:<32} only in b")?,
        }
    }
    writeln!(out, "metrics:")?;
    if d.metrics.is_empty() {
        writeln!(out, "  (none)")?;
    }
    let show = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v}"));
    for (k, x, y) in &d.metrics {
        let delta = match (x, y) {
            (Some(x), Some(y)) => format!("{:+}", y - x),
            _ => String::new(),
        };
        writeln!(out, "  {k:<20} {} -> {} {delta}", show(*x), show(*y))?;
    }
    Ok(ExitCode::SUCCESS)
}

fn metrics_summary(meta: &Meta, n: usize) -> String {
    let mut parts: Vec<String> = meta
        .run
        .metrics
        .iter()
        .take(n)
        .map(|(k, v)| format!("{k}={v:.4}"))
        .collect();
    if meta.run.metrics.len() > n {
        parts.push(format!("(+{} more)", meta.run.metrics.len() - n));
    }
    parts.join(" ")
}

fn human_bytes(b: u64) -> String {
    const UNITS: [&str; 4] = ["B", "KiB", "MiB", "GiB"];
    let mut v = b as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{b} B")
    } else {
        format!("{v:.1} {}", UNITS[u])
    }
}
