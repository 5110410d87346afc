//! What every process of a run (launch, learner, actors) is told on its command line, the
//! transport configuration all of them derive from it identically, and their logging set-up.

use std::path::PathBuf;
use std::time::Duration;

use transport::{TransportConfig, TransportKind};

use crate::config::{RunConfig, TransportChoice};

/// The run-directory folder where each actor appends its evaluation episodes' trajectories
/// (`actor-<id>.jsonl`: `{task_id, episode_id, steps}` per line), from which the learner writes
/// every evaluation's submission file.
pub const TRAJECTORIES_DIR: &str = "trajectories";

/// The run secret's file in the run directory (mode 0600, written by `launch` at every start):
/// the transports require it from every peer ([`TransportConfig::secret`]).
pub const SECRET_FILE: &str = "secret";

/// Command-line arguments shared by the learner and actor processes (launch fills them in).
#[derive(Clone, Debug, clap::Args)]
pub struct ProcessArgs {
    /// The run's resolved config (`<run-dir>/config.toml`).
    #[arg(long)]
    pub config: PathBuf,
    /// The run directory (logs, results, checkpoints).
    #[arg(long)]
    pub run_dir: PathBuf,
    /// Run id: service names are `activevln/<run-id>/...`, so runs never meet.
    #[arg(long)]
    pub run_id: String,
    /// iceoryx2 file prefix (isolates test suites).
    #[arg(long, default_value = "avln_")]
    pub iox_prefix: String,
    /// iceoryx2 root directory (absolute; see `transport::secure_root`).
    #[arg(long, default_value_os_t = transport::default_iox_root())]
    pub iox_root: PathBuf,
    /// HTTP transport: the learner's address.
    #[arg(long, default_value = "127.0.0.1:0")]
    pub http_addr: String,
    /// Zenoh: the learner's endpoint (it listens there; actors connect to it). launch sets it
    /// from `[remote] listen`, or a free loopback port for `run.transport = "zenoh"`.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    pub zenoh_endpoint: String,
    /// The run secret's file (default `<run-dir>/secret`); a remote actor names its copy.
    #[arg(long)]
    pub secret_file: Option<PathBuf>,
    /// Testing hook: announce this schema layout version instead of the real one.
    #[arg(long, hide = true)]
    pub layout_version: Option<u32>,
}

impl ProcessArgs {
    /// The transport configuration of this run.
    pub fn transport(&self, cfg: &RunConfig) -> TransportConfig {
        let kind = match cfg.run.transport {
            TransportChoice::Iceoryx2 => TransportKind::Iceoryx2,
            TransportChoice::Http => TransportKind::Http,
            TransportChoice::Zenoh => TransportKind::Zenoh,
        };
        let mut t = TransportConfig::new(kind, &self.run_id);
        t.iox_prefix = self.iox_prefix.clone();
        t.iox_root = self.iox_root.clone();
        t.http_addr = self.http_addr.clone();
        t.max_actors = cfg.run.actors as usize;
        t.zenoh_listen = self.zenoh_endpoint.clone();
        t.zenoh_connect = self.zenoh_endpoint.clone();
        t.zenoh_first_actor = cfg.run.actors;
        t.run_digest = cfg.actor_digest();
        t.trajectories_dir = Some(self.run_dir.join(TRAJECTORIES_DIR));
        if let Some(r) = &cfg.remote {
            t.max_actors += r.max_actors as usize;
            t.zenoh_config = r.zenoh_config.clone();
        }
        let cam = &cfg.actor.camera;
        t.max_frame_bytes = (cam.width * cam.height) as usize * cfg.policy.frame_channels();
        t.send_timeout = Duration::from_secs(5);
        t.layout_version_override = self.layout_version;
        t.spin_wait = cfg.run.spin_wait();
        let secret_file =
            (self.secret_file.clone()).unwrap_or_else(|| self.run_dir.join(SECRET_FILE));
        t.secret = std::fs::read_to_string(secret_file)
            .ok()
            .map(|s| s.trim().to_owned())
            .filter(|s| !s.is_empty());
        t
    }

    /// As command-line arguments, for spawning a child process.
    pub fn to_args(&self) -> Vec<String> {
        let mut v = vec![
            "--config".into(),
            self.config.display().to_string(),
            "--run-dir".into(),
            self.run_dir.display().to_string(),
            "--run-id".into(),
            self.run_id.clone(),
            "--iox-prefix".into(),
            self.iox_prefix.clone(),
            "--iox-root".into(),
            self.iox_root.display().to_string(),
            "--http-addr".into(),
            self.http_addr.clone(),
            "--zenoh-endpoint".into(),
            self.zenoh_endpoint.clone(),
        ];
        if let Some(f) = &self.secret_file {
            v.extend(["--secret-file".into(), f.display().to_string()]);
        }
        if let Some(l) = self.layout_version {
            v.extend(["--layout-version".into(), l.to_string()]);
        }
        v
    }
}

/// The learner's endpoint of a run whose transport config is `t` (what
/// [`ProcessArgs::transport`] gave): `cfg`'s transport, plus a Zenoh plane for remote actors
/// when the config has `[remote]` (local actors keep their own transport then).
pub fn learner_endpoint(
    cfg: &RunConfig,
    t: &TransportConfig,
) -> Result<Box<dyn transport::LearnerEndpoint>, transport::TransportError> {
    if cfg.remote.is_some() && t.kind != TransportKind::Zenoh {
        Ok(Box::new(transport::MixedLearner::new(t)?))
    } else {
        transport::connect_learner(t)
    }
}

/// Exit code of a process that refused its peer's schema: launch does not restart it.
pub const EXIT_SCHEMA_MISMATCH: i32 = 3;
/// Exit code of a process that could not start (bad config, missing files).
pub const EXIT_BAD_SETUP: i32 = 2;

/// The exit codes of a run's processes (`launch`, `learner run`, `actor`), for `--help`.
pub const RUN_EXIT_CODES: &str = "Exit codes:
  0    finished
  1    failed (the error and its causes are printed, one line)
  2    the command line, the config or its files are invalid (every problem listed)
  3    an actor and the learner were built with different message layouts
  130  interrupted (Ctrl-C)
launch exits with the learner's code.";

/// The exit codes of the tools (`simcore`, `learner` subcommands, `drive`), for `--help`.
pub const TOOL_EXIT_CODES: &str = "Exit codes:
  0    done
  1    failed (the error and its causes are printed, one line)
  2    the command line is invalid";

/// The log filter when `RUST_LOG` is not set: `info`, Zenoh's own chatter at warnings only
/// (its routing warns about gossip, which the rollout plane turns off on purpose), and the
/// refusals of Zenoh links without the run secret, which Zenoh logs at debug level.
pub const DEFAULT_LOG_FILTER: &str = "info,zenoh=warn,zenoh::net::routing=error,zenoh_transport::unicast::establishment::accept=debug";

/// Logs through `tracing` to stderr (colour on a terminal), `RUST_LOG` overriding
/// [`DEFAULT_LOG_FILTER`]; every process of a run calls it once at start.
pub fn init_tracing() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| DEFAULT_LOG_FILTER.into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}
