//! Transport configuration.

use std::path::PathBuf;
use std::time::Duration;

use shm_schema::validate_run_id;

use crate::TransportError;

/// Which implementation carries the messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TransportKind {
    /// Zero-copy shared memory.
    Iceoryx2,
    /// HTTP/JSON with base64 PNG frames (the paper's baseline).
    Http,
    /// Zenoh (TCP or TLS links): actors on other machines.
    Zenoh,
}

/// Everything both sides must agree on. Learner and actors of one run use the same values.
#[derive(Debug, Clone, PartialEq)]
pub struct TransportConfig {
    /// Which implementation. Default: iceoryx2.
    pub kind: TransportKind,
    /// Run id; service names are `activevln/<run_id>/…`.
    pub run_id: String,
    /// iceoryx2 file prefix (isolates runs and test suites). Default: `avln_`.
    pub iox_prefix: String,
    /// iceoryx2 root directory for service and node files, this user's only (created 0700,
    /// refused when another user could write in it). Default: [`crate::default_iox_root`].
    pub iox_root: PathBuf,
    /// Most actors in the run; actor ids are `0..max_actors`. Default: 8.
    pub max_actors: usize,
    /// Largest frame of a turn record in bytes. Default: 128 × 128 × 3.
    pub max_frame_bytes: usize,
    /// Largest policy snapshot in bytes. Default: 16 MiB.
    pub max_snapshot_bytes: usize,
    /// Turn records / episode ends the learner's queue holds per actor before senders wait.
    /// Default: 128.
    pub queue_depth: usize,
    /// How long a send waits for a full queue before failing with
    /// [`TransportError::Backpressure`]. Default: 2 s.
    pub send_timeout: Duration,
    /// iceoryx2: how long a wait polls the queues (busy, with `spin_loop` hints) before it
    /// blocks on the OS; a reply within this window skips the wake-up latency of a blocking
    /// wait (~25 µs measured) at the cost of that much CPU per wait. Zero blocks at once.
    pub spin_wait: Duration,
    /// HTTP: the learner binds this address, actors connect to it. Default: `127.0.0.1:0`
    /// (a free port; the learner's [`crate::LearnerEndpoint::actor_config`] has the real one).
    pub http_addr: String,
    /// Announce this layout version in hellos instead of [`shm_schema::LAYOUT_VERSION`]. Only
    /// for testing that a mismatched peer is refused; `None` in every real run.
    pub layout_version_override: Option<u32>,
    /// The run's secret. HTTP: when set, the learner answers every request that does not
    /// carry `Authorization: Bearer <secret>` with 401 (logged), and actors send it. iceoryx2:
    /// a hello counts only after a [`shm_schema::HelloProof`] of it under this secret. Zenoh:
    /// the link's password and checked again at the join. `launch`
    /// creates one per run (`<run>/secret`, mode 0600). Default: none (an open server, for
    /// tests of the transport alone).
    pub secret: Option<String>,
    /// Zenoh: the learner listens here, `tcp/<ip>:<port>` or `tls/<ip>:<port>` (port 0 picks
    /// a free one; [`crate::LearnerEndpoint::actor_config`] has the real one). Default:
    /// `tcp/127.0.0.1:0`, loopback only.
    pub zenoh_listen: String,
    /// Zenoh: the learner's endpoint actors connect to. Default: `tcp/127.0.0.1:7447`.
    pub zenoh_connect: String,
    /// Zenoh: a Zenoh config file (JSON5) to start from, e.g. for TLS certificates; the
    /// transport sets mode, endpoints, scouting and authentication on top. Default: none.
    pub zenoh_config: Option<PathBuf>,
    /// Zenoh: actors that join without an id get the lowest free one from here up to
    /// `max_actors` (the local actors' ids are below it). Default: 0.
    pub zenoh_first_actor: u32,
    /// Zenoh: where the learner appends the evaluation trajectories its Zenoh actors send
    /// (`actor-<id>.jsonl`, as local actors write them). Default: none (they are dropped,
    /// logged).
    pub trajectories_dir: Option<PathBuf>,
    /// Zenoh: a digest of the run config parts actors must share with the learner (what
    /// `run-contract` hashes); a join with another digest is refused. Default: 0.
    pub run_digest: u64,
}

impl TransportConfig {
    /// Defaults for `run_id` with the given kind.
    pub fn new(kind: TransportKind, run_id: &str) -> Self {
        Self {
            kind,
            run_id: run_id.to_owned(),
            iox_prefix: "avln_".to_owned(),
            iox_root: crate::iox::default_iox_root(),
            max_actors: 8,
            max_frame_bytes: 128 * 128 * 3,
            max_snapshot_bytes: 16 << 20,
            queue_depth: 128,
            send_timeout: Duration::from_secs(2),
            spin_wait: Duration::from_micros(50),
            http_addr: "127.0.0.1:0".to_owned(),
            layout_version_override: None,
            secret: None,
            zenoh_listen: "tcp/127.0.0.1:0".to_owned(),
            zenoh_connect: "tcp/127.0.0.1:7447".to_owned(),
            zenoh_config: None,
            zenoh_first_actor: 0,
            trajectories_dir: None,
            run_digest: 0,
        }
    }

    /// This process's hello for `role`, with the layout version override applied.
    pub fn hello(&self, role: shm_schema::Role, actor_id: u32) -> shm_schema::Hello {
        let mut h = shm_schema::Hello::new(role, actor_id, std::process::id());
        if let Some(v) = self.layout_version_override {
            h.layout_version = v;
        }
        h
    }

    /// Checks every field, reporting all problems at once.
    pub fn validate(&self) -> Result<(), TransportError> {
        let mut problems = Vec::new();
        if let Err(e) = validate_run_id(&self.run_id) {
            problems.push(e.to_string());
        }
        if self.iox_prefix.is_empty()
            || self.iox_prefix.len() > 32
            || !self
                .iox_prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
        {
            problems.push(format!(
                "iox_prefix {:?} must be 1 to 32 bytes of [A-Za-z0-9_-]",
                self.iox_prefix
            ));
        }
        if !self.iox_root.is_absolute() {
            problems.push(format!(
                "iox_root {} must be absolute",
                self.iox_root.display()
            ));
        }
        if self.max_actors == 0 || self.max_actors > 1024 {
            problems.push(format!(
                "max_actors {} must be in 1..=1024",
                self.max_actors
            ));
        }
        if self.max_frame_bytes == 0 {
            problems.push("max_frame_bytes must be positive".to_owned());
        }
        if self.max_snapshot_bytes == 0 {
            problems.push("max_snapshot_bytes must be positive".to_owned());
        }
        if self.queue_depth == 0 {
            problems.push("queue_depth must be positive".to_owned());
        }
        if self.zenoh_first_actor as usize > self.max_actors {
            problems.push(format!(
                "zenoh_first_actor {} must not exceed max_actors {}",
                self.zenoh_first_actor, self.max_actors
            ));
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(TransportError::Config(problems.join("; ")))
        }
    }
}
