//! The Zenoh transport, for actors on other machines: the learner opens a Zenoh peer that
//! listens on `zenoh_listen` (loopback by default), actors open Zenoh clients connected to it.
//! The messages are shm-schema's, framed as a postcard header plus raw bytes (frames and weights
//! are never re-encoded).
//!
//! Key expressions, under `activevln/<run>/`:
//!
//! * `join` — the learner's queryable. An actor joins with a query carrying its hello, the run
//!   secret, its host name and the run digest; the answer is the learner's hello and the actor
//!   id (assigned by the learner when the actor asks for any), or a refusal saying why (logged
//!   on the learner). A hello is a join, so re-announcing is answered too.
//! * `up/<actor>` — everything an actor sends (turns, episode ends, heartbeats, evaluation
//!   trajectories, which the learner appends to its run's trajectories directory) on one
//!   publisher, so Zenoh's per-publisher order keeps an end behind its turns. The learner drops
//!   messages of actors that have not joined.
//! * `task/<actor>` — one actor's tasks; `control` — control commands to every actor.
//! * `policy` — each snapshot published once per version; `policy-latest` — a queryable that
//!   answers a late joiner with the newest one.
//! * `rejoin/<actor>` — the learner tells an actor it hears from without a join (its link
//!   dropped past the lease, the learner forgot it, Zenoh reconnected) to join again.
//! * `alive/<actor>` — the actor's liveliness token: Zenoh withdraws it when the actor's
//!   session ends (process killed, link cut past the lease), which frees its id.
//!   `alive/learner` is the learner's: when it goes, a remote actor (which has no launch
//!   above it) hears [`TransportError::Disconnected`] and may join again.
//!
//! Security: with a run secret the learner's Zenoh session requires user/password
//! authentication (Zenoh's `usrpwd`, dictionary in a private temporary file), so a process
//! without the secret cannot open a link at all, and the join checks the secret again and
//! logs every refusal. Multicast and gossip scouting are off: nothing is discovered, every
//! link is one the configuration names. TLS or other Zenoh settings come from an optional
//! Zenoh config file (`zenoh_config`), on top of which these keys are set.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use ::zenoh::Wait;
use ::zenoh::liveliness::LivelinessToken;
use ::zenoh::pubsub::{Publisher, Subscriber};
use ::zenoh::qos::CongestionControl;
use ::zenoh::query::{Query, Queryable};
use ::zenoh::sample::{Sample, SampleKind};
use ::zenoh::{Config, Session};
use crossbeam_channel::{Receiver, Sender};
use serde::{Deserialize, Serialize};
use shm_schema::{
    Control, ControlCommand, EpisodeEnd, Heartbeat, Hello, PolicySnapshotHeader, Role,
    TaskAssignment, TurnRecordHeader, check_hello, validate_run_id,
};

use crate::{
    ANY_ACTOR, ActorEndpoint, LearnerEndpoint, LearnerEvent, OwnedLearnerEvent, PolicySnapshot,
    TransportConfig, TransportError, TransportKind,
};

/// The Zenoh user name of actors under a run secret (the password is the secret).
const USER: &str = "activevln";
/// How long an actor waits for the learner's answer to a join or a snapshot query.
const QUERY_TIMEOUT: Duration = Duration::from_secs(5);

fn zerr<E: std::fmt::Display>(op: &'static str) -> impl FnOnce(E) -> TransportError {
    move |e| TransportError::Zenoh {
        op,
        detail: e.to_string(),
    }
}

/// The run's key expressions.
struct Keys {
    base: String,
}

impl Keys {
    fn new(run_id: &str) -> Result<Self, TransportError> {
        validate_run_id(run_id)?;
        Ok(Self {
            base: format!("activevln/{run_id}"),
        })
    }
    fn key(&self, tail: &str) -> String {
        format!("{}/{tail}", self.base)
    }
    /// The actor id at the end of `key` (`…/up/7` → 7).
    fn actor_of(key: &str) -> Option<u32> {
        key.rsplit('/').next()?.parse().ok()
    }
}

/// What an actor sends on its `up/<actor>` key; a turn's frame follows the encoded message.
#[derive(Serialize, Deserialize)]
enum Up {
    Turn(TurnRecordHeader),
    End(EpisodeEnd),
    Heartbeat(Heartbeat),
    /// An evaluation episode's trajectory line (JSON), sent before the episode's end.
    Trajectory(String),
}

/// Longest trajectory line accepted (a 500-step episode is ~60 KB).
const MAX_TRAJECTORY_BYTES: usize = 4 << 20;

#[derive(Clone, Serialize, Deserialize)]
struct JoinRequest {
    hello: Hello,
    /// Only reserve an id (an actor that asked for any id learns it, subscribes, then joins);
    /// the learner hears of the actor, and addresses tasks to it, only after the real join.
    reserve: bool,
    secret: Option<String>,
    host: String,
    run_digest: u64,
}

#[derive(Serialize, Deserialize)]
enum JoinAnswer {
    Welcome { hello: Hello, actor_id: u32 },
    Refused { hello: Hello, reason: String },
}

/// `message` encoded, followed by `tail`.
fn encode<T: Serialize>(message: &T, tail: &[u8]) -> Result<Vec<u8>, TransportError> {
    let mut v = postcard::to_allocvec(message)
        .map_err(|e| TransportError::Protocol(format!("encode: {e}")))?;
    v.extend_from_slice(tail);
    Ok(v)
}

/// A message and the bytes after it.
fn decode<'a, T: Deserialize<'a>>(bytes: &'a [u8]) -> Result<(T, &'a [u8]), TransportError> {
    postcard::take_from_bytes(bytes).map_err(|e| TransportError::Protocol(format!("decode: {e}")))
}

fn same_secret(a: &str, b: &str) -> bool {
    a.len() == b.len() && a.bytes().zip(b.bytes()).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

/// Sets one key of a Zenoh config (a JSON5 value), naming the key when Zenoh refuses it.
fn set(c: &mut Config, key: &str, value: &str) -> Result<(), TransportError> {
    c.insert_json5(key, value)
        .map_err(|e| TransportError::Config(format!("zenoh config key {key}: {e}")))
}

/// The Zenoh config of either side: the user's file (if any), then our keys on top.
fn base_config(cfg: &TransportConfig) -> Result<Config, TransportError> {
    let mut c = match &cfg.zenoh_config {
        Some(path) => Config::from_file(path)
            .map_err(|e| TransportError::Config(format!("zenoh config {}: {e}", path.display())))?,
        None => Config::default(),
    };
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    // A blocking send waits at most the send timeout for room before Zenoh closes the link.
    let us = cfg.send_timeout.as_micros().clamp(1, u64::MAX as u128) as u64;
    set(
        &mut c,
        "transport/link/tx/queue/congestion_control/block/wait_before_close",
        &us.to_string(),
    )?;
    Ok(c)
}

fn json_str(s: &str) -> String {
    serde_json::Value::String(s.to_owned()).to_string()
}

/// The endpoint a learner listens on for `listen`, with port 0 replaced by a free one (Zenoh's
/// stable API does not report the port it bound); an error names a malformed endpoint.
pub fn listen_endpoint(listen: &str) -> Result<String, TransportError> {
    let bad = || {
        TransportError::Config(format!(
            "zenoh_listen {listen:?} must be tcp/<ip>:<port> or tls/<ip>:<port>"
        ))
    };
    let (proto, addr) = listen.split_once('/').ok_or_else(bad)?;
    let (addr, rest) = match addr.split_once('#') {
        Some((a, r)) => (a, format!("#{r}")),
        None => (addr, String::new()),
    };
    let sock: std::net::SocketAddr = addr.parse().map_err(|_| bad())?;
    if !matches!(proto, "tcp" | "tls") {
        return Err(bad());
    }
    if sock.port() != 0 {
        return Ok(listen.to_owned());
    }
    let l = std::net::TcpListener::bind(sock).map_err(|e| TransportError::Zenoh {
        op: "find a free port",
        detail: format!("{sock}: {e}"),
    })?;
    let port = l.local_addr().map_err(zerr("find a free port"))?.port();
    Ok(format!(
        "{proto}/{}{rest}",
        std::net::SocketAddr::new(sock.ip(), port)
    ))
}

/// An actor that joined (or reserved its id): where from, and its process.
#[derive(Debug, Clone)]
struct Member {
    host: String,
    pid: u32,
    /// Joined for real: subscribed to its tasks.
    ready: bool,
}

/// What the learner's Zenoh callbacks share with its endpoint.
struct Shared {
    hello: Hello,
    secret: Option<String>,
    run_digest: u64,
    first_actor: u32,
    max_actors: u32,
    max_frame_bytes: usize,
    trajectories_dir: Option<std::path::PathBuf>,
    members: Mutex<HashMap<u32, Member>>,
    /// Actors heard from without a join (their link was dropped and came back, say): told to
    /// join again by the endpoint's `poll`, at most once a second each.
    strangers: Mutex<HashMap<u32, Option<Instant>>>,
    newest_policy: Mutex<Option<Vec<u8>>>,
    events: Sender<OwnedLearnerEvent>,
    send_timeout: Duration,
    refused_joins: AtomicU64,
    dropped: AtomicU64,
}

impl Shared {
    fn members(&self) -> MutexGuard<'_, HashMap<u32, Member>> {
        self.members.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn push(&self, e: OwnedLearnerEvent) {
        // Blocking (bounded) is backpressure: Zenoh stops reading the link, the actor's blocking
        // send waits. Past the send timeout the message is dropped, loudly.
        if self.events.send_timeout(e, self.send_timeout).is_err() {
            let n = self.dropped.fetch_add(1, Ordering::Relaxed) + 1;
            tracing::error!(
                dropped = n,
                "zenoh: the learner's event queue stayed full for {:?}; dropped a message",
                self.send_timeout
            );
        }
    }

    /// Why `req` may not join as the id it asks for, or the id it gets.
    fn admit(&self, req: &JoinRequest) -> Result<u32, String> {
        if let Some(want) = &self.secret
            && !req.secret.as_deref().is_some_and(|s| same_secret(s, want))
        {
            return Err("wrong or missing run secret".into());
        }
        check_hello(&self.hello, &req.hello).map_err(|e| e.to_string())?;
        if req.run_digest != self.run_digest {
            return Err(format!(
                "its run config differs from the learner's (digest {:016x}, learner {:016x}): \
                 start it with the run's config",
                req.run_digest, self.run_digest
            ));
        }
        let mut members = self.members();
        let id = req.hello.actor_id;
        let id = if id == ANY_ACTOR {
            (self.first_actor..self.max_actors)
                .find(|i| !members.contains_key(i))
                .ok_or_else(|| {
                    format!(
                        "all {} remote actor ids are taken",
                        self.max_actors - self.first_actor
                    )
                })?
        } else if id >= self.max_actors {
            return Err(format!("actor id {id} is not below {}", self.max_actors));
        } else {
            if let Some(m) = members.get(&id)
                && m.host != req.host
            {
                return Err(format!("actor id {id} is in use by host {}", m.host));
            }
            id
        };
        members.insert(
            id,
            Member {
                host: req.host.clone(),
                pid: req.hello.pid,
                ready: !req.reserve,
            },
        );
        Ok(id)
    }

    fn on_join(&self, query: &Query) {
        let answer = match query.payload().map(|p| p.to_bytes()) {
            None => return,
            Some(bytes) => match decode::<JoinRequest>(&bytes) {
                Err(e) => JoinAnswer::Refused {
                    hello: self.hello,
                    reason: format!("undecodable join: {e}"),
                },
                Ok((req, _)) => match self.admit(&req) {
                    Ok(id) => {
                        if !req.reserve {
                            tracing::debug!(actor = id, host = %req.host, "zenoh: actor joined");
                            let mut hello = req.hello;
                            hello.actor_id = id;
                            self.push(OwnedLearnerEvent::Hello(hello));
                        }
                        JoinAnswer::Welcome {
                            hello: self.hello,
                            actor_id: id,
                        }
                    }
                    Err(reason) => {
                        let n = self.refused_joins.fetch_add(1, Ordering::Relaxed) + 1;
                        tracing::warn!(
                            host = %req.host, actor = req.hello.actor_id, refused = n,
                            "zenoh: refused a join: {reason}"
                        );
                        if let Err(error) = check_hello(&self.hello, &req.hello) {
                            self.push(OwnedLearnerEvent::HelloRefused {
                                hello: req.hello,
                                error,
                            });
                        }
                        JoinAnswer::Refused {
                            hello: self.hello,
                            reason,
                        }
                    }
                },
            },
        };
        if let Ok(bytes) = encode(&answer, &[]) {
            let _ = query.reply(query.key_expr().clone(), bytes).wait();
        }
    }

    fn drop_message(&self, why: std::fmt::Arguments<'_>) {
        let n = self.dropped.fetch_add(1, Ordering::Relaxed) + 1;
        if n == 1 || n.is_multiple_of(100) {
            tracing::warn!(dropped = n, "zenoh: dropped a message: {why}");
        }
    }

    fn on_up(&self, sample: &Sample) {
        let Some(id) = Keys::actor_of(sample.key_expr().as_str()) else {
            return;
        };
        if !self.members().contains_key(&id) {
            (self.strangers.lock().unwrap_or_else(|p| p.into_inner()))
                .entry(id)
                .or_insert(None);
            return self.drop_message(format_args!("from actor {id}, which has not joined"));
        }
        let bytes = sample.payload().to_bytes();
        let (msg, tail) = match decode::<Up>(&bytes) {
            Ok(x) => x,
            Err(e) => return self.drop_message(format_args!("from actor {id}: {e}")),
        };
        // The sender's id inside the message is not checked against the key: the scheduler
        // takes results only from the actor a task was given to, on every plane alike.
        let event = match msg {
            Up::Turn(header) => {
                if tail.len() > self.max_frame_bytes || header.check_frame(tail).is_err() {
                    return self.drop_message(format_args!(
                        "turn of actor {id} with a {}-byte frame",
                        tail.len()
                    ));
                }
                let frame = tail.to_vec();
                OwnedLearnerEvent::Turn { header, frame }
            }
            Up::End(e) => OwnedLearnerEvent::EpisodeEnd(e),
            Up::Heartbeat(h) => OwnedLearnerEvent::Heartbeat(h),
            Up::Trajectory(line) => return self.write_trajectory(id, &line),
        };
        self.push(event);
    }

    /// Appends actor `id`'s trajectory line to `<trajectories_dir>/actor-<id>.jsonl`, in one
    /// write (so a reader never sees half a line), before the episode's end is handed on.
    fn write_trajectory(&self, id: u32, line: &str) {
        let Some(dir) = &self.trajectories_dir else {
            return self.drop_message(format_args!("trajectory of actor {id}: no directory"));
        };
        if line.len() > MAX_TRAJECTORY_BYTES
            || line.contains('\n')
            || serde_json::from_str::<serde::de::IgnoredAny>(line).is_err()
        {
            return self.drop_message(format_args!("malformed trajectory line of actor {id}"));
        }
        let path = dir.join(format!("actor-{id}.jsonl"));
        let written = std::fs::create_dir_all(dir).and_then(|()| {
            use std::io::Write;
            let mut f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)?;
            f.write_all(format!("{line}\n").as_bytes())
        });
        if let Err(e) = written {
            tracing::error!("zenoh: writing {}: {e}", path.display());
        }
    }

    fn on_liveliness(&self, sample: &Sample) {
        if sample.kind() != SampleKind::Delete {
            return;
        }
        if let Some(id) = Keys::actor_of(sample.key_expr().as_str())
            && let Some(m) = self.members().remove(&id)
        {
            tracing::info!(actor = id, host = %m.host, pid = m.pid, "zenoh: actor left");
        }
    }
}

/// The learner's Zenoh endpoint.
pub(crate) struct ZenohLearner {
    cfg: TransportConfig,
    keys: Keys,
    shared: Arc<Shared>,
    events: Receiver<OwnedLearnerEvent>,
    stash: VecDeque<OwnedLearnerEvent>,
    tasks: HashMap<u32, Publisher<'static>>,
    policy: Publisher<'static>,
    control: Publisher<'static>,
    control_seq: u64,
    // Declarations live as long as the endpoint; the session closes last.
    _join: Queryable<()>,
    _policy_latest: Queryable<()>,
    _up: Subscriber<()>,
    _alive: Subscriber<()>,
    _token: LivelinessToken,
    session: Session,
    /// The usrpwd dictionary (kept until the session is closed).
    _dictionary: Option<tempfile::NamedTempFile>,
}

impl ZenohLearner {
    pub(crate) fn new(cfg: &TransportConfig) -> Result<Self, TransportError> {
        let keys = Keys::new(&cfg.run_id)?;
        let listen = listen_endpoint(&cfg.zenoh_listen)?;
        let mut zc = base_config(cfg)?;
        set(&mut zc, "mode", "\"peer\"")?;
        set(
            &mut zc,
            "listen/endpoints",
            &format!("[{}]", json_str(&listen)),
        )?;
        set(&mut zc, "connect/endpoints", "[]")?;
        let dictionary = match &cfg.secret {
            Some(secret) => {
                use std::io::Write;
                let mut f = tempfile::NamedTempFile::new().map_err(zerr("write dictionary"))?;
                writeln!(f, "{USER}:{secret}").map_err(zerr("write dictionary"))?;
                f.flush().map_err(zerr("write dictionary"))?;
                let path = f.path().to_string_lossy().into_owned();
                set(&mut zc, "transport/auth/usrpwd/user", &json_str(USER))?;
                set(&mut zc, "transport/auth/usrpwd/password", &json_str(secret))?;
                set(
                    &mut zc,
                    "transport/auth/usrpwd/dictionary_file",
                    &json_str(&path),
                )?;
                Some(f)
            }
            None => None,
        };
        let session = ::zenoh::open(zc)
            .wait()
            .map_err(|e| TransportError::Zenoh {
                op: "open the learner's session",
                detail: format!("listening on {listen}: {e}"),
            })?;
        let (tx, events) = crossbeam_channel::bounded(4 * cfg.queue_depth * cfg.max_actors);
        let shared = Arc::new(Shared {
            hello: cfg.hello(Role::Learner, 0),
            secret: cfg.secret.clone(),
            run_digest: cfg.run_digest,
            first_actor: cfg.zenoh_first_actor,
            max_actors: cfg.max_actors as u32,
            max_frame_bytes: cfg.max_frame_bytes,
            trajectories_dir: cfg.trajectories_dir.clone(),
            members: Mutex::new(HashMap::new()),
            strangers: Mutex::new(HashMap::new()),
            newest_policy: Mutex::new(None),
            events: tx,
            send_timeout: cfg.send_timeout,
            refused_joins: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
        });
        let sh = shared.clone();
        let join = session
            .declare_queryable(keys.key("join"))
            .callback(move |q| sh.on_join(&q))
            .wait()
            .map_err(zerr("declare the join queryable"))?;
        let sh = shared.clone();
        let policy_latest = session
            .declare_queryable(keys.key("policy-latest"))
            .callback(move |q| {
                let newest = sh
                    .newest_policy
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .clone();
                if let Some(bytes) = newest {
                    let _ = q.reply(q.key_expr().clone(), bytes).wait();
                }
            })
            .wait()
            .map_err(zerr("declare the snapshot queryable"))?;
        let sh = shared.clone();
        let up = session
            .declare_subscriber(keys.key("up/*"))
            .callback(move |s| sh.on_up(&s))
            .wait()
            .map_err(zerr("subscribe to actors"))?;
        let sh = shared.clone();
        let alive = session
            .liveliness()
            .declare_subscriber(keys.key("alive/*"))
            .callback(move |s| sh.on_liveliness(&s))
            .wait()
            .map_err(zerr("subscribe to actor liveliness"))?;
        let token = session
            .liveliness()
            .declare_token(keys.key("alive/learner"))
            .wait()
            .map_err(zerr("declare liveliness"))?;
        let publisher = |tail: String| {
            session
                .declare_publisher(keys.key(&tail))
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(zerr("declare a publisher"))
        };
        let policy = publisher("policy".into())?;
        let control = publisher("control".into())?;
        let mut cfg = cfg.clone();
        cfg.zenoh_listen = listen.clone();
        cfg.zenoh_connect = listen;
        Ok(Self {
            cfg,
            keys,
            shared,
            events,
            stash: VecDeque::new(),
            tasks: HashMap::new(),
            policy,
            control,
            control_seq: 0,
            _join: join,
            _policy_latest: policy_latest,
            _up: up,
            _alive: alive,
            _token: token,
            session,
            _dictionary: dictionary,
        })
    }
}

impl ZenohLearner {
    /// Tells each actor heard from without a join (its link dropped past the lease and came
    /// back: Zenoh reconnects by itself, but the learner forgot the actor) to join again.
    fn ask_strangers_to_join(&mut self) -> Result<(), TransportError> {
        let now = Instant::now();
        let due: Vec<u32> = {
            let mut strangers = self
                .shared
                .strangers
                .lock()
                .unwrap_or_else(|p| p.into_inner());
            // Every poll comes here: leave the members' lock to the callbacks when no one waits.
            if strangers.is_empty() {
                return Ok(());
            }
            let members = self.shared.members();
            strangers.retain(|id, _| !members.contains_key(id));
            strangers
                .iter_mut()
                .filter(|(_, last)| last.is_none_or(|t| now - t > Duration::from_secs(1)))
                .map(|(id, last)| {
                    *last = Some(now);
                    *id
                })
                .collect()
        };
        for id in due {
            tracing::info!(
                actor = id,
                "zenoh: asking an actor that has not joined to join"
            );
            self.session
                .put(self.keys.key(&format!("rejoin/{id}")), Vec::<u8>::new())
                .wait()
                .map_err(zerr("ask an actor to join"))?;
        }
        Ok(())
    }
}

impl Drop for ZenohLearner {
    fn drop(&mut self) {
        let _ = self.session.close().wait();
    }
}

impl LearnerEndpoint for ZenohLearner {
    fn kind(&self) -> TransportKind {
        TransportKind::Zenoh
    }

    fn actor_host(&self, actor_id: u32) -> Option<String> {
        self.shared.members().get(&actor_id).map(|m| m.host.clone())
    }

    fn actor_config(&self) -> TransportConfig {
        self.cfg.clone()
    }

    fn send_task(&mut self, actor_id: u32, task: &TaskAssignment) -> Result<(), TransportError> {
        if !self
            .shared
            .members()
            .get(&actor_id)
            .is_some_and(|m| m.ready)
        {
            return Err(TransportError::NotDelivered { actor_id });
        }
        if !self.tasks.contains_key(&actor_id) {
            let p = self
                .session
                .declare_publisher(self.keys.key(&format!("task/{actor_id}")))
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(zerr("declare a task publisher"))?;
            self.tasks.insert(actor_id, p);
        }
        let bytes = encode(task, &[])?;
        self.tasks[&actor_id]
            .put(bytes)
            .wait()
            .map_err(zerr("send a task"))
    }

    fn publish_policy_raw(
        &mut self,
        header: &PolicySnapshotHeader,
        bytes: &[u8],
    ) -> Result<(), TransportError> {
        TransportError::check_size("policy snapshot", bytes.len(), self.cfg.max_snapshot_bytes)?;
        let message = encode(header, bytes)?;
        *self
            .shared
            .newest_policy
            .lock()
            .unwrap_or_else(|p| p.into_inner()) = Some(message.clone());
        self.policy
            .put(message)
            .wait()
            .map_err(zerr("publish a snapshot"))
    }

    fn publish_control(&mut self, command: ControlCommand) -> Result<Control, TransportError> {
        self.control_seq += 1;
        let c = Control::new(self.control_seq, command);
        self.control
            .put(encode(&c, &[])?)
            .wait()
            .map_err(zerr("publish control"))?;
        Ok(c)
    }

    fn poll(
        &mut self,
        on_event: &mut dyn FnMut(LearnerEvent<'_>),
    ) -> Result<usize, TransportError> {
        self.ask_strangers_to_join()?;
        let mut n = 0;
        while let Some(e) = self
            .stash
            .pop_front()
            .or_else(|| self.events.try_recv().ok())
        {
            n += 1;
            on_event(e.as_event());
        }
        Ok(n)
    }

    fn wait(&mut self, timeout: Duration) -> Result<bool, TransportError> {
        if !self.stash.is_empty() {
            return Ok(true);
        }
        match self.events.recv_timeout(timeout) {
            Ok(e) => {
                self.stash.push_back(e);
                Ok(true)
            }
            Err(_) => Ok(false),
        }
    }
}

/// The newest snapshot an actor's subscription or query brought, not yet handed out.
#[derive(Default)]
struct PolicySlot {
    newest: Option<u64>,
    pending: Option<(PolicySnapshotHeader, Vec<u8>)>,
}

impl PolicySlot {
    fn offer(slot: &Mutex<PolicySlot>, bytes: &[u8]) {
        let Ok((header, weights)) = decode::<PolicySnapshotHeader>(bytes) else {
            tracing::warn!("zenoh: undecodable policy snapshot ignored");
            return;
        };
        let mut s = slot.lock().unwrap_or_else(|p| p.into_inner());
        if s.newest.is_some_and(|v| header.version <= v) {
            return;
        }
        s.newest = Some(header.version);
        s.pending = Some((header, weights.to_vec()));
    }
}

/// An actor's Zenoh endpoint.
pub(crate) struct ZenohActor {
    actor_id: u32,
    max_frame_bytes: usize,
    join: JoinRequest,
    join_key: String,
    last_policy: Option<u64>,
    last_control: u64,
    tasks: Receiver<TaskAssignment>,
    controls: Receiver<Control>,
    policy: Arc<Mutex<PolicySlot>>,
    /// The learner's liveliness token went away (its process ended or the link was cut), or
    /// the learner asked us to join again (it forgot us while the link was down).
    learner_gone: Arc<AtomicBool>,
    up: Publisher<'static>,
    _subscribers: Vec<Subscriber<()>>,
    _alive: LivelinessToken,
    session: Session,
}

/// A subscription to `key` whose messages, decoded as `T`, arrive on the returned channel
/// (undecodable ones are logged and skipped).
fn channel_subscriber<T>(
    session: &Session,
    key: String,
) -> Result<(Subscriber<()>, Receiver<T>), TransportError>
where
    T: for<'de> Deserialize<'de> + Send + 'static,
{
    let (tx, rx) = crossbeam_channel::unbounded();
    let what = key.clone();
    let subscriber = session
        .declare_subscriber(key.clone())
        .callback(move |s| match decode::<T>(&s.payload().to_bytes()) {
            Ok((m, _)) => {
                let _ = tx.send(m);
            }
            Err(e) => tracing::warn!("zenoh: undecodable message on {what} ignored: {e}"),
        })
        .wait()
        .map_err(|e| TransportError::Zenoh {
            op: "subscribe",
            detail: format!("{key}: {e}"),
        })?;
    Ok((subscriber, rx))
}

fn this_host() -> String {
    nix::unistd::gethostname()
        .ok()
        .and_then(|h| h.into_string().ok())
        .unwrap_or_else(|| "unknown-host".into())
}

impl ZenohActor {
    /// Connects to the learner at `cfg.zenoh_connect` and joins as `actor_id`, or as the id
    /// the learner assigns for [`ANY_ACTOR`].
    pub(crate) fn new(cfg: &TransportConfig, actor_id: u32) -> Result<Self, TransportError> {
        let keys = Keys::new(&cfg.run_id)?;
        let mut zc = base_config(cfg)?;
        set(&mut zc, "mode", "\"client\"")?;
        set(
            &mut zc,
            "connect/endpoints",
            &format!("[{}]", json_str(&cfg.zenoh_connect)),
        )?;
        set(&mut zc, "listen/endpoints", "[]")?;
        if let Some(secret) = &cfg.secret {
            set(&mut zc, "transport/auth/usrpwd/user", &json_str(USER))?;
            set(&mut zc, "transport/auth/usrpwd/password", &json_str(secret))?;
        }
        let session = ::zenoh::open(zc)
            .wait()
            .map_err(|e| TransportError::Zenoh {
                op: "connect to the learner",
                detail: format!(
                    "{}: {e} (no learner listening there, or not this run's secret)",
                    cfg.zenoh_connect
                ),
            })?;
        let hello = cfg.hello(Role::Actor, actor_id);
        let mut join = JoinRequest {
            hello,
            reserve: true,
            secret: cfg.secret.clone(),
            host: this_host(),
            run_digest: cfg.run_digest,
        };
        let join_key = keys.key("join");
        // Subscribe before the learner can address us: a task published before our
        // subscription reached the learner would be lost. An actor that asks for any id first
        // reserves one (the learner neither announces nor addresses it yet); the real join
        // follows the declarations on the same link, so the learner sees them first.
        let assigned = if actor_id == ANY_ACTOR {
            Self::ask_to_join(&session, &join_key, &join)?
        } else {
            actor_id
        };
        let (task_subscriber, tasks) =
            channel_subscriber::<TaskAssignment>(&session, keys.key(&format!("task/{assigned}")))?;
        let (control_subscriber, controls) =
            channel_subscriber::<Control>(&session, keys.key("control"))?;
        let policy = Arc::new(Mutex::new(PolicySlot::default()));
        let slot = policy.clone();
        let learner_gone = Arc::new(AtomicBool::new(false));
        let gone = learner_gone.clone();
        let forgotten = learner_gone.clone();
        let subscribers = vec![
            session
                .declare_subscriber(keys.key(&format!("rejoin/{assigned}")))
                .callback(move |_| forgotten.store(true, Ordering::Relaxed))
                .wait()
                .map_err(zerr("subscribe to join requests"))?,
            session
                .liveliness()
                .declare_subscriber(keys.key("alive/learner"))
                .callback(move |s| {
                    if s.kind() == SampleKind::Delete {
                        gone.store(true, Ordering::Relaxed);
                    }
                })
                .wait()
                .map_err(zerr("subscribe to the learner's liveliness"))?,
            task_subscriber,
            control_subscriber,
            session
                .declare_subscriber(keys.key("policy"))
                .callback(move |s| PolicySlot::offer(&slot, &s.payload().to_bytes()))
                .wait()
                .map_err(zerr("subscribe to snapshots"))?,
        ];
        let alive = session
            .liveliness()
            .declare_token(keys.key(&format!("alive/{assigned}")))
            .wait()
            .map_err(zerr("declare liveliness"))?;
        let up = session
            .declare_publisher(keys.key(&format!("up/{assigned}")))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zerr("declare the actor's publisher"))?;
        join.hello.actor_id = assigned;
        join.reserve = false;
        Self::ask_to_join(&session, &join_key, &join)?;
        let me = Self {
            actor_id: assigned,
            max_frame_bytes: cfg.max_frame_bytes,
            join,
            join_key,
            last_policy: None,
            last_control: 0,
            tasks,
            controls,
            policy,
            learner_gone,
            up,
            _subscribers: subscribers,
            _alive: alive,
            session,
        };
        me.fetch_latest_policy(&keys)?;
        Ok(me)
    }

    /// One join query; the id the learner gave, or why it refused.
    fn ask_to_join(
        session: &Session,
        key: &str,
        join: &JoinRequest,
    ) -> Result<u32, TransportError> {
        let replies = session
            .get(key)
            .payload(encode(join, &[])?)
            .timeout(QUERY_TIMEOUT)
            .wait()
            .map_err(zerr("send a join"))?;
        let reply = replies
            .recv_timeout(QUERY_TIMEOUT + Duration::from_secs(1))
            .map_err(zerr("receive the join answer"))?
            .ok_or_else(|| TransportError::Zenoh {
                op: "join",
                detail: format!("no learner answered on {key}"),
            })?;
        let sample = reply.into_result().map_err(|e| TransportError::Zenoh {
            op: "join",
            detail: String::from_utf8_lossy(&e.payload().to_bytes()).into_owned(),
        })?;
        let (answer, _) = decode::<JoinAnswer>(&sample.payload().to_bytes())?;
        match answer {
            JoinAnswer::Welcome { hello, actor_id } => {
                check_hello(&join.hello, &hello)?;
                Ok(actor_id)
            }
            JoinAnswer::Refused { hello, reason } => {
                check_hello(&join.hello, &hello)?;
                Err(TransportError::Refused(reason))
            }
        }
    }

    /// Asks the learner for its newest snapshot (a late joiner's first).
    fn fetch_latest_policy(&self, keys: &Keys) -> Result<(), TransportError> {
        let replies = self
            .session
            .get(keys.key("policy-latest"))
            .timeout(QUERY_TIMEOUT)
            .wait()
            .map_err(zerr("query the newest snapshot"))?;
        let deadline = Instant::now() + QUERY_TIMEOUT;
        while let Ok(Some(reply)) =
            replies.recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            if let Ok(sample) = reply.result() {
                PolicySlot::offer(&self.policy, &sample.payload().to_bytes());
            }
        }
        Ok(())
    }

    fn send_up(&self, msg: &Up, tail: &[u8]) -> Result<(), TransportError> {
        self.up
            .put(encode(msg, tail)?)
            .wait()
            .map_err(zerr("send to the learner"))
    }
}

impl Drop for ZenohActor {
    fn drop(&mut self) {
        let _ = self.session.close().wait();
    }
}

impl ActorEndpoint for ZenohActor {
    fn actor_id(&self) -> u32 {
        self.actor_id
    }

    fn send_hello(&mut self, hello: &Hello) -> Result<(), TransportError> {
        let join = JoinRequest {
            hello: Hello {
                actor_id: self.actor_id,
                ..*hello
            },
            ..self.join.clone()
        };
        Self::ask_to_join(&self.session, &self.join_key, &join).map(|_| ())
    }

    fn try_recv_task(&mut self) -> Result<Option<TaskAssignment>, TransportError> {
        Ok(self.tasks.try_recv().ok())
    }

    fn recv_task(&mut self, timeout: Duration) -> Result<Option<TaskAssignment>, TransportError> {
        Ok(self.tasks.recv_timeout(timeout).ok())
    }

    fn latest_policy(&mut self) -> Result<Option<PolicySnapshot>, TransportError> {
        let pending = self
            .policy
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .pending
            .take();
        let Some((header, bytes)) = pending else {
            return Ok(None);
        };
        if self.last_policy.is_some_and(|v| header.version <= v) {
            return Ok(None);
        }
        // Marked seen first: a corrupt snapshot is refused once, not on every call.
        self.last_policy = Some(header.version);
        header.verify(&bytes)?;
        Ok(Some(PolicySnapshot { header, bytes }))
    }

    fn try_recv_control(&mut self) -> Result<Option<Control>, TransportError> {
        while let Ok(c) = self.controls.try_recv() {
            if c.seq > self.last_control {
                self.last_control = c.seq;
                return Ok(Some(c));
            }
        }
        // Nothing more will come from a learner whose session ended.
        if self.learner_gone.load(Ordering::Relaxed) {
            return Err(TransportError::Disconnected(
                "its Zenoh session ended (the run is over, the learner was killed, or the link \
                 was cut past the lease)"
                    .into(),
            ));
        }
        Ok(None)
    }

    fn send_turn(&mut self, header: &TurnRecordHeader, frame: &[u8]) -> Result<(), TransportError> {
        header.check_frame(frame)?;
        TransportError::check_size("frame", frame.len(), self.max_frame_bytes)?;
        self.send_up(&Up::Turn(*header), frame)
    }

    fn send_episode_end(&mut self, end: &EpisodeEnd) -> Result<(), TransportError> {
        self.send_up(&Up::End(*end), &[])
    }

    fn send_heartbeat(&mut self, heartbeat: &Heartbeat) -> Result<(), TransportError> {
        self.send_up(&Up::Heartbeat(*heartbeat), &[])
    }

    fn send_trajectory(&mut self, line: &str) -> Result<bool, TransportError> {
        TransportError::check_size("trajectory line", line.len(), MAX_TRAJECTORY_BYTES)?;
        self.send_up(&Up::Trajectory(line.to_owned()), &[])?;
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_listen_endpoint_gets_a_free_port_and_bad_ones_are_refused() {
        let e = listen_endpoint("tcp/127.0.0.1:0").unwrap();
        assert!(e.starts_with("tcp/127.0.0.1:") && !e.ends_with(":0"), "{e}");
        assert_eq!(
            listen_endpoint("tcp/0.0.0.0:7447").unwrap(),
            "tcp/0.0.0.0:7447"
        );
        for bad in [
            "127.0.0.1:7447",
            "udp/127.0.0.1:1",
            "tcp/localhost",
            "tcp/x:1",
        ] {
            let err = listen_endpoint(bad).unwrap_err().to_string();
            assert!(err.contains(bad), "{err}");
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig {
            cases: std::env::var("FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(256),
            ..Default::default()
        })]

        /// Whatever bytes a peer sends, the decoders answer with a value or an error.
        #[test]
        fn the_wire_decoders_never_panic(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..600)) {
            let _ = decode::<Up>(&bytes);
            let _ = decode::<JoinRequest>(&bytes);
            let _ = decode::<JoinAnswer>(&bytes);
            let _ = decode::<TaskAssignment>(&bytes);
            let _ = decode::<Control>(&bytes);
            let _ = decode::<PolicySnapshotHeader>(&bytes);
        }

        /// Valid messages truncated and with bytes flipped, the likelier attack.
        #[test]
        fn mutated_messages_never_panic(
            cut in 0.0f64..=1.0,
            flips in proptest::collection::vec((0.0f64..1.0, 1u8..=255), 0..6),
        ) {
            let header = TurnRecordHeader {
                n_tokens: 2,
                frame_width: 4,
                frame_height: 4,
                frame_channels: 3,
                ..Default::default()
            };
            let join = JoinRequest {
                hello: Hello::new(Role::Actor, 3, 9),
                reserve: false,
                secret: Some("s".repeat(64)),
                host: "h".into(),
                run_digest: 7,
            };
            let valid = [
                encode(&Up::Turn(header), &[7; 48]).unwrap(),
                encode(&Up::Trajectory("{\"task_id\": 1}".into()), &[]).unwrap(),
                encode(&join, &[]).unwrap(),
                encode(&JoinAnswer::Refused { hello: Hello::new(Role::Learner, 0, 1), reason: "r".into() }, &[]).unwrap(),
            ];
            for v in valid {
                let mut b = v[..((v.len() as f64 * cut) as usize).min(v.len())].to_vec();
                for &(at, x) in &flips {
                    if !b.is_empty() {
                        let i = ((b.len() - 1) as f64 * at) as usize;
                        b[i] ^= x;
                    }
                }
                let _ = decode::<Up>(&b);
                let _ = decode::<JoinRequest>(&b);
                let _ = decode::<JoinAnswer>(&b);
            }
        }
    }

    #[test]
    fn messages_round_trip_with_their_tail() {
        let h = Heartbeat {
            actor_id: 3,
            pid: 9,
            tasks_done: 7,
            timestamp_us: 1,
        };
        let bytes = encode(&Up::Heartbeat(h), b"tail").unwrap();
        let (m, tail) = decode::<Up>(&bytes).unwrap();
        assert!(matches!(m, Up::Heartbeat(x) if x == h));
        assert_eq!(tail, b"tail");
        assert!(decode::<Up>(&bytes[..2]).is_err());
    }
}
