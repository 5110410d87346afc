//! `learner serve`: loads a checkpoint (or a run's latest) and its vocabulary and serves the
//! policy over HTTP until interrupted (see `learner::serve`).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use burn::tensor::Device;
use learner::checkpoint::Checkpoint;
use learner::serve::{ServeOptions, ServedModel, Server};
use simcore::dataset::Vocab;

/// `learner serve` arguments.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// A checkpoint directory, or a run directory (its latest checkpoint)
    checkpoint: PathBuf,
    /// The vocabulary (`{"word_list": [...]}`); default: `vocab.json` of the checkpoint's run
    #[arg(long)]
    vocab: Option<PathBuf>,
    /// Address to listen on (loopback by default; another host's clients need 0.0.0.0)
    #[arg(long, default_value = "127.0.0.1:8100")]
    addr: SocketAddr,
    /// Episodes open at once at most (more are refused with 429)
    #[arg(long, default_value_t = 64)]
    max_episodes: usize,
    /// Largest request body in bytes (larger ones are refused with 413)
    #[arg(long, default_value_t = 4 << 20)]
    max_body_bytes: usize,
    /// Seconds without a request after which an episode is closed
    #[arg(long, default_value_t = 300.0)]
    idle_timeout_s: f64,
    /// Threads answering requests
    #[arg(long, default_value_t = 4)]
    workers: usize,
}

/// Serves until the process is stopped.
pub fn run(args: ServeArgs, out: &mut dyn std::io::Write) -> Result<ExitCode> {
    if !(args.idle_timeout_s.is_finite() && args.idle_timeout_s > 0.0 && args.idle_timeout_s < 1e9)
    {
        bail!(
            "--idle-timeout-s {}: must be a positive number of seconds",
            args.idle_timeout_s
        );
    }
    let dir = checkpoint_dir(&args.checkpoint)?;
    let (policy, _, meta) = Checkpoint::load(&dir, &Device::flex())
        .with_context(|| format!("loading {}", dir.display()))?;
    let vocab_path = match args.vocab {
        Some(p) => p,
        None => default_vocab(&dir)?,
    };
    let vocab = read_vocab(&vocab_path)?;
    let model = ServedModel {
        policy,
        vocab,
        version: meta.run.policy_version,
        checkpoint: dir
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
    };
    let opts = ServeOptions {
        addr: args.addr,
        max_episodes: args.max_episodes,
        max_body_bytes: args.max_body_bytes,
        idle_timeout: Duration::from_secs_f64(args.idle_timeout_s),
        workers: args.workers,
    };
    let server = Server::start(model, opts).context("starting the server")?;
    writeln!(
        out,
        "serving {} (policy version {}) on http://{} (GET /v1/info)",
        dir.display(),
        meta.run.policy_version,
        server.addr()
    )?;
    out.flush()?;
    server.wait();
    Ok(ExitCode::SUCCESS)
}

/// `path` itself when it holds a checkpoint, else its run's latest.
fn checkpoint_dir(path: &Path) -> Result<PathBuf> {
    if path.join(learner::checkpoint::META_FILE).is_file() {
        return Ok(path.to_path_buf());
    }
    Checkpoint::latest(path)
        .with_context(|| format!("looking for checkpoints in {}", path.display()))?
        .with_context(|| {
            format!(
                "{}: neither a checkpoint nor a run with one",
                path.display()
            )
        })
}

/// `vocab.json` beside the checkpoint (an export) or in its run directory (also what
/// `checkpoint export` bundles).
pub fn default_vocab(ckpt: &Path) -> Result<PathBuf> {
    let candidates = [
        Some(ckpt.join("vocab.json")),
        ckpt.parent()
            .and_then(Path::parent)
            .map(|run| run.join("vocab.json")),
    ];
    (candidates.iter().flatten())
        .find(|p| p.is_file())
        .cloned()
        .with_context(|| {
            format!(
                "no vocab.json beside {} or in its run directory: name one with --vocab",
                ckpt.display()
            )
        })
}

pub fn read_vocab(path: &Path) -> Result<Vocab> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    Vocab::from_json_value(&value).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}
