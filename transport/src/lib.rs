//! transport: how the learner and the actors talk, behind one trait pair.
//!
//! [`LearnerEndpoint`] publishes tasks, policy snapshots and control commands and receives turn
//! records, episode ends, heartbeats and hellos; [`ActorEndpoint`] is the other side. Two
//! implementations, picked by [`TransportKind`] in [`TransportConfig`]:
//!
//! * [`TransportKind::Iceoryx2`]: zero-copy shared memory (`iceoryx2::ipc`), one publish-subscribe
//!   service per message stream plus an event service of the same name so the learner sleeps on
//!   a WaitSet instead of polling. Ports are not `Send`: an endpoint lives on the thread that
//!   made it.
//! * [`TransportKind::Http`]: the ActiveVLN paper's design as a baseline. The learner runs a
//!   small HTTP server; actors POST JSON (frames as base64 PNG) and GET tasks, snapshots and
//!   control.
//!
//! Both sides exchange a [`shm_schema::Hello`] when they connect and refuse a layout mismatch.
//!
//! Entry points: [`connect_learner`], [`connect_actor`], [`cleanup_stale`].

mod config;
mod error;
mod http;
pub use http::SESSION_LIVE;
mod iox;
mod mixed;
mod proof;
mod zenoh;

use std::time::Duration;

pub use config::{TransportConfig, TransportKind};
pub use error::TransportError;
pub use iox::{CleanupReport, cleanup_stale, default_iox_root, secure_root};
pub use mixed::MixedLearner;
pub use zenoh::listen_endpoint as zenoh_listen_endpoint;

/// The actor id to [`connect_actor`] with over Zenoh when the learner should assign one.
pub const ANY_ACTOR: u32 = u32::MAX;

use shm_schema::{
    Control, ControlCommand, EpisodeEnd, Heartbeat, Hello, PolicySnapshotHeader, SchemaError,
    TaskAssignment, TurnRecordHeader,
};

/// A turn record as received: borrowed from shared memory (iceoryx2) or from a decode buffer
/// (HTTP) for the duration of the callback.
#[derive(Debug, Clone, Copy)]
pub struct TurnRef<'a> {
    /// The header.
    pub header: &'a TurnRecordHeader,
    /// The frame bytes, `header.frame_len()` long.
    pub frame: &'a [u8],
}

/// Something that reached the learner.
#[derive(Debug)]
pub enum LearnerEvent<'a> {
    /// An actor connected with a matching schema.
    Hello(Hello),
    /// An actor connected with a schema this learner refuses; `error` names both versions.
    HelloRefused {
        /// The refused hello.
        hello: Hello,
        /// Why it was refused.
        error: SchemaError,
    },
    /// One turn of one episode.
    Turn(TurnRef<'a>),
    /// An episode finished.
    EpisodeEnd(EpisodeEnd),
    /// An actor is alive.
    Heartbeat(Heartbeat),
}

/// A [`LearnerEvent`] that owns its frame, for code that keeps events past the callback.
#[derive(Debug, Clone, PartialEq)]
pub enum OwnedLearnerEvent {
    /// See [`LearnerEvent::Hello`].
    Hello(Hello),
    /// See [`LearnerEvent::HelloRefused`].
    HelloRefused {
        /// The refused hello.
        hello: Hello,
        /// Why it was refused.
        error: SchemaError,
    },
    /// See [`LearnerEvent::Turn`].
    Turn {
        /// The header.
        header: TurnRecordHeader,
        /// The frame bytes.
        frame: Vec<u8>,
    },
    /// See [`LearnerEvent::EpisodeEnd`].
    EpisodeEnd(EpisodeEnd),
    /// See [`LearnerEvent::Heartbeat`].
    Heartbeat(Heartbeat),
}

impl LearnerEvent<'_> {
    /// Copies the event out of the transport's buffers.
    pub fn to_owned_event(&self) -> OwnedLearnerEvent {
        match self {
            Self::Hello(h) => OwnedLearnerEvent::Hello(*h),
            Self::HelloRefused { hello, error } => OwnedLearnerEvent::HelloRefused {
                hello: *hello,
                error: error.clone(),
            },
            Self::Turn(t) => OwnedLearnerEvent::Turn {
                header: *t.header,
                frame: t.frame.to_vec(),
            },
            Self::EpisodeEnd(e) => OwnedLearnerEvent::EpisodeEnd(*e),
            Self::Heartbeat(h) => OwnedLearnerEvent::Heartbeat(*h),
        }
    }
}

impl OwnedLearnerEvent {
    /// The event as [`LearnerEvent`], borrowing the frame (what a transport that queues owned
    /// events hands to `poll`'s callback).
    pub fn as_event(&self) -> LearnerEvent<'_> {
        match self {
            Self::Hello(h) => LearnerEvent::Hello(*h),
            Self::HelloRefused { hello, error } => LearnerEvent::HelloRefused {
                hello: *hello,
                error: error.clone(),
            },
            Self::Turn { header, frame } => LearnerEvent::Turn(TurnRef { header, frame }),
            Self::EpisodeEnd(e) => LearnerEvent::EpisodeEnd(*e),
            Self::Heartbeat(h) => LearnerEvent::Heartbeat(*h),
        }
    }
}

/// A verified policy snapshot.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicySnapshot {
    /// Its header; the checksum has been checked against `bytes`.
    pub header: PolicySnapshotHeader,
    /// The serialised weights.
    pub bytes: Vec<u8>,
}

/// The learner's side of the transport.
pub trait LearnerEndpoint {
    /// Which implementation this is.
    fn kind(&self) -> TransportKind;

    /// The configuration actors must use to reach this learner (for HTTP, with the bound port).
    fn actor_config(&self) -> TransportConfig;

    /// Queues `task` for actor `actor_id`; it is delivered to that actor only, once.
    ///
    /// On iceoryx2 the actor must have connected (its hello has arrived), else
    /// [`TransportError::NotDelivered`].
    fn send_task(&mut self, actor_id: u32, task: &TaskAssignment) -> Result<(), TransportError>;

    /// Publishes a policy snapshot under a header the caller built (tests use this to send a
    /// corrupt one). Actors joining later get the newest snapshot only.
    fn publish_policy_raw(
        &mut self,
        header: &PolicySnapshotHeader,
        bytes: &[u8],
    ) -> Result<(), TransportError>;

    /// Publishes `bytes` as policy `version`, computing length and checksum.
    fn publish_policy(
        &mut self,
        version: u64,
        model_shape_hash: u64,
        bytes: &[u8],
    ) -> Result<PolicySnapshotHeader, TransportError> {
        let header = PolicySnapshotHeader::for_bytes(version, model_shape_hash, bytes);
        self.publish_policy_raw(&header, bytes)?;
        Ok(header)
    }

    /// Sends a control command to every actor; returns the message with its sequence number.
    fn publish_control(&mut self, command: ControlCommand) -> Result<Control, TransportError>;

    /// Hands every event that has arrived to `on_event`, without blocking; returns how many.
    fn poll(&mut self, on_event: &mut dyn FnMut(LearnerEvent<'_>))
    -> Result<usize, TransportError>;

    /// Blocks until something may have arrived or `timeout` passed; returns false on timeout.
    /// Call [`LearnerEndpoint::poll`] afterwards.
    fn wait(&mut self, timeout: Duration) -> Result<bool, TransportError>;

    /// The host a remote actor joined from; `None` for actors of this machine's plane (and
    /// for ids nobody holds).
    fn actor_host(&self, _actor_id: u32) -> Option<String> {
        None
    }

    /// [`poll`](LearnerEndpoint::poll), and if nothing was there, wait up to `timeout` once and
    /// poll again.
    fn poll_timeout(
        &mut self,
        timeout: Duration,
        on_event: &mut dyn FnMut(LearnerEvent<'_>),
    ) -> Result<usize, TransportError> {
        let n = self.poll(on_event)?;
        if n > 0 {
            return Ok(n);
        }
        self.wait(timeout)?;
        self.poll(on_event)
    }
}

/// An actor's side of the transport.
pub trait ActorEndpoint {
    /// This actor's id.
    fn actor_id(&self) -> u32;

    /// Sends a hello. [`connect_actor`] already sent this build's; this is for re-announcing
    /// (and for tests that send a foreign one).
    fn send_hello(&mut self, hello: &Hello) -> Result<(), TransportError>;

    /// The next task for this actor, if one is queued.
    fn try_recv_task(&mut self) -> Result<Option<TaskAssignment>, TransportError>;

    /// The next task, waiting up to `timeout` for one.
    fn recv_task(&mut self, timeout: Duration) -> Result<Option<TaskAssignment>, TransportError>;

    /// The newest policy snapshot if it is newer than the last one returned; its checksum is
    /// verified and a corrupt snapshot is refused with [`TransportError::Schema`].
    fn latest_policy(&mut self) -> Result<Option<PolicySnapshot>, TransportError>;

    /// The next control command not yet seen.
    fn try_recv_control(&mut self) -> Result<Option<Control>, TransportError>;

    /// Sends one turn record; `frame` must be `header.frame_len()` bytes.
    fn send_turn(&mut self, header: &TurnRecordHeader, frame: &[u8]) -> Result<(), TransportError>;

    /// Sends an episode end.
    fn send_episode_end(&mut self, end: &EpisodeEnd) -> Result<(), TransportError>;

    /// Sends a heartbeat.
    fn send_heartbeat(&mut self, heartbeat: &Heartbeat) -> Result<(), TransportError>;

    /// Hands an evaluation episode's trajectory line (one JSON object) to the learner when
    /// this transport carries them: `true` for Zenoh, whose actors need not share the run
    /// directory (the learner appends the line to its trajectories directory before it sees
    /// the episode's end); `false` where the actor writes the line there itself.
    fn send_trajectory(&mut self, _line: &str) -> Result<bool, TransportError> {
        Ok(false)
    }
}

/// Opens the learner's endpoint of the run described by `cfg`.
///
/// For iceoryx2 this creates every service; for HTTP it binds `cfg.http_addr` (port 0 picks a
/// free one; see [`LearnerEndpoint::actor_config`]).
pub fn connect_learner(cfg: &TransportConfig) -> Result<Box<dyn LearnerEndpoint>, TransportError> {
    cfg.validate()?;
    Ok(match cfg.kind {
        TransportKind::Iceoryx2 => Box::new(iox::IoxLearner::new(cfg)?),
        TransportKind::Http => Box::new(http::HttpLearner::new(cfg)?),
        TransportKind::Zenoh => Box::new(zenoh::ZenohLearner::new(cfg)?),
    })
}

/// Opens actor `actor_id`'s endpoint, checks the learner's hello if it is already known and
/// sends this build's hello. Over Zenoh, [`ANY_ACTOR`] lets the learner assign the id
/// ([`ActorEndpoint::actor_id`] tells which).
pub fn connect_actor(
    cfg: &TransportConfig,
    actor_id: u32,
) -> Result<Box<dyn ActorEndpoint>, TransportError> {
    cfg.validate()?;
    if actor_id as usize >= cfg.max_actors
        && !(actor_id == ANY_ACTOR && cfg.kind == TransportKind::Zenoh)
    {
        return Err(TransportError::Config(format!(
            "actor id {actor_id} is not below max_actors {}",
            cfg.max_actors
        )));
    }
    Ok(match cfg.kind {
        TransportKind::Iceoryx2 => Box::new(iox::IoxActor::new(cfg, actor_id)?),
        TransportKind::Http => Box::new(http::HttpActor::new(cfg, actor_id)?),
        TransportKind::Zenoh => Box::new(zenoh::ZenohActor::new(cfg, actor_id)?),
    })
}

/// Microseconds since the Unix epoch, for heartbeats.
pub fn now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// `bytes` random bytes from the operating system as lowercase hex: run secrets (`launch`)
/// and HTTP session tokens.
pub fn random_hex(bytes: usize) -> Result<String, rand::rand_core::OsError> {
    use rand::TryRngCore;
    let mut buf = vec![0u8; bytes];
    rand::rngs::OsRng.try_fill_bytes(&mut buf)?;
    Ok(buf.iter().map(|b| format!("{b:02x}")).collect())
}
