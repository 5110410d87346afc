//! `learner serve`: a trained policy over HTTP, for a robot, another simulator or a Python
//! client. A client opens an episode with its instruction, sends one frame per turn and gets
//! the turn's action chunk; the server keeps each episode's KV cache, so a turn costs what it
//! costs in an actor. Episodes decode concurrently on `workers` threads; the number open, the
//! request size and the idle time are capped, and every bad request is answered with a 4xx
//! and a message (see [`protocol`] for the paths and bodies).
//!
//! Greedy decoding here is the actors' greedy evaluation: the same decoder, frames and
//! tokens, so a client that runs an episode by the actors' rules (`drive`) gets the same
//! trajectory.

pub mod episodes;
pub mod frames;
pub mod protocol;

use std::io::Read;
use std::net::SocketAddr;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use policy::actions::turn_to_primitives;
use policy::{Policy, Sampling};
use simcore::dataset::Vocab;

use episodes::{Episode, Episodes};
use frames::FrameBody;
use protocol::{ApiError, Info, OpenEpisode, Opened, StepReply};

/// The server's limits and address.
#[derive(Clone, Debug)]
pub struct ServeOptions {
    /// Where to listen (loopback unless told otherwise).
    pub addr: SocketAddr,
    /// Episodes open at once at most.
    pub max_episodes: usize,
    /// Largest request body accepted, in bytes.
    pub max_body_bytes: usize,
    /// An episode without a request for this long is closed.
    pub idle_timeout: Duration,
    /// Threads answering requests (each decodes one turn at a time).
    pub workers: usize,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self {
            addr: SocketAddr::from(([127, 0, 0, 1], 8100)),
            max_episodes: 64,
            max_body_bytes: 4 << 20,
            idle_timeout: Duration::from_secs(300),
            workers: 4,
        }
    }
}

/// What is served: a policy, the vocabulary its token ids index, and where it came from.
pub struct ServedModel {
    /// The policy (inference device).
    pub policy: Policy,
    /// The instruction vocabulary.
    pub vocab: Vocab,
    /// The checkpoint's policy version.
    pub version: u64,
    /// The checkpoint's name.
    pub checkpoint: String,
}

/// Why the server did not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The address could not be bound.
    #[error("listening on {addr}: {reason}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The system's reason.
        reason: String,
    },
    /// The vocabulary does not fit the policy.
    #[error("the vocabulary has {vocab} words but the policy's embedding has {policy}")]
    VocabMismatch {
        /// Words in the vocabulary.
        vocab: usize,
        /// The policy's `vocab_size`.
        policy: usize,
    },
}

/// A running server; dropped or [`Server::shutdown`], it stops answering.
pub struct Server {
    http: Arc<tiny_http::Server>,
    addr: SocketAddr,
    workers: Vec<JoinHandle<()>>,
}

struct Shared {
    model: ServedModel,
    episodes: Episodes,
    opts: ServeOptions,
}

impl Server {
    /// Binds `opts.addr` and starts the workers.
    pub fn start(model: ServedModel, opts: ServeOptions) -> Result<Self, ServeError> {
        let (vocab, policy) = (model.vocab.len(), model.policy.config().vocab_size);
        if vocab != policy {
            return Err(ServeError::VocabMismatch { vocab, policy });
        }
        let http = tiny_http::Server::http(opts.addr).map_err(|e| ServeError::Bind {
            addr: opts.addr,
            reason: e.to_string(),
        })?;
        let addr = http.server_addr().to_ip().unwrap_or(opts.addr);
        let http = Arc::new(http);
        let shared = Arc::new(Shared {
            episodes: Episodes::new(opts.max_episodes.max(1), opts.idle_timeout),
            model,
            opts,
        });
        let workers = (0..shared.opts.workers.max(1))
            .map(|_| {
                let (http, shared) = (http.clone(), shared.clone());
                std::thread::spawn(move || {
                    for request in http.incoming_requests() {
                        shared.answer(request);
                    }
                })
            })
            .collect();
        Ok(Self {
            http,
            addr,
            workers,
        })
    }

    /// The address it listens on (the port chosen when 0 was asked for).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Serves until the process ends.
    pub fn wait(self) {
        for w in self.workers {
            let _ = w.join();
        }
    }

    /// Stops the workers and closes the socket.
    pub fn shutdown(self) {
        self.http.unblock();
        for _ in 1..self.workers.len() {
            self.http.unblock();
        }
        for w in self.workers {
            let _ = w.join();
        }
    }
}

/// A successful answer: status and JSON body (204: none).
struct Reply {
    status: u16,
    body: String,
}

impl Reply {
    fn json(status: u16, value: &impl serde::Serialize) -> Self {
        Self {
            status,
            body: serde_json::to_string(value).unwrap_or_else(|_| "{}".to_owned()),
        }
    }
}

impl Shared {
    /// Answers one request; nothing a client sends makes it panic past this point.
    fn answer(&self, mut request: tiny_http::Request) {
        let outcome =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.route(&mut request)))
                .unwrap_or_else(|_| Err(ApiError::new(500, "internal error while decoding")));
        let (status, body) = match outcome {
            Ok(r) => (r.status, r.body),
            Err(e) => {
                tracing::debug!(status = e.status, "refused: {}", e.message);
                (e.status, e.body())
            }
        };
        let header =
            tiny_http::Header::from_bytes(&b"Content-Type"[..], &b"application/json"[..]).ok();
        let mut response = tiny_http::Response::from_string(body).with_status_code(status);
        if let Some(h) = header {
            response = response.with_header(h);
        }
        let _ = request.respond(response);
    }

    fn route(&self, request: &mut tiny_http::Request) -> Result<Reply, ApiError> {
        use tiny_http::Method::{Delete, Get, Post};
        let url = request.url().split('?').next().unwrap_or("").to_owned();
        let parts: Vec<&str> = url.trim_matches('/').split('/').collect();
        let method = request.method().clone();
        match (parts.as_slice(), &method) {
            (["v1", "info"], Get) => Ok(Reply::json(200, &self.info())),
            (["v1", "episodes"], Post) => {
                let body = self.read_body(request)?;
                self.open(&body).map(|o| Reply::json(201, &o))
            }
            (["v1", "episodes", id, "step"], Post) => {
                let body = self.read_body(request)?;
                let header = |name: &'static str| {
                    (request.headers().iter())
                        .find(|h| h.field.equiv(name))
                        .map(|h| h.value.as_str().to_owned())
                };
                let (ctype, size) = (header("Content-Type"), header("X-Frame-Size"));
                let kind = FrameBody::from_headers(ctype.as_deref(), size.as_deref())?;
                self.step(id, kind, &body).map(|s| Reply::json(200, &s))
            }
            (["v1", "episodes", id], Delete) => {
                self.episodes.close(id)?;
                Ok(Reply {
                    status: 204,
                    body: String::new(),
                })
            }
            (
                ["v1", "info"]
                | ["v1", "episodes"]
                | ["v1", "episodes", _, "step"]
                | ["v1", "episodes", _],
                m,
            ) => Err(ApiError::new(405, format!("{m} {url} is not served"))),
            _ => Err(ApiError::new(
                404,
                format!("no such path {url:?} (see GET /v1/info)"),
            )),
        }
    }

    /// The body, refused with 413 above the limit (before reading it when its length is
    /// declared).
    fn read_body(&self, request: &mut tiny_http::Request) -> Result<Vec<u8>, ApiError> {
        let limit = self.opts.max_body_bytes;
        let too_big = |n: String| {
            ApiError::new(
                413,
                format!("the body is {n} bytes; this server takes at most {limit}"),
            )
        };
        if let Some(n) = request.body_length()
            && n > limit
        {
            return Err(too_big(n.to_string()));
        }
        let mut body = Vec::new();
        (request.as_reader().take(limit as u64 + 1))
            .read_to_end(&mut body)
            .map_err(|e| ApiError::bad_request(format!("reading the body: {e}")))?;
        if body.len() > limit {
            return Err(too_big(format!("over {limit}")));
        }
        Ok(body)
    }

    fn info(&self) -> Info {
        let c = self.model.policy.config();
        Info {
            api_version: protocol::API_VERSION,
            policy_version: self.model.version,
            checkpoint: self.model.checkpoint.clone(),
            paradigm: match c.paradigm {
                policy::Paradigm::MultiTurn => "multi_turn",
                policy::Paradigm::SingleTurn => "single_turn",
            }
            .to_owned(),
            image_size: c.image_size,
            depth: c.depth,
            max_chunk: c.max_chunk,
            vocab_size: c.vocab_size,
            actions: protocol::action_table(),
            episodes_open: self.episodes.len(),
            max_episodes: self.opts.max_episodes,
            max_body_bytes: self.opts.max_body_bytes,
            idle_timeout_s: self.opts.idle_timeout.as_secs_f64(),
        }
    }

    fn open(&self, body: &[u8]) -> Result<Opened, ApiError> {
        let req: OpenEpisode = serde_json::from_slice(body)
            .map_err(|e| ApiError::bad_request(format!("the episode request: {e}")))?;
        let tokens = match (&req.instruction, &req.instruction_tokens) {
            (Some(text), None) => self.model.vocab.tokenize(text),
            (None, Some(ids)) => {
                let mut ids = ids.clone();
                while ids.last() == Some(&Vocab::PAD) {
                    ids.pop();
                }
                ids
            }
            _ => {
                return Err(ApiError::bad_request(
                    "give exactly one of \"instruction\" (text) and \"instruction_tokens\" (ids)",
                ));
            }
        };
        let sampling = match req.temperature {
            None => Sampling::Greedy,
            Some(t) if t.is_finite() && t > 0.0 => Sampling::Temperature(t),
            Some(t) => {
                return Err(ApiError::bad_request(format!(
                    "temperature {t}: must be a positive number"
                )));
            }
        };
        // A served agent is evaluated as VLN-CE evaluates: to STOP or the caller's step limit,
        // its context sliding over recent turns rather than filling up.
        let decoder = (self.model.policy)
            .start_evaluation(&tokens)
            .map_err(|e| ApiError::bad_request(format!("the instruction: {e}")))?;
        let max_len = self.model.policy.config().max_instruction_len;
        let truncated = tokens.len() > max_len;
        let mut tokens = tokens;
        tokens.truncate(max_len);
        let unk = self.model.vocab.unk_index();
        let side = self.model.policy.config().image_size;
        let id = (self.episodes).open(Episode::new(decoder, sampling, req.seed.unwrap_or(0)))?;
        Ok(Opened {
            episode: id,
            policy_version: self.model.version,
            unknown_words: tokens.iter().filter(|&&t| t == unk).count(),
            instruction_truncated: truncated,
            instruction_tokens: tokens,
            frame_width: side,
            frame_height: side,
        })
    }

    fn step(&self, id: &str, kind: FrameBody<'_>, body: &[u8]) -> Result<StepReply, ApiError> {
        let c = self.model.policy.config();
        let frame = frames::decode(kind, body, c.image_size, c.depth)?;
        let episode = self.episodes.get(id)?;
        let mut ep = episode.lock().unwrap_or_else(|p| p.into_inner());
        if ep.ended {
            return Err(ApiError::new(409, format!("episode {id} ended with STOP")));
        }
        if !ep.decoder.has_room() {
            return Err(ApiError::new(
                409,
                format!(
                    "episode {id}: the model's context is full after {} turns",
                    ep.turns
                ),
            ));
        }
        let Episode {
            decoder,
            sampling,
            rng,
            ..
        } = &mut *ep;
        let turn = (decoder.act(&frame, *sampling, rng))
            .map_err(|e| ApiError::new(500, format!("decoding: {e}")))?;
        let chunk = policy::actions::tokens_to_turn(&turn.tokens)
            .map_err(|e| ApiError::new(500, format!("decoding: {e}")))?;
        let primitives = turn_to_primitives(&chunk);
        ep.turns += 1;
        ep.ended = turn.is_stop();
        Ok(StepReply {
            turn: ep.turns - 1,
            token_names: (turn.tokens.iter())
                .map(|&t| protocol::token_name(t).to_owned())
                .collect(),
            primitives: primitives.iter().map(|a| a.id()).collect(),
            primitive_names: (primitives.iter())
                .map(|&a| protocol::primitive_name(a).to_owned())
                .collect(),
            stop: ep.ended,
            context_full: !ep.ended && !ep.decoder.has_room(),
            tokens: turn.tokens,
            log_probs: turn.log_probs,
            policy_version: self.model.version,
        })
    }
}

#[cfg(test)]
mod tests;
