//! The iceoryx2 transport: one `ipc` publish-subscribe service per stream, each paired with an
//! event service of the same name that the sender notifies after every send.
//!
//! Sizing: every service allows `max_actors + 4` nodes; actor → learner streams allow
//! `max_actors` publishers. Tasks go to a per-actor service so each reaches one actor only.
//! Snapshots and the learner's hello keep a history of 1 so late joiners get the newest; the
//! learner's `poll` calls `update_connections` so that history reaches them. Senders that could
//! block use `RetryUntilDelivered` with a handler that gives up after `send_timeout`, so a
//! crashed receiver can never block a sender forever.
//!
//! Authentication: an actor publishes a [`HelloProof`] (see `proof.rs`) before each hello; with a
//! run secret the learner refuses a hello without a valid one. Other users are kept out by the
//! root's permissions ([`secure_root`]).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use shm_schema::{
    Control, ControlCommand, EpisodeEnd, Heartbeat, Hello, HelloProof, PolicySnapshotHeader, Role,
    ServiceNames, TaskAssignment, TurnRecordHeader, check_hello,
};

use crate::error::iox_err;
use crate::{
    ActorEndpoint, LearnerEndpoint, LearnerEvent, PolicySnapshot, TransportConfig, TransportError,
    TransportKind, TurnRef,
};

type Ipc = ipc::Service;

/// Longest single sleep on a notification before the queues are checked directly again.
const WAIT_SLICE: Duration = Duration::from_millis(5);

/// Polls `ready` until it holds, `window` has passed or `deadline` is reached.
fn spin(
    window: Duration,
    deadline: Instant,
    mut ready: impl FnMut() -> Result<bool, TransportError>,
) -> Result<bool, TransportError> {
    let until = (Instant::now() + window).min(deadline);
    while Instant::now() < until {
        if ready()? {
            return Ok(true);
        }
        std::hint::spin_loop();
    }
    Ok(false)
}

/// The learner's sending side of one actor's task service.
type TaskPort = (Publisher<Ipc, TaskAssignment, ()>, Notifier<Ipc>);

/// What [`cleanup_stale`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Dead nodes whose resources were removed.
    pub removed: usize,
    /// Dead nodes whose removal failed (e.g. owned by another user).
    pub failed: usize,
}

/// The default iceoryx2 root: this user's own, `$XDG_RUNTIME_DIR/activevln-iceoryx2/` where
/// the session has one, else `/tmp/activevln-iceoryx2-<uid>/`.
pub fn default_iox_root() -> std::path::PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR").map(std::path::PathBuf::from) {
        Some(dir) if dir.is_absolute() => dir.join("activevln-iceoryx2/"),
        _ => std::path::PathBuf::from(format!(
            "/tmp/activevln-iceoryx2-{}/",
            nix::unistd::getuid()
        )),
    }
}

/// Makes `root` a directory only this user can write (created 0700), and refuses it when
/// another user could change what is inside: the root owned by someone else or writable by
/// group or others, or an ancestor that another user owns or that others may write without
/// the sticky bit (as `/tmp` has). Whoever controls the root could otherwise rename a run's
/// `nodes/` and `services/` or plant files in them.
pub fn secure_root(root: &std::path::Path) -> Result<(), TransportError> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt};
    let bad =
        |why: String| TransportError::Config(format!("iceoryx2 root {}: {why}", root.display()));
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(root)
        .map_err(|e| bad(format!("cannot create it: {e}")))?;
    let me = nix::unistd::getuid().as_raw();
    let meta = std::fs::metadata(root).map_err(|e| bad(e.to_string()))?;
    if meta.uid() != me {
        return Err(bad(format!(
            "owned by uid {}, not this user ({me}): choose another root (--iox-root)",
            meta.uid()
        )));
    }
    if meta.mode() & 0o022 != 0 {
        return Err(bad(format!(
            "mode {:o} lets other users write in it (chmod 700 it, or choose another root)",
            meta.mode() & 0o7777
        )));
    }
    for dir in root.ancestors().skip(1) {
        let Ok(m) = std::fs::metadata(dir) else {
            continue;
        };
        let sticky = m.mode() & 0o1000 != 0;
        if (m.uid() != me && m.uid() != 0) || (m.mode() & 0o002 != 0 && !sticky) {
            return Err(bad(format!(
                "its ancestor {} is owned by uid {} or writable by others: choose another root",
                dir.display(),
                m.uid()
            )));
        }
    }
    Ok(())
}

/// The iceoryx2 config isolated by `cfg.iox_prefix` and `cfg.iox_root`.
fn iox_config(cfg: &TransportConfig) -> Result<Config, TransportError> {
    set_log_level_from_env_or(LogLevel::Error);
    let mut c = Config::global_config().clone();
    c.global.prefix = FileName::new(cfg.iox_prefix.as_bytes()).map_err(iox_err("prefix"))?;
    let mut root = cfg.iox_root.to_string_lossy().into_owned();
    if !root.ends_with('/') {
        root.push('/');
    }
    secure_root(&cfg.iox_root)?;
    c.global
        .set_root_path(&Path::new(root.as_bytes()).map_err(iox_err("root path"))?);
    Ok(c)
}

/// Removes the resources (shared memory, sockets, service entries) of dead nodes of this run's
/// iceoryx2 config. Call it when a learner starts and after an actor crashed. A no-op for HTTP.
pub fn cleanup_stale(cfg: &TransportConfig) -> Result<CleanupReport, TransportError> {
    if cfg.kind != TransportKind::Iceoryx2 {
        return Ok(CleanupReport::default());
    }
    let c = iox_config(cfg)?;
    let mut report = CleanupReport::default();
    Node::<Ipc>::list(&c, |state| {
        if let NodeState::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(()) => report.removed += 1,
                Err(_) => report.failed += 1,
            }
        }
        CallbackProgression::Continue
    })
    .map_err(iox_err("node list"))?;
    Ok(report)
}

fn node(c: &Config, name: &str) -> Result<Node<Ipc>, TransportError> {
    let node = NodeBuilder::new()
        .config(c)
        .name(&NodeName::new(name).map_err(iox_err("node name"))?)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(iox_err("node create"))?;
    private_global_mgmt(c.global.prefix.as_bytes());
    Ok(node)
}

/// iceoryx2 creates its per-prefix `global_mgmt` file in `/dev/shm` world-writable (0666), so
/// another local user could overwrite it and keep the run's processes from connecting again.
/// Ours are made this user's only (0600); one owned by someone else is left alone (and named).
fn private_global_mgmt(prefix: &[u8]) {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let prefix = String::from_utf8_lossy(prefix).into_owned();
    let me = nix::unistd::getuid().as_raw();
    let Ok(dir) = std::fs::read_dir("/dev/shm") else {
        return;
    };
    for e in dir.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !(name.starts_with(&prefix) && name.ends_with("global_mgmt")) {
            continue;
        }
        let Ok(meta) = e.metadata() else { continue };
        if meta.uid() != me {
            tracing::warn!(file = %name, owner = meta.uid(), "iceoryx2 management file of another user");
        } else if meta.mode() & 0o077 != 0 {
            let _ = std::fs::set_permissions(e.path(), std::fs::Permissions::from_mode(0o600));
        }
    }
}

fn sname(s: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(s).map_err(iox_err("service name"))
}

/// The settings of every stream; both sides open with identical values.
struct Sizes {
    nodes: usize,
    actors: usize,
    queue: usize,
}

impl Sizes {
    fn of(cfg: &TransportConfig) -> Self {
        Self {
            nodes: cfg.max_actors + 4,
            actors: cfg.max_actors,
            queue: cfg.queue_depth,
        }
    }
}

/// Actor → learner fixed-size stream (episode ends, heartbeats, hellos): lossless, bounded.
fn up_service<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    node: &Node<Ipc>,
    name: &str,
    s: &Sizes,
    lossy: bool,
) -> Result<PubSubFactory<Ipc, T, ()>, TransportError> {
    node.service_builder(&sname(name)?)
        .publish_subscribe::<T>()
        .max_publishers(s.actors)
        .max_subscribers(2)
        .max_nodes(s.nodes)
        .subscriber_max_buffer_size(s.queue)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(lossy)
        .open_or_create()
        .map_err(iox_err("open up-stream service"))
}

fn turn_service(
    node: &Node<Ipc>,
    name: &str,
    s: &Sizes,
) -> Result<PubSubFactory<Ipc, [u8], TurnRecordHeader>, TransportError> {
    node.service_builder(&sname(name)?)
        .publish_subscribe::<[u8]>()
        .user_header::<TurnRecordHeader>()
        .max_publishers(s.actors)
        .max_subscribers(2)
        .max_nodes(s.nodes)
        .subscriber_max_buffer_size(s.queue)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(false)
        .open_or_create()
        .map_err(iox_err("open turn service"))
}

fn task_service(
    node: &Node<Ipc>,
    name: &str,
    s: &Sizes,
) -> Result<PubSubFactory<Ipc, TaskAssignment, ()>, TransportError> {
    node.service_builder(&sname(name)?)
        .publish_subscribe::<TaskAssignment>()
        .max_publishers(2)
        .max_subscribers(2)
        .max_nodes(4)
        .subscriber_max_buffer_size(s.queue)
        .enable_safe_overflow(false)
        .open_or_create()
        .map_err(iox_err("open task service"))
}

/// Learner → actors broadcast with a history: the newest `history` messages reach late joiners.
fn down_service<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    node: &Node<Ipc>,
    name: &str,
    s: &Sizes,
    history: usize,
) -> Result<PubSubFactory<Ipc, T, ()>, TransportError> {
    node.service_builder(&sname(name)?)
        .publish_subscribe::<T>()
        .max_publishers(1)
        .max_subscribers(s.actors + 1)
        .max_nodes(s.nodes)
        .history_size(history)
        .subscriber_max_buffer_size(history.max(16))
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(iox_err("open broadcast service"))
}

fn policy_service(
    node: &Node<Ipc>,
    name: &str,
    s: &Sizes,
) -> Result<PubSubFactory<Ipc, [u8], PolicySnapshotHeader>, TransportError> {
    node.service_builder(&sname(name)?)
        .publish_subscribe::<[u8]>()
        .user_header::<PolicySnapshotHeader>()
        .max_publishers(1)
        .max_subscribers(s.actors + 1)
        .max_nodes(s.nodes)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(iox_err("open policy service"))
}

fn event_service(
    node: &Node<Ipc>,
    name: &str,
    s: &Sizes,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, TransportError> {
    node.service_builder(&sname(name)?)
        .event()
        .max_notifiers(s.actors + 2)
        .max_listeners(2)
        .max_nodes(s.nodes)
        .open_or_create()
        .map_err(iox_err("open event service"))
}

fn notifier(node: &Node<Ipc>, name: &str, s: &Sizes) -> Result<Notifier<Ipc>, TransportError> {
    event_service(node, name, s)?
        .notifier_builder()
        .create()
        .map_err(iox_err("notifier create"))
}

fn listener(node: &Node<Ipc>, name: &str, s: &Sizes) -> Result<Listener<Ipc>, TransportError> {
    event_service(node, name, s)?
        .listener_builder()
        .create()
        .map_err(iox_err("listener create"))
}

/// An actor's lossless publisher on a fixed-size up-stream (episode ends, hellos, their
/// proofs): a full queue is retried for at most `timeout` ([`bounded_retry`]).
fn lossless_up_publisher<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    node: &Node<Ipc>,
    name: &str,
    s: &Sizes,
    timeout: Duration,
    what: &'static str,
) -> Result<Publisher<Ipc, T, ()>, TransportError> {
    up_service::<T>(node, name, s, false)?
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
        .set_backpressure_handler(bounded_retry(timeout))
        .create()
        .map_err(iox_err(what))
}

/// A publisher that retries a full queue for at most `timeout`, then fails the send.
fn bounded_retry(timeout: Duration) -> impl Fn(&BackpressureInfo) -> BackpressureAction + Send {
    move |info: &BackpressureInfo| {
        if info.elapsed_time >= timeout {
            BackpressureAction::DiscardDataAndFail
        } else {
            BackpressureAction::Retry
        }
    }
}

/// Creates a subscriber and connects it at once: before `update_connections` a publisher
/// silently drops what it sends to it (iceoryx2 #305).
macro_rules! subscriber {
    ($factory:expr) => {{
        let sub = $factory
            .subscriber_builder()
            .create()
            .map_err(iox_err("subscriber create"))?;
        sub.update_connections()
            .map_err(iox_err("subscriber update_connections"))?;
        sub
    }};
}

fn send_err(service: &'static str) -> impl FnOnce(iceoryx2::port::SendError) -> TransportError {
    move |e| match e {
        iceoryx2::port::SendError::UnableToDeliver => TransportError::Backpressure { service },
        other => TransportError::Iceoryx {
            op: service,
            detail: format!("{other:?}"),
        },
    }
}

/// Sends with `send` (returning how many subscribers took the sample) until at least one did.
/// iceoryx2 silently drops a sample published before the receiving subscriber has connected to
/// this publisher (#305) — e.g. the first records of an actor that started just now — so retry,
/// reconnecting, for up to `timeout` before failing.
fn send_until_delivered(
    what: &'static str,
    timeout: Duration,
    mut reconnect: impl FnMut(),
    mut send: impl FnMut() -> Result<usize, TransportError>,
) -> Result<(), TransportError> {
    let start = Instant::now();
    loop {
        if send()? > 0 {
            return Ok(());
        }
        if start.elapsed() >= timeout {
            return Err(TransportError::Protocol(format!(
                "{what}: no learner subscriber took it within {timeout:?}"
            )));
        }
        std::thread::sleep(Duration::from_millis(1));
        reconnect();
    }
}

fn notify(n: &Notifier<Ipc>) -> Result<(), TransportError> {
    n.notify().map(|_| ()).map_err(iox_err("notify"))
}

/// The learner's iceoryx2 endpoint.
pub(crate) struct IoxLearner {
    cfg: TransportConfig,
    names: ServiceNames,
    sizes: Sizes,
    node: Node<Ipc>,
    hello: Hello,
    tasks: HashMap<u32, TaskPort>,
    task_factories: HashMap<u32, PubSubFactory<Ipc, TaskAssignment, ()>>,
    policy: Publisher<Ipc, [u8], PolicySnapshotHeader>,
    control: Publisher<Ipc, Control, ()>,
    control_seq: u64,
    learner_hello: Publisher<Ipc, Hello, ()>,
    turns: Subscriber<Ipc, [u8], TurnRecordHeader>,
    ends: Subscriber<Ipc, EpisodeEnd, ()>,
    heartbeats: Subscriber<Ipc, Heartbeat, ()>,
    hellos: Subscriber<Ipc, Hello, ()>,
    proofs: Subscriber<Ipc, HelloProof, ()>,
    /// Proofs not yet matched by a hello, by (actor id, pid).
    pending_proofs: HashMap<(u32, u32), HelloProof>,
    listeners: Vec<Listener<Ipc>>,
    waitset: WaitSet<Ipc>,
}

/// A listener wait's result, with an interruption by a signal taken as a wake-up: a stopped
/// process that is continued sees its waits fail so (signal(7), "interruption of system calls
/// by stop signals"), and that must cost it nothing.
fn unless_interrupted(
    r: Result<u64, ListenerWaitError>,
    op: &'static str,
) -> Result<(), TransportError> {
    match r {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(iox_err(op)(e)),
    }
}

impl IoxLearner {
    pub(crate) fn new(cfg: &TransportConfig) -> Result<Self, TransportError> {
        cleanup_stale(cfg)?;
        let c = iox_config(cfg)?;
        let names = ServiceNames::for_run(&cfg.run_id)?;
        let s = Sizes::of(cfg);
        let node = node(&c, "learner")?;
        let policy = policy_service(&node, &names.policy, &s)?
            .publisher_builder()
            .initial_max_slice_len(cfg.max_snapshot_bytes)
            .max_loaned_samples(1)
            .create()
            .map_err(iox_err("policy publisher"))?;
        let control = down_service::<Control>(&node, &names.control, &s, 4)?
            .publisher_builder()
            .create()
            .map_err(iox_err("control publisher"))?;
        let learner_hello = down_service::<Hello>(&node, &names.learner_hello, &s, 1)?
            .publisher_builder()
            .create()
            .map_err(iox_err("hello publisher"))?;
        let hello = cfg.hello(Role::Learner, 0);
        learner_hello
            .send_copy(hello)
            .map_err(send_err("learner hello"))?;
        let turns = subscriber!(turn_service(&node, &names.turns, &s)?);
        let ends = subscriber!(up_service::<EpisodeEnd>(
            &node,
            &names.episode_ends,
            &s,
            false
        )?);
        let heartbeats = subscriber!(up_service::<Heartbeat>(&node, &names.heartbeat, &s, true)?);
        let hellos = subscriber!(up_service::<Hello>(&node, &names.hello, &s, false)?);
        let proofs = subscriber!(up_service::<HelloProof>(
            &node,
            &names.hello_proof,
            &s,
            false
        )?);
        let listeners = [
            &names.turns,
            &names.episode_ends,
            &names.heartbeat,
            &names.hello,
        ]
        .into_iter()
        .map(|n| listener(&node, n, &s))
        .collect::<Result<Vec<_>, _>>()?;
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(iox_err("waitset create"))?;
        Ok(Self {
            cfg: cfg.clone(),
            names,
            sizes: s,
            node,
            hello,
            tasks: HashMap::new(),
            task_factories: HashMap::new(),
            policy,
            control,
            control_seq: 0,
            learner_hello,
            turns,
            ends,
            heartbeats,
            hellos,
            proofs,
            pending_proofs: HashMap::new(),
            listeners,
            waitset,
        })
    }
}

impl LearnerEndpoint for IoxLearner {
    fn kind(&self) -> TransportKind {
        TransportKind::Iceoryx2
    }

    fn actor_config(&self) -> TransportConfig {
        self.cfg.clone()
    }

    fn send_task(&mut self, actor_id: u32, task: &TaskAssignment) -> Result<(), TransportError> {
        if !self.tasks.contains_key(&actor_id) {
            let name = self.names.tasks_for(actor_id);
            let f = task_service(&self.node, &name, &self.sizes)?;
            let p = f
                .publisher_builder()
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .create()
                .map_err(iox_err("task publisher"))?;
            let n = notifier(&self.node, &name, &self.sizes)?;
            self.task_factories.insert(actor_id, f);
            self.tasks.insert(actor_id, (p, n));
        }
        let (p, n) = &self.tasks[&actor_id];
        let delivered = p.send_copy(*task).map_err(send_err("tasks"))?;
        if delivered == 0 {
            return Err(TransportError::NotDelivered { actor_id });
        }
        notify(n)
    }

    fn publish_policy_raw(
        &mut self,
        header: &PolicySnapshotHeader,
        bytes: &[u8],
    ) -> Result<(), TransportError> {
        TransportError::check_size("policy snapshot", bytes.len(), self.cfg.max_snapshot_bytes)?;
        let mut s = self
            .policy
            .loan_slice_uninit(bytes.len())
            .map_err(iox_err("policy loan"))?;
        *s.user_header_mut() = *header;
        s.write_from_slice(bytes)
            .send()
            .map_err(send_err("policy"))?;
        Ok(())
    }

    fn publish_control(&mut self, command: ControlCommand) -> Result<Control, TransportError> {
        self.control_seq += 1;
        let c = Control::new(self.control_seq, command);
        self.control.send_copy(c).map_err(send_err("control"))?;
        Ok(c)
    }

    fn poll(
        &mut self,
        on_event: &mut dyn FnMut(LearnerEvent<'_>),
    ) -> Result<usize, TransportError> {
        // Deliver history (newest snapshot, learner hello, controls) to subscribers that joined.
        self.policy
            .update_connections()
            .map_err(iox_err("policy update_connections"))?;
        self.learner_hello
            .update_connections()
            .map_err(iox_err("hello update_connections"))?;
        self.control
            .update_connections()
            .map_err(iox_err("control update_connections"))?;
        let mut n = 0;
        // Hellos before proofs: an actor sends its proof first, so every proof of a hello
        // taken here is in the proof queue by now.
        let mut hellos = Vec::new();
        while let Some(s) = self.hellos.receive().map_err(iox_err("receive hello"))? {
            hellos.push(*s.payload());
        }
        while let Some(s) = self
            .proofs
            .receive()
            .map_err(iox_err("receive hello proof"))?
        {
            let p = *s.payload();
            // Bounded: proofs without hellos (a forger's) cannot grow the map.
            if self.pending_proofs.len() >= 4 * self.sizes.actors {
                self.pending_proofs.clear();
            }
            self.pending_proofs.insert((p.actor_id, p.pid), p);
        }
        for hello in hellos {
            n += 1;
            let proof = self.pending_proofs.remove(&(hello.actor_id, hello.pid));
            let checked = check_hello(&self.hello, &hello).and_then(|()| {
                let secret = self.cfg.secret.as_deref();
                crate::proof::check(secret, &self.cfg.run_id, &hello, proof.as_ref())
            });
            match checked {
                Ok(()) => on_event(LearnerEvent::Hello(hello)),
                Err(error) => on_event(LearnerEvent::HelloRefused { hello, error }),
            }
        }
        // Episode ends are taken before the turn records and handed on after them. An actor
        // publishes an episode's turns before its end, but the two streams have no order
        // between them: draining turns first let an end published meanwhile overtake its last
        // turns. Every turn published before an end taken here is in the turn queue now.
        let mut ends = Vec::new();
        while let Some(s) = self
            .ends
            .receive()
            .map_err(iox_err("receive episode end"))?
        {
            ends.push(*s.payload());
        }
        while let Some(s) = self.turns.receive().map_err(iox_err("receive turn"))? {
            n += 1;
            let header = s.user_header();
            let frame = s.payload();
            header.check_frame(frame)?;
            on_event(LearnerEvent::Turn(TurnRef { header, frame }));
        }
        for end in ends {
            n += 1;
            on_event(LearnerEvent::EpisodeEnd(end));
        }
        while let Some(s) = self
            .heartbeats
            .receive()
            .map_err(iox_err("receive heartbeat"))?
        {
            n += 1;
            on_event(LearnerEvent::Heartbeat(*s.payload()));
        }
        Ok(n)
    }

    fn wait(&mut self, timeout: Duration) -> Result<bool, TransportError> {
        let deadline = Instant::now() + timeout;
        if spin(self.cfg.spin_wait, deadline, || self.has_data())? {
            return Ok(true);
        }
        loop {
            if self.has_data()? {
                return Ok(true);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(false);
            }
            // Sliced, with the queues checked between slices: a missed wake-up costs at most
            // one slice instead of the whole timeout.
            if self.wait_once(left.min(WAIT_SLICE))? {
                return Ok(true);
            }
        }
    }
}

impl IoxLearner {
    fn has_data(&self) -> Result<bool, TransportError> {
        let f = || iox_err("has_samples");
        Ok(self.turns.has_samples().map_err(f())?
            || self.ends.has_samples().map_err(f())?
            || self.heartbeats.has_samples().map_err(f())?
            || self.hellos.has_samples().map_err(f())?)
    }

    /// One WaitSet wait on the four listeners; true if one fired.
    fn wait_once(&mut self, timeout: Duration) -> Result<bool, TransportError> {
        let mut fired = false;
        {
            let guards = self
                .listeners
                .iter()
                .map(|l| self.waitset.attach_notification(l))
                .collect::<Result<Vec<_>, _>>()
                .map_err(iox_err("waitset attach"))?;
            self.waitset
                .wait_and_process_once_with_timeout(
                    |_| {
                        fired = true;
                        CallbackProgression::Stop
                    },
                    timeout,
                )
                .map_err(iox_err("waitset wait"))?;
            drop(guards);
        }
        // Drain the notifications before the caller polls: data is always written before its
        // notification, so nothing is lost, and a stale notification cannot wake us again.
        for l in &self.listeners {
            unless_interrupted(l.try_wait(|_| {}), "listener drain")?;
        }
        Ok(fired)
    }
}

/// An actor's iceoryx2 endpoint.
pub(crate) struct IoxActor {
    actor_id: u32,
    max_frame_bytes: usize,
    send_timeout: Duration,
    spin_wait: Duration,
    hello: Hello,
    learner_hello_checked: bool,
    last_policy: Option<u64>,
    last_control: u64,
    // Field order is drop order: ports before the node.
    tasks: Subscriber<Ipc, TaskAssignment, ()>,
    task_listener: Listener<Ipc>,
    policy: Subscriber<Ipc, [u8], PolicySnapshotHeader>,
    control: Subscriber<Ipc, Control, ()>,
    learner_hello: Subscriber<Ipc, Hello, ()>,
    turns: Publisher<Ipc, [u8], TurnRecordHeader>,
    turns_n: Notifier<Ipc>,
    ends: Publisher<Ipc, EpisodeEnd, ()>,
    ends_n: Notifier<Ipc>,
    heartbeats: Publisher<Ipc, Heartbeat, ()>,
    heartbeats_n: Notifier<Ipc>,
    hellos: Publisher<Ipc, Hello, ()>,
    hellos_n: Notifier<Ipc>,
    proofs: Publisher<Ipc, HelloProof, ()>,
    secret: Option<String>,
    run_id: String,
    _node: Node<Ipc>,
}

impl IoxActor {
    pub(crate) fn new(cfg: &TransportConfig, actor_id: u32) -> Result<Self, TransportError> {
        let c = iox_config(cfg)?;
        let names = ServiceNames::for_run(&cfg.run_id)?;
        let s = Sizes::of(cfg);
        let node = node(&c, &format!("actor-{actor_id}"))?;
        let task_name = names.tasks_for(actor_id);
        let tasks = subscriber!(task_service(&node, &task_name, &s)?);
        let task_listener = listener(&node, &task_name, &s)?;
        let policy = subscriber!(policy_service(&node, &names.policy, &s)?);
        let control = subscriber!(down_service::<Control>(&node, &names.control, &s, 4)?);
        let learner_hello = subscriber!(down_service::<Hello>(&node, &names.learner_hello, &s, 1)?);
        let turns = turn_service(&node, &names.turns, &s)?
            .publisher_builder()
            .initial_max_slice_len(cfg.max_frame_bytes)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(bounded_retry(cfg.send_timeout))
            .create()
            .map_err(iox_err("turn publisher"))?;
        let t = cfg.send_timeout;
        let ends =
            lossless_up_publisher(&node, &names.episode_ends, &s, t, "episode-end publisher")?;
        let hellos = lossless_up_publisher(&node, &names.hello, &s, t, "hello publisher")?;
        let proofs =
            lossless_up_publisher(&node, &names.hello_proof, &s, t, "hello proof publisher")?;
        let heartbeats = up_service::<Heartbeat>(&node, &names.heartbeat, &s, true)?
            .publisher_builder()
            .create()
            .map_err(iox_err("heartbeat publisher"))?;
        let mut me = Self {
            actor_id,
            max_frame_bytes: cfg.max_frame_bytes,
            send_timeout: cfg.send_timeout,
            spin_wait: cfg.spin_wait,
            hello: cfg.hello(Role::Actor, actor_id),
            learner_hello_checked: false,
            last_policy: None,
            last_control: 0,
            tasks,
            task_listener,
            policy,
            control,
            learner_hello,
            turns,
            turns_n: notifier(&node, &names.turns, &s)?,
            ends,
            ends_n: notifier(&node, &names.episode_ends, &s)?,
            heartbeats,
            heartbeats_n: notifier(&node, &names.heartbeat, &s)?,
            hellos,
            hellos_n: notifier(&node, &names.hello, &s)?,
            proofs,
            secret: cfg.secret.clone(),
            run_id: cfg.run_id.clone(),
            _node: node,
        };
        me.check_learner_hello()?;
        let hello = me.hello;
        me.send_hello(&hello)?;
        Ok(me)
    }

    /// Checks the learner's hello once it has arrived; refuses a mismatched learner.
    fn check_learner_hello(&mut self) -> Result<(), TransportError> {
        if self.learner_hello_checked {
            return Ok(());
        }
        while let Some(s) = self
            .learner_hello
            .receive()
            .map_err(iox_err("receive hello"))?
        {
            check_hello(&self.hello, s.payload())?;
            self.learner_hello_checked = true;
        }
        Ok(())
    }
}

impl ActorEndpoint for IoxActor {
    fn actor_id(&self) -> u32 {
        self.actor_id
    }

    fn send_hello(&mut self, hello: &Hello) -> Result<(), TransportError> {
        let proof = crate::proof::prove(self.secret.as_deref(), &self.run_id, hello);
        self.proofs
            .send_copy(proof)
            .map_err(send_err("hello proof"))?;
        self.hellos.send_copy(*hello).map_err(send_err("hello"))?;
        notify(&self.hellos_n)
    }

    fn try_recv_task(&mut self) -> Result<Option<TaskAssignment>, TransportError> {
        self.check_learner_hello()?;
        Ok(self
            .tasks
            .receive()
            .map_err(iox_err("receive task"))?
            .map(|s| *s.payload()))
    }

    fn recv_task(&mut self, timeout: Duration) -> Result<Option<TaskAssignment>, TransportError> {
        let deadline = Instant::now() + timeout;
        let mut got = None;
        if spin(self.spin_wait, deadline, || {
            got = self.try_recv_task()?;
            Ok(got.is_some())
        })? {
            return Ok(got);
        }
        loop {
            if let Some(t) = self.try_recv_task()? {
                return Ok(Some(t));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            // Sliced: under load a wake-up has been seen to go missing (the task sat in the
            // queue while the listener slept on), so never trust one notification for long.
            let slice = left.min(WAIT_SLICE);
            // Interrupted, the loop checks the queue and waits again.
            unless_interrupted(self.task_listener.timed_wait(|_| {}, slice), "task wait")?;
        }
    }

    fn latest_policy(&mut self) -> Result<Option<PolicySnapshot>, TransportError> {
        self.check_learner_hello()?;
        let mut newest = None;
        while let Some(s) = self.policy.receive().map_err(iox_err("receive policy"))? {
            let header = *s.user_header();
            if self.last_policy.is_some_and(|v| header.version <= v) {
                continue;
            }
            // Mark it seen first: a corrupt snapshot is refused once, not on every call.
            self.last_policy = Some(header.version);
            header.verify(s.payload())?;
            newest = Some(PolicySnapshot {
                header,
                bytes: s.payload().to_vec(),
            });
        }
        Ok(newest)
    }

    fn try_recv_control(&mut self) -> Result<Option<Control>, TransportError> {
        while let Some(s) = self.control.receive().map_err(iox_err("receive control"))? {
            let c = *s.payload();
            if c.seq > self.last_control {
                self.last_control = c.seq;
                return Ok(Some(c));
            }
        }
        Ok(None)
    }

    fn send_turn(&mut self, header: &TurnRecordHeader, frame: &[u8]) -> Result<(), TransportError> {
        header.check_frame(frame)?;
        TransportError::check_size("frame", frame.len(), self.max_frame_bytes)?;
        let turns = &self.turns;
        send_until_delivered(
            "turn record",
            self.send_timeout,
            || {
                let _ = turns.update_connections();
            },
            || {
                let mut s = turns
                    .loan_slice_uninit(frame.len())
                    .map_err(iox_err("turn loan"))?;
                *s.user_header_mut() = *header;
                s.write_from_slice(frame).send().map_err(send_err("turns"))
            },
        )?;
        notify(&self.turns_n)
    }

    fn send_episode_end(&mut self, end: &EpisodeEnd) -> Result<(), TransportError> {
        let ends = &self.ends;
        send_until_delivered(
            "episode end",
            self.send_timeout,
            || {
                let _ = ends.update_connections();
            },
            || ends.send_copy(*end).map_err(send_err("episode-ends")),
        )?;
        notify(&self.ends_n)
    }

    fn send_heartbeat(&mut self, heartbeat: &Heartbeat) -> Result<(), TransportError> {
        self.heartbeats
            .send_copy(*heartbeat)
            .map_err(send_err("heartbeat"))?;
        notify(&self.heartbeats_n)
    }
}

#[cfg(test)]
mod root_tests {
    use super::secure_root;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn a_root_is_made_private_and_a_writable_one_refused() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("a/b/iox");
        secure_root(&root).unwrap();
        let mode = std::fs::metadata(&root).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700);
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = secure_root(&root).unwrap_err().to_string();
        assert!(e.contains("lets other users write"), "{e}");
        // A world-writable ancestor without the sticky bit.
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o700)).unwrap();
        let parent = dir.path().join("a");
        std::fs::set_permissions(&parent, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = secure_root(&root).unwrap_err().to_string();
        assert!(e.contains("ancestor"), "{e}");
        // With the sticky bit (as /tmp has) it is fine.
        std::fs::set_permissions(&parent, std::fs::Permissions::from_mode(0o1777)).unwrap();
        secure_root(&root).unwrap();
    }
}
