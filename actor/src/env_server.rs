//! The simulator served to an outside client over HTTP (`drive --env-server`): the client (a
//! robot stack, or `examples/policy_client.py --env` relaying to `learner serve`) opens the
//! split's episodes one after another, gets each frame and answers with the policy's action
//! tokens. Each episode still runs in [`crate::runner::run_episode`] (on a thread whose turn
//! policy waits for the client), so the step budget, STOP, an exhausted context and the metrics
//! are exactly the actors' and `drive`'s.
//!
//! ```text
//! GET  /v1/env           {"split", "episodes", "next", "width", "height"}
//! POST /v1/env/episodes  the next episode: {"index", "episode_id", "instruction",
//!                        "instruction_tokens", "frame"} (frame: base64 of raw RGB, row-major;
//!                        RGB-D, depth the fourth byte, when the run's policy sees depth)
//! POST /v1/env/turn      {"tokens": [...], "context_full": bool} (the policy server's answer)
//!                        → {"frame", "done": false} or {"done": true, "end", "metrics"}
//! ```
//!
//! Requests out of turn get a 409 with what is expected, malformed ones a 400; neither ends
//! the episode. A client silent for [`IDLE`] fails the run with a message.

use std::io::Read;
use std::sync::mpsc;
use std::time::Duration;

use base64::Engine;
use serde::Deserialize;
use serde_json::{Value, json};
use simcore::Pose;
use simcore::dataset::{Episode, GtEpisode};
use simcore::world::World;

use crate::drivers::{TurnDecision, TurnPolicy};
use crate::runner::{EndReason, EpisodeRules, EpisodeRun, run_episode};

/// How long the server waits for the client's next request before giving up on the run.
pub const IDLE: Duration = Duration::from_secs(300);

/// Largest request body read (a turn's tokens are a few hundred bytes).
const MAX_BODY: u64 = 64 * 1024;

/// The served split, for `GET /v1/env` and the episodes' announcements.
pub struct EnvInfo {
    /// Split name.
    pub split: String,
    /// Episodes that will be served.
    pub episodes: usize,
    /// Frame size.
    pub width: u32,
    /// Frame size.
    pub height: u32,
}

/// One episode to serve, with what it runs under.
pub struct Served<'a> {
    /// Its position in the served order.
    pub index: usize,
    /// The episode.
    pub episode: &'a Episode,
    /// Its ground truth (reference path for the metrics).
    pub gt: &'a GtEpisode,
    /// Its scene.
    pub world: &'a World,
    /// Step budget, camera, motion and metrics.
    pub rules: EpisodeRules<'a>,
}

/// From the episode's thread to the HTTP side.
enum Event {
    Frame(Vec<u8>),
    Done(Result<EpisodeRun, String>),
}

/// The client's answer to a frame, as it sends it.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TurnRequest {
    tokens: Vec<u32>,
    #[serde(default)]
    context_full: bool,
}

/// A checked answer: the turn and whether the client's policy has room for another.
struct Turn {
    decision: TurnDecision,
    context_full: bool,
}

/// The turn policy of the episode's thread: hands each frame to the HTTP side and waits for
/// the client's turn.
struct ClientTurns {
    events: mpsc::Sender<Event>,
    turns: mpsc::Receiver<Turn>,
    context_full: bool,
}

impl TurnPolicy for ClientTurns {
    fn exhausted(&self) -> bool {
        self.context_full
    }

    fn next_turn(&mut self, frame: &[u8], _pose: &Pose) -> Result<TurnDecision, String> {
        let gone = || "the client stopped answering".to_string();
        self.events
            .send(Event::Frame(frame.to_vec()))
            .map_err(|_| gone())?;
        let turn = self.turns.recv().map_err(|_| gone())?;
        self.context_full = turn.context_full;
        Ok(turn.decision)
    }
}

/// The HTTP side of a served split.
pub struct EnvServer {
    http: tiny_http::Server,
    info: EnvInfo,
    next: usize,
}

impl EnvServer {
    /// Binds `addr` (port 0: any free port).
    pub fn bind(addr: &str, info: EnvInfo) -> Result<Self, String> {
        let http = tiny_http::Server::http(addr).map_err(|e| format!("binding {addr}: {e}"))?;
        Ok(Self {
            http,
            info,
            next: 0,
        })
    }

    /// The bound address (`host:port`).
    pub fn addr(&self) -> String {
        self.http
            .server_addr()
            .to_ip()
            .map_or_else(|| "?".into(), |a| a.to_string())
    }

    /// Serves one episode: waits for the client to open it, then relays frames and turns
    /// until it ends. Fails when the episode fails or the client goes silent.
    pub fn serve(&mut self, ep: Served<'_>) -> Result<EpisodeRun, String> {
        let opening = self.wait_for("POST", "/v1/env/episodes", "to open the next episode")?;
        self.next = ep.index + 1;
        let (events_tx, events) = mpsc::channel();
        let (turns_tx, turns) = mpsc::channel();
        std::thread::scope(|s| {
            // Owned here, so that leaving early (a silent client) ends the episode's thread.
            let turns_tx = turns_tx;
            let done = events_tx.clone();
            let (world, episode, gt, rules) = (ep.world, ep.episode, ep.gt, ep.rules);
            s.spawn(move || {
                let mut policy = ClientTurns {
                    events: events_tx,
                    turns,
                    context_full: false,
                };
                let run = run_episode(world, episode, gt, &mut policy, &rules, |_| {});
                let _ = done.send(Event::Done(run));
            });
            let mut pending = opening;
            let mut first = true;
            loop {
                let event = events
                    .recv()
                    .map_err(|_| "the episode's thread died".to_string())?;
                match event {
                    Event::Frame(rgb) => {
                        let frame = base64::engine::general_purpose::STANDARD.encode(&rgb);
                        let mut body = json!({ "frame": frame, "done": false });
                        if first {
                            body["index"] = json!(ep.index);
                            body["episode_id"] = json!(ep.episode.episode_id);
                            body["instruction"] = json!(ep.episode.instruction.instruction_text);
                            body["instruction_tokens"] =
                                json!(ep.episode.instruction.unpadded_tokens());
                        }
                        first = false;
                        respond(pending, 200, &body);
                        let (request, turn) = self.next_turn()?;
                        pending = request;
                        // The thread waits for this; it only ends by sending Done.
                        let _ = turns_tx.send(turn);
                    }
                    Event::Done(run) => {
                        let body = match &run {
                            Ok(r) => json!({
                                "done": true,
                                "episode_id": ep.episode.episode_id,
                                "end": match r.end {
                                    EndReason::Stopped => "stopped",
                                    EndReason::EarlyStopped => "early_stopped",
                                    EndReason::ContextFull => "context_full",
                                },
                                "metrics": r.metrics,
                            }),
                            Err(e) => json!({ "done": true, "error": e }),
                        };
                        respond(pending, if run.is_ok() { 200 } else { 500 }, &body);
                        return run;
                    }
                }
            }
        })
    }

    /// Answers requests until one is `method path`; returns it.
    fn wait_for(
        &self,
        method: &str,
        path: &str,
        expected: &str,
    ) -> Result<tiny_http::Request, String> {
        loop {
            let request = self.recv()?;
            if request.method().as_str() == method && request.url() == path {
                return Ok(request);
            }
            self.answer_other(request, expected);
        }
    }

    /// The client's next turn: the request (still to be answered) and its tokens. Malformed
    /// turns are answered with a 400 and waited for again.
    fn next_turn(&self) -> Result<(tiny_http::Request, Turn), String> {
        loop {
            let mut request = self.wait_for("POST", "/v1/env/turn", "the turn for this frame")?;
            let mut body = String::new();
            let read = request
                .as_reader()
                .take(MAX_BODY + 1)
                .read_to_string(&mut body);
            if read.is_err() || body.len() as u64 > MAX_BODY {
                respond(
                    request,
                    413,
                    &json!({ "error": "a turn is at most 64 KiB of JSON" }),
                );
                continue;
            }
            let turn = serde_json::from_str::<TurnRequest>(&body)
                .map_err(|e| format!("a turn: {e}"))
                .and_then(|t| {
                    let zeros = vec![0.0; t.tokens.len()];
                    let decision = TurnDecision::from_tokens(t.tokens, zeros)
                        .map_err(|e| format!("tokens: {e}"))?;
                    Ok(Turn {
                        decision,
                        context_full: t.context_full,
                    })
                });
            match turn {
                Ok(turn) => return Ok((request, turn)),
                Err(error) => respond(request, 400, &json!({ "error": error })),
            }
        }
    }

    /// `GET /v1/env`, or a 404/409 for anything else (what is expected now named).
    fn answer_other(&self, request: tiny_http::Request, expected: &str) {
        let (method, url) = (
            request.method().as_str().to_owned(),
            request.url().to_owned(),
        );
        if method == "GET" && url == "/v1/env" {
            let i = &self.info;
            let next = (self.next < i.episodes).then_some(self.next);
            let body = json!({
                "split": i.split, "episodes": i.episodes, "next": next,
                "width": i.width, "height": i.height,
            });
            return respond(request, 200, &body);
        }
        let known = ["/v1/env", "/v1/env/episodes", "/v1/env/turn"].contains(&url.as_str());
        let (status, error) = if known {
            (
                409,
                format!("{method} {url} out of turn: expected {expected}"),
            )
        } else {
            (404, format!("no {method} {url}"))
        };
        respond(request, status, &json!({ "error": error }));
    }

    fn recv(&self) -> Result<tiny_http::Request, String> {
        match self.http.recv_timeout(IDLE) {
            Ok(Some(r)) => Ok(r),
            Ok(None) => Err(format!(
                "no request from the client for {} s",
                IDLE.as_secs()
            )),
            Err(e) => Err(format!("receiving a request: {e}")),
        }
    }
}

fn respond(request: tiny_http::Request, status: u16, body: &Value) {
    let header = tiny_http::Header::from_bytes(&b"Content-Type"[..], &b"application/json"[..])
        .expect("a valid header");
    let response = tiny_http::Response::from_string(body.to_string())
        .with_status_code(status)
        .with_header(header);
    // A client that hung up is its own problem; the episode goes on.
    let _ = request.respond(response);
}

#[cfg(test)]
mod tests {
    use super::*;
    use policy::actions::{END_OF_TURN, FORWARD_50, STOP};
    use simcore::datagen::{DatasetConfig, generate, split_files};
    use simcore::dataset::EpisodeDataset;
    use simcore::metrics::MetricsConfig;
    use simcore::render::CameraConfig;
    use simcore::source::SceneSource;

    /// A client that answers out of turn, sends malformed turns and then walks and stops: each
    /// bad request gets its 4xx and the episode goes on to the end the turns make.
    #[test]
    fn bad_requests_are_answered_and_the_episode_goes_on() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = DatasetConfig::one_split(tmp.path(), "val_unseen", 1, 1);
        generate(&cfg, true, &|_, _| {}).unwrap();
        let (ep, gtp) = split_files(tmp.path(), "val_unseen");
        let ds = EpisodeDataset::read(&ep).unwrap();
        let gt = simcore::dataset::read_gt(&gtp).unwrap();
        let worlds =
            simcore::evaluate::load_worlds(&ds.episodes, &SceneSource::default(), &cfg.navmesh)
                .unwrap();
        let episode = &ds.episodes[0];
        let camera = CameraConfig::default();
        let info = EnvInfo {
            split: "val_unseen".into(),
            episodes: 1,
            width: camera.width,
            height: camera.height,
        };
        let mut server = EnvServer::bind("127.0.0.1:0", info).unwrap();
        let base = format!("http://{}", server.addr());
        let client = std::thread::spawn(move || {
            let post = |path: &str, body: &str| match ureq::post(&format!("{base}{path}"))
                .set("Content-Type", "application/json")
                .send_string(body)
            {
                Ok(r) => (r.status(), r.into_json::<Value>().unwrap()),
                Err(ureq::Error::Status(code, r)) => (code, r.into_json::<Value>().unwrap()),
                Err(e) => panic!("{e}"),
            };
            let (status, body) = post("/v1/env/turn", r#"{"tokens": [9]}"#);
            assert_eq!(status, 409, "{body}");
            let (status, first) = post("/v1/env/episodes", "{}");
            assert_eq!(status, 200, "{first}");
            let frame = base64::engine::general_purpose::STANDARD
                .decode(first["frame"].as_str().unwrap())
                .unwrap();
            assert_eq!(frame.len(), 64 * 64 * 3);
            assert!(first["instruction"].as_str().is_some_and(|t| !t.is_empty()));
            for (bad, want) in [
                ("{not json", 400),
                (r#"{"tokens": [1], "extra": 1}"#, 400),
                (r#"{"tokens": [999]}"#, 400),
            ] {
                let (status, body) = post("/v1/env/turn", bad);
                assert_eq!(status, want, "{bad}: {body}");
            }
            let (status, body) = post("/v1/env/episodes", "{}");
            assert_eq!(status, 409, "{body}");
            let walk = format!(r#"{{"tokens": [{FORWARD_50}, {END_OF_TURN}]}}"#);
            let (status, next) = post("/v1/env/turn", &walk);
            assert_eq!(
                (status, next["done"].as_bool()),
                (200, Some(false)),
                "{next}"
            );
            let (status, last) = post("/v1/env/turn", &format!(r#"{{"tokens": [{STOP}]}}"#));
            assert_eq!(status, 200, "{last}");
            last
        });
        let run = server
            .serve(Served {
                index: 0,
                episode,
                gt: &gt[&episode.episode_id],
                world: &worlds[&episode.scene_id],
                rules: EpisodeRules {
                    budget: 100,
                    camera: &camera,
                    motion: &cfg.motion,
                    metrics: MetricsConfig::default(),
                },
            })
            .unwrap();
        let last = client.join().unwrap();
        assert_eq!(run.end, EndReason::Stopped);
        assert_eq!((run.turns, last["end"].as_str()), (2, Some("stopped")));
        // One merged 0.5 m forward (two primitives) and the STOP after the start.
        assert_eq!(run.steps.len(), 4, "{:?}", run.steps);
        assert_eq!(
            last["metrics"]["success"].as_f64(),
            Some(run.metrics.success)
        );
    }
}
