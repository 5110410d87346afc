//! The HTTP/JSON baseline (the ActiveVLN paper's design): the learner runs a `tiny_http` server,
//! actors talk to it with `ureq` over keep-alive connections. Frames travel as base64 PNG inside
//! JSON (PNG at the `image` crate's fast compression); snapshots as a raw octet-stream body with
//! the header in `x-` headers. Worker threads on the learner decode requests in parallel.
//!
//! Routes: `GET/POST /hello`, `GET /tasks/<actor>?wait_ms=N` (long poll), `POST /turns`,
//! `POST /episode-ends`, `POST /heartbeat`, `GET /policy?after=V`, `GET /control?after=SEQ`.
//!
//! With a run secret ([`TransportConfig::secret`]) every request must carry it as a bearer
//! token; others get 401 before their body is read. Bodies are capped per route (a turn: its
//! largest frame as base64 PNG; the rest 64 KiB), refused with 413 before reading when the
//! declared length is over, and long polls are held at most 5 s and one per actor id (ids
//! below `max_actors`), so long polls never hold more than `max_actors` of the
//! `max_actors + 4` workers, and a flood from outside the run costs a worker a few
//! microseconds per request, not the run.
//!
//! Sessions: an accepted `POST /hello` is answered with a fresh random session token for its
//! actor id. Turns, episode ends, heartbeats and task polls of actor N must carry N's token in
//! `X-Actor-Session`, or get 403. A hello for an id whose session is live (a request within
//! [`SESSION_LIVE`], or a long poll held) is refused with 423 unless it carries that session's
//! token: a process holding the run secret can neither speak for nor take over a live actor;
//! a restarted actor takes its id over once its dead predecessor has been silent that long.

use std::collections::{HashMap, VecDeque};
use std::io::{Cursor, Read};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use base64::Engine;
use base64::engine::general_purpose::STANDARD as B64;
use image::codecs::png::{PngDecoder, PngEncoder};
use image::{ExtendedColorType, ImageDecoder, ImageEncoder};
use serde::{Deserialize, Serialize};
use shm_schema::{
    Control, ControlCommand, EpisodeEnd, Heartbeat, Hello, PolicySnapshotHeader, Role,
    TaskAssignment, TurnRecordHeader, check_hello,
};

use crate::{
    ActorEndpoint, LearnerEndpoint, LearnerEvent, OwnedLearnerEvent, PolicySnapshot,
    TransportConfig, TransportError, TransportKind,
};

/// Longest a task long-poll is held on the server.
const MAX_LONG_POLL: Duration = Duration::from_secs(5);
/// Largest body of a request other than a turn record.
const MAX_SMALL_BODY: usize = 64 << 10;

#[derive(Serialize, Deserialize)]
struct TurnJson {
    header: TurnRecordHeader,
    png_b64: String,
}

fn color_type(channels: u32) -> Result<ExtendedColorType, TransportError> {
    match channels {
        1 => Ok(ExtendedColorType::L8),
        3 => Ok(ExtendedColorType::Rgb8),
        4 => Ok(ExtendedColorType::Rgba8),
        c => Err(TransportError::Protocol(format!(
            "cannot PNG-encode {c} channels"
        ))),
    }
}

/// PNG-encodes then base64-encodes a frame.
fn encode_frame(h: &TurnRecordHeader, frame: &[u8]) -> Result<String, TransportError> {
    let mut png = Vec::with_capacity(frame.len() / 2);
    PngEncoder::new(&mut png)
        .write_image(
            frame,
            h.frame_width,
            h.frame_height,
            color_type(h.frame_channels)?,
        )
        .map_err(|e| TransportError::Protocol(format!("png encode: {e}")))?;
    Ok(B64.encode(png))
}

fn decode_frame(h: &TurnRecordHeader, b64: &str) -> Result<Vec<u8>, TransportError> {
    let png = B64
        .decode(b64)
        .map_err(|e| TransportError::Protocol(format!("base64: {e}")))?;
    let dec = PngDecoder::new(Cursor::new(png))
        .map_err(|e| TransportError::Protocol(format!("png decode: {e}")))?;
    let (w, hgt) = dec.dimensions();
    if (w, hgt) != (h.frame_width, h.frame_height) {
        return Err(TransportError::Protocol(format!(
            "png is {w}x{hgt}, header says {}x{}",
            h.frame_width, h.frame_height
        )));
    }
    let mut out = vec![0; dec.total_bytes() as usize];
    dec.read_image(&mut out)
        .map_err(|e| TransportError::Protocol(format!("png decode: {e}")))?;
    h.check_frame(&out)?;
    Ok(out)
}

#[derive(Default)]
struct State {
    tasks: HashMap<u32, VecDeque<TaskAssignment>>,
    policy: Option<(PolicySnapshotHeader, Arc<Vec<u8>>)>,
    controls: Vec<Control>,
    events: VecDeque<OwnedLearnerEvent>,
    /// Actors with a task long poll held now: one each, so long polls hold at most
    /// `max_actors` of the `max_actors + 4` workers whoever sends them.
    polling: std::collections::HashSet<u32>,
    /// Each actor id's session: the token its accepted hello was answered with, and when a
    /// request of that session last came.
    sessions: HashMap<u32, Session>,
}

/// An actor id's session.
struct Session {
    token: String,
    last_seen: Instant,
}

/// How long after its last request a session counts as live: a hello for its id without its
/// token is refused until then (423), so that no other process takes a live actor's tasks; a
/// restarted actor's hello waits out its dead predecessor's window (its connect retries).
pub const SESSION_LIVE: Duration = Duration::from_secs(5);

struct Shared {
    state: Mutex<State>,
    tasks_cv: Condvar,
    events_cv: Condvar,
    hello: Hello,
    max_frame_bytes: usize,
    max_actors: usize,
    stop: AtomicBool,
    /// `Bearer <secret>` every request must carry, when the run has a secret.
    expected_auth: Option<String>,
    /// Requests refused for a missing or wrong secret.
    refused: std::sync::atomic::AtomicU64,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn push_event(&self, e: OwnedLearnerEvent) {
        self.lock().events.push_back(e);
        self.events_cv.notify_all();
    }
}

type Reply = tiny_http::Response<Cursor<Vec<u8>>>;

fn text(code: u16, body: &str) -> Reply {
    tiny_http::Response::from_string(body).with_status_code(code)
}

fn json<T: Serialize>(v: &T) -> Reply {
    let body = serde_json::to_vec(v).unwrap_or_default();
    tiny_http::Response::from_data(body).with_header(
        tiny_http::Header::from_bytes(&b"Content-Type"[..], &b"application/json"[..])
            .unwrap_or_else(|_| unreachable_header()),
    )
}

fn unreachable_header() -> tiny_http::Header {
    // Only reached if a constant header fails to parse, which it does not.
    tiny_http::Header::from_bytes(&b"X-Invalid"[..], &b"1"[..]).unwrap_or_else(|_| {
        panic!("constant header must parse");
    })
}

fn header(name: &str, v: u64) -> tiny_http::Header {
    tiny_http::Header::from_bytes(name.as_bytes(), v.to_string().as_bytes())
        .unwrap_or_else(|_| unreachable_header())
}

fn query_u64(url: &str, key: &str) -> Option<u64> {
    let q = url.split_once('?')?.1;
    q.split('&').find_map(|kv| {
        let (k, v) = kv.split_once('=')?;
        (k == key).then(|| v.parse().ok()).flatten()
    })
}

/// The JSON body, refused with 413 above `limit` bytes (before reading when it says so).
fn body_json<T: for<'de> Deserialize<'de>>(
    req: &mut tiny_http::Request,
    limit: usize,
) -> Result<T, Reply> {
    let too_big = || text(413, &format!("body over {limit} bytes"));
    if req.body_length().is_some_and(|n| n > limit) {
        return Err(too_big());
    }
    let mut buf = Vec::new();
    (req.as_reader().take(limit as u64 + 1))
        .read_to_end(&mut buf)
        .map_err(|e| text(400, &e.to_string()))?;
    if buf.len() > limit {
        return Err(too_big());
    }
    serde_json::from_slice(&buf).map_err(|e| text(400, &format!("bad json: {e}")))
}

/// The header an actor's session token travels in.
const SESSION_HEADER: &str = "X-Actor-Session";

/// The value of the request's header `name`.
fn header_bytes<'r>(req: &'r tiny_http::Request, name: &'static str) -> Option<&'r [u8]> {
    (req.headers().iter())
        .find(|h| h.field.equiv(name))
        .map(|h| h.value.as_str().as_bytes())
}

fn not_in_session(actor: u32) -> Reply {
    text(
        403,
        &format!("not actor {actor}'s session: send the token its hello was answered with"),
    )
}

/// Equal bytes, in time independent of where they differ.
fn same_secret(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

impl Shared {
    /// Whether `req` carries the run's secret (always, without one); a refusal is logged
    /// (the first and every 100th, naming the peer).
    fn authorized(&self, req: &tiny_http::Request) -> bool {
        let Some(want) = &self.expected_auth else {
            return true;
        };
        if header_bytes(req, "Authorization").is_some_and(|g| same_secret(g, want.as_bytes())) {
            return true;
        }
        let n = self.refused.fetch_add(1, Ordering::Relaxed) + 1;
        if n == 1 || n.is_multiple_of(100) {
            tracing::warn!(
                peer = ?req.remote_addr(),
                url = req.url(),
                "refused a request without the run's secret ({n} so far)"
            );
        }
        false
    }

    /// Whether `req` carries the session token of `actor`'s newest accepted hello (the
    /// session is then seen alive now).
    fn in_session(&self, req: &tiny_http::Request, actor: u32) -> bool {
        let mut st = self.lock();
        match (
            st.sessions.get_mut(&actor),
            header_bytes(req, SESSION_HEADER),
        ) {
            (Some(s), Some(given)) if same_secret(given, s.token.as_bytes()) => {
                s.last_seen = Instant::now();
                true
            }
            _ => false,
        }
    }

    /// The session token for a hello of `actor` that passed the schema check: the session's own
    /// when `req` carries it (a repeated hello), a fresh one when the id has no live session
    /// (a first start, or a restart after the old process fell silent); `Err` with the reply
    /// refusing a takeover of a live session.
    fn open_session(&self, req: &tiny_http::Request, actor: u32) -> Result<String, Reply> {
        let mut st = self.lock();
        let polling = st.polling.contains(&actor);
        if let Some(s) = st.sessions.get_mut(&actor) {
            let own = header_bytes(req, SESSION_HEADER)
                .is_some_and(|given| same_secret(given, s.token.as_bytes()));
            if own {
                s.last_seen = Instant::now();
                return Ok(s.token.clone());
            }
            let quiet = s.last_seen.elapsed();
            if polling || quiet < SESSION_LIVE {
                return Err(text(
                    423,
                    &format!(
                        "actor {actor}'s session is live (heard from {:.1} s ago): another process \
                         may take the id over after {} s of silence",
                        quiet.as_secs_f64(),
                        SESSION_LIVE.as_secs()
                    ),
                ));
            }
        }
        // A session token: 128 random bits.
        let token = crate::random_hex(16)
            .map_err(|e| text(500, &format!("drawing a session token: {e}")))?;
        let session = Session {
            token: token.clone(),
            last_seen: Instant::now(),
        };
        st.sessions.insert(actor, session);
        Ok(token)
    }

    /// The largest body of a turn record: its largest frame as base64 of a PNG (which can
    /// exceed the raw bytes on noise) plus the header.
    fn max_turn_body(&self) -> usize {
        self.max_frame_bytes * 3 / 2 + MAX_SMALL_BODY
    }
}

fn handle(sh: &Shared, mut req: tiny_http::Request) {
    let url = req.url().to_owned();
    let path = url.split('?').next().unwrap_or("").to_owned();
    let method = req.method().clone();
    use tiny_http::Method::{Get, Post};
    if !sh.authorized(&req) {
        let _ = req.respond(text(401, "missing or wrong run secret"));
        return;
    }
    let small = MAX_SMALL_BODY;
    let reply: Reply = match (&method, path.as_str()) {
        (Get, "/hello") => json(&sh.hello),
        (Post, "/hello") => match body_json::<Hello>(&mut req, small) {
            Ok(hello) if hello.actor_id as usize >= sh.max_actors => {
                text(400, "actor id out of range")
            }
            Ok(hello) => match check_hello(&sh.hello, &hello) {
                Ok(()) => match sh.open_session(&req, hello.actor_id) {
                    Ok(token) => {
                        sh.push_event(OwnedLearnerEvent::Hello(hello));
                        text(200, &token)
                    }
                    Err(refused) => refused,
                },
                Err(error) => {
                    let msg = error.to_string();
                    sh.push_event(OwnedLearnerEvent::HelloRefused { hello, error });
                    text(409, &msg)
                }
            },
            Err(r) => r,
        },
        (Post, "/turns") => match body_json::<TurnJson>(&mut req, sh.max_turn_body()) {
            Ok(t) if !sh.in_session(&req, t.header.actor_id) => not_in_session(t.header.actor_id),
            Ok(t) if t.header.frame_len() > sh.max_frame_bytes => text(413, "frame too large"),
            Ok(t) => match decode_frame(&t.header, &t.png_b64) {
                Ok(frame) => {
                    sh.push_event(OwnedLearnerEvent::Turn {
                        header: t.header,
                        frame,
                    });
                    text(200, "ok")
                }
                Err(e) => text(400, &e.to_string()),
            },
            Err(r) => r,
        },
        (Post, "/episode-ends") => match body_json::<EpisodeEnd>(&mut req, small) {
            Ok(e) if !sh.in_session(&req, e.actor_id) => not_in_session(e.actor_id),
            Ok(e) => {
                sh.push_event(OwnedLearnerEvent::EpisodeEnd(e));
                text(200, "ok")
            }
            Err(r) => r,
        },
        (Post, "/heartbeat") => match body_json::<Heartbeat>(&mut req, small) {
            Ok(h) if !sh.in_session(&req, h.actor_id) => not_in_session(h.actor_id),
            Ok(h) => {
                sh.push_event(OwnedLearnerEvent::Heartbeat(h));
                text(200, "ok")
            }
            Err(r) => r,
        },
        (Get, p) if p.starts_with("/tasks/") => match p["/tasks/".len()..].parse::<u32>() {
            Ok(actor) if actor as usize >= sh.max_actors => text(400, "actor id out of range"),
            Ok(actor) if !sh.in_session(&req, actor) => not_in_session(actor),
            Ok(actor) => {
                let mut wait = Duration::from_millis(query_u64(&url, "wait_ms").unwrap_or(0))
                    .min(MAX_LONG_POLL);
                let mut st = sh.lock();
                // A second long poll for the same actor is answered at once.
                let holds = !wait.is_zero() && st.polling.insert(actor);
                if !holds {
                    wait = Duration::ZERO;
                }
                let deadline = Instant::now() + wait;
                let reply = loop {
                    if let Some(t) = st.tasks.get_mut(&actor).and_then(|q| q.pop_front()) {
                        break json(&t);
                    }
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() || sh.stop.load(Ordering::Relaxed) {
                        break text(204, "");
                    }
                    st = sh
                        .tasks_cv
                        .wait_timeout(st, left)
                        .unwrap_or_else(|p| p.into_inner())
                        .0;
                };
                if holds {
                    st.polling.remove(&actor);
                }
                reply
            }
            Err(_) => text(400, "bad actor id"),
        },
        (Get, "/policy") => {
            let after = query_u64(&url, "after");
            let snap = sh.lock().policy.clone();
            match snap {
                Some((h, bytes)) if after.is_none_or(|a| h.version > a) => {
                    tiny_http::Response::from_data(bytes.as_ref().clone())
                        .with_header(header("x-version", h.version))
                        .with_header(header("x-byte-len", h.byte_len))
                        .with_header(header("x-checksum", h.checksum))
                        .with_header(header("x-shape-hash", h.model_shape_hash))
                }
                _ => text(204, ""),
            }
        }
        (Get, "/control") => {
            let after = query_u64(&url, "after").unwrap_or(0);
            let list: Vec<Control> = sh
                .lock()
                .controls
                .iter()
                .filter(|c| c.seq > after)
                .copied()
                .collect();
            json(&list)
        }
        _ => text(404, "no such route"),
    };
    // A client that went away is not the server's problem.
    let _ = req.respond(reply);
}

/// The learner's HTTP endpoint: a server and its worker threads.
pub(crate) struct HttpLearner {
    cfg: TransportConfig,
    shared: Arc<Shared>,
    server: Arc<tiny_http::Server>,
    workers: Vec<JoinHandle<()>>,
    control_seq: u64,
}

impl HttpLearner {
    pub(crate) fn new(cfg: &TransportConfig) -> Result<Self, TransportError> {
        let server = tiny_http::Server::http(&cfg.http_addr).map_err(|e| TransportError::Http {
            op: "bind",
            detail: format!("{}: {e}", cfg.http_addr),
        })?;
        let addr = server
            .server_addr()
            .to_ip()
            .ok_or_else(|| TransportError::Config("http server is not on an IP socket".into()))?;
        let mut cfg = cfg.clone();
        cfg.http_addr = addr.to_string();
        let server = Arc::new(server);
        let shared = Arc::new(Shared {
            state: Mutex::new(State::default()),
            tasks_cv: Condvar::new(),
            events_cv: Condvar::new(),
            hello: cfg.hello(Role::Learner, 0),
            max_frame_bytes: cfg.max_frame_bytes,
            max_actors: cfg.max_actors,
            stop: AtomicBool::new(false),
            expected_auth: cfg.secret.as_ref().map(|s| format!("Bearer {s}")),
            refused: 0.into(),
        });
        // Long polls hold a worker each, so there is one per actor plus some for the rest.
        let n_workers = cfg.max_actors + 4;
        let workers = (0..n_workers)
            .map(|_| {
                let (server, shared) = (server.clone(), shared.clone());
                std::thread::spawn(move || {
                    while !shared.stop.load(Ordering::Relaxed) {
                        match server.recv_timeout(Duration::from_millis(100)) {
                            Ok(Some(req)) => handle(&shared, req),
                            Ok(None) => {}
                            Err(_) => break,
                        }
                    }
                })
            })
            .collect();
        Ok(Self {
            cfg,
            shared,
            server,
            workers,
            control_seq: 0,
        })
    }
}

impl Drop for HttpLearner {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        self.shared.tasks_cv.notify_all();
        self.server.unblock();
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

impl LearnerEndpoint for HttpLearner {
    fn kind(&self) -> TransportKind {
        TransportKind::Http
    }

    fn actor_config(&self) -> TransportConfig {
        self.cfg.clone()
    }

    fn send_task(&mut self, actor_id: u32, task: &TaskAssignment) -> Result<(), TransportError> {
        self.shared
            .lock()
            .tasks
            .entry(actor_id)
            .or_default()
            .push_back(*task);
        self.shared.tasks_cv.notify_all();
        Ok(())
    }

    fn publish_policy_raw(
        &mut self,
        header: &PolicySnapshotHeader,
        bytes: &[u8],
    ) -> Result<(), TransportError> {
        TransportError::check_size("policy snapshot", bytes.len(), self.cfg.max_snapshot_bytes)?;
        let bytes = Arc::new(bytes.to_vec());
        self.shared.lock().policy = Some((*header, bytes));
        Ok(())
    }

    fn publish_control(&mut self, command: ControlCommand) -> Result<Control, TransportError> {
        self.control_seq += 1;
        let c = Control::new(self.control_seq, command);
        self.shared.lock().controls.push(c);
        Ok(c)
    }

    fn poll(
        &mut self,
        on_event: &mut dyn FnMut(LearnerEvent<'_>),
    ) -> Result<usize, TransportError> {
        let events = std::mem::take(&mut self.shared.lock().events);
        let n = events.len();
        for e in &events {
            on_event(e.as_event());
        }
        Ok(n)
    }

    fn wait(&mut self, timeout: Duration) -> Result<bool, TransportError> {
        let st = self.shared.lock();
        let (st, _) = self
            .shared
            .events_cv
            .wait_timeout_while(st, timeout, |s| s.events.is_empty())
            .unwrap_or_else(|p| p.into_inner());
        Ok(!st.events.is_empty())
    }
}

/// An actor's HTTP endpoint: a keep-alive client.
pub(crate) struct HttpActor {
    actor_id: u32,
    base: String,
    agent: ureq::Agent,
    /// `Bearer <secret>`, sent with every request when the run has a secret.
    auth: Option<String>,
    /// The session token the learner answered this actor's hello with.
    session: Option<String>,
    max_frame_bytes: usize,
    last_policy: Option<u64>,
    last_control: u64,
    controls: VecDeque<Control>,
}

fn http_err(op: &'static str) -> impl FnOnce(ureq::Error) -> TransportError {
    move |e| match e {
        ureq::Error::Status(code, resp) => TransportError::Http {
            op,
            detail: format!("status {code}: {}", resp.into_string().unwrap_or_default()),
        },
        other => TransportError::Http {
            op,
            detail: other.to_string(),
        },
    }
}

fn io_err(op: &'static str) -> impl FnOnce(std::io::Error) -> TransportError {
    move |e| TransportError::Http {
        op,
        detail: e.to_string(),
    }
}

impl HttpActor {
    pub(crate) fn new(cfg: &TransportConfig, actor_id: u32) -> Result<Self, TransportError> {
        let agent = ureq::AgentBuilder::new()
            .timeout_connect(Duration::from_secs(5))
            .timeout(MAX_LONG_POLL + Duration::from_secs(30))
            .build();
        let mut me = Self {
            actor_id,
            base: format!("http://{}", cfg.http_addr),
            agent,
            auth: cfg.secret.as_ref().map(|s| format!("Bearer {s}")),
            session: None,
            max_frame_bytes: cfg.max_frame_bytes,
            last_policy: None,
            last_control: 0,
            controls: VecDeque::new(),
        };
        let hello = cfg.hello(Role::Actor, actor_id);
        let learner: Hello = me
            .http_get(&format!("{}/hello", me.base))
            .call()
            .map_err(http_err("get hello"))?
            .into_json()
            .map_err(io_err("get hello"))?;
        check_hello(&hello, &learner)?;
        // A restarted actor's predecessor may still hold the id's session for a few seconds.
        let deadline = Instant::now() + SESSION_LIVE + Duration::from_secs(5);
        loop {
            match me.send_hello(&hello) {
                Err(TransportError::IdInUse(_)) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(250));
                }
                other => return other.map(|()| me),
            }
        }
    }

    /// A GET of `url` with the run's secret.
    fn http_get(&self, url: &str) -> ureq::Request {
        self.authorize(self.agent.get(url))
    }

    /// A POST to `url` with the run's secret.
    fn http_post(&self, url: &str) -> ureq::Request {
        self.authorize(self.agent.post(url))
    }

    fn authorize(&self, req: ureq::Request) -> ureq::Request {
        let req = match &self.auth {
            Some(a) => req.set("Authorization", a),
            None => req,
        };
        match &self.session {
            Some(s) => req.set(SESSION_HEADER, s),
            None => req,
        }
    }

    fn post<T: Serialize>(&self, route: &str, v: &T) -> Result<(), TransportError> {
        self.http_post(&format!("{}{route}", self.base))
            .send_json(v)
            .map_err(http_err("post"))?;
        Ok(())
    }

    fn get_task(&self, wait: Duration) -> Result<Option<TaskAssignment>, TransportError> {
        let resp = self
            .http_get(&format!("{}/tasks/{}", self.base, self.actor_id))
            .query("wait_ms", &wait.as_millis().to_string())
            .call()
            .map_err(http_err("get task"))?;
        if resp.status() == 204 {
            return Ok(None);
        }
        Ok(Some(resp.into_json().map_err(io_err("get task"))?))
    }
}

impl ActorEndpoint for HttpActor {
    fn actor_id(&self) -> u32 {
        self.actor_id
    }

    fn send_hello(&mut self, hello: &Hello) -> Result<(), TransportError> {
        match self
            .http_post(&format!("{}/hello", self.base))
            .send_json(hello)
        {
            Ok(resp) => {
                let token = resp.into_string().map_err(io_err("post hello"))?;
                self.session = Some(token.trim().to_owned());
                Ok(())
            }
            // The learner refused our schema; reproduce its check locally for a typed error.
            Err(ureq::Error::Status(409, resp)) => {
                let learner = Hello::new(Role::Learner, 0, 0);
                match check_hello(&learner, hello) {
                    Err(e) => Err(e.into()),
                    Ok(()) => Err(TransportError::Protocol(
                        resp.into_string().unwrap_or_default(),
                    )),
                }
            }
            Err(ureq::Error::Status(423, resp)) => Err(TransportError::IdInUse(
                resp.into_string().unwrap_or_default(),
            )),
            Err(e) => Err(http_err("post hello")(e)),
        }
    }

    fn try_recv_task(&mut self) -> Result<Option<TaskAssignment>, TransportError> {
        self.get_task(Duration::ZERO)
    }

    fn recv_task(&mut self, timeout: Duration) -> Result<Option<TaskAssignment>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if let Some(t) = self.get_task(left.min(MAX_LONG_POLL))? {
                return Ok(Some(t));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    fn latest_policy(&mut self) -> Result<Option<PolicySnapshot>, TransportError> {
        let mut req = self.http_get(&format!("{}/policy", self.base));
        if let Some(v) = self.last_policy {
            req = req.query("after", &v.to_string());
        }
        let resp = req.call().map_err(http_err("get policy"))?;
        if resp.status() == 204 {
            return Ok(None);
        }
        let num = |name: &str| -> Result<u64, TransportError> {
            resp.header(name)
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| TransportError::Protocol(format!("policy reply lacks {name}")))
        };
        let header = PolicySnapshotHeader {
            version: num("x-version")?,
            byte_len: num("x-byte-len")?,
            checksum: num("x-checksum")?,
            model_shape_hash: num("x-shape-hash")?,
        };
        let mut bytes = Vec::with_capacity(header.byte_len as usize);
        resp.into_reader()
            .read_to_end(&mut bytes)
            .map_err(io_err("get policy"))?;
        self.last_policy = Some(header.version);
        header.verify(&bytes)?;
        Ok(Some(PolicySnapshot { header, bytes }))
    }

    fn try_recv_control(&mut self) -> Result<Option<Control>, TransportError> {
        if self.controls.is_empty() {
            let list: Vec<Control> = self
                .http_get(&format!("{}/control", self.base))
                .query("after", &self.last_control.to_string())
                .call()
                .map_err(http_err("get control"))?
                .into_json()
                .map_err(io_err("get control"))?;
            if let Some(last) = list.last() {
                self.last_control = last.seq;
            }
            self.controls.extend(list);
        }
        Ok(self.controls.pop_front())
    }

    fn send_turn(&mut self, header: &TurnRecordHeader, frame: &[u8]) -> Result<(), TransportError> {
        header.check_frame(frame)?;
        TransportError::check_size("frame", frame.len(), self.max_frame_bytes)?;
        let png_b64 = encode_frame(header, frame)?;
        self.post(
            "/turns",
            &TurnJson {
                header: *header,
                png_b64,
            },
        )
    }

    fn send_episode_end(&mut self, end: &EpisodeEnd) -> Result<(), TransportError> {
        self.post("/episode-ends", end)
    }

    fn send_heartbeat(&mut self, heartbeat: &Heartbeat) -> Result<(), TransportError> {
        self.post("/heartbeat", heartbeat)
    }
}
