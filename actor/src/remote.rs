//! A turn policy answered by a policy server over HTTP (`learner serve`): the robot's side of
//! the serving protocol. Each episode opens a server episode with the dataset's instruction
//! tokens, sends every frame as raw RGB and executes the chunk it gets back; the episode runs
//! by the same rules as an actor's ([`crate::runner::run_episode`]), so a greedy server
//! reproduces the in-process evaluation.

use serde::Deserialize;
use simcore::Pose;

use crate::drivers::{TurnDecision, TurnPolicy};

/// The fields of the server's answer to a frame that the episode needs.
#[derive(Deserialize)]
struct StepReply {
    tokens: Vec<u32>,
    log_probs: Vec<f32>,
    context_full: bool,
}

#[derive(Deserialize)]
struct Opened {
    episode: String,
}

/// One server episode.
pub struct RemoteDriver {
    agent: ureq::Agent,
    base: String,
    episode: String,
    context_full: bool,
    /// Seconds each frame's request took, send to answer.
    pub latencies: Vec<f64>,
}

/// The message of a failed request: the server's `{"error": ...}` when it sent one.
fn failure(what: &str, e: ureq::Error) -> String {
    match e {
        ureq::Error::Status(code, r) => {
            let body = r.into_string().unwrap_or_default();
            let msg = serde_json::from_str::<serde_json::Value>(&body)
                .ok()
                .and_then(|v| v["error"].as_str().map(str::to_owned))
                .unwrap_or(body);
            format!("{what}: HTTP {code}: {msg}")
        }
        e => format!("{what}: {e}"),
    }
}

impl RemoteDriver {
    /// Opens an episode on the server at `base` (`http://host:port`) with `instruction`'s
    /// token ids, decoded greedily.
    pub fn open(agent: &ureq::Agent, base: &str, instruction: &[u32]) -> Result<Self, String> {
        let body = serde_json::json!({ "instruction_tokens": instruction });
        let opened: Opened = (agent.post(&format!("{base}/v1/episodes")))
            .send_json(body)
            .map_err(|e| failure("opening an episode", e))?
            .into_json()
            .map_err(|e| format!("opening an episode: the answer: {e}"))?;
        Ok(Self {
            agent: agent.clone(),
            base: base.to_owned(),
            episode: opened.episode,
            context_full: false,
            latencies: Vec::new(),
        })
    }

    /// Closes the server's episode (errors ignored: it expires anyway).
    pub fn close(self) {
        let _ = (self.agent)
            .delete(&format!("{}/v1/episodes/{}", self.base, self.episode))
            .call();
    }
}

impl TurnPolicy for RemoteDriver {
    fn exhausted(&self) -> bool {
        self.context_full
    }

    fn next_turn(&mut self, frame: &[u8], _pose: &Pose) -> Result<TurnDecision, String> {
        let url = format!("{}/v1/episodes/{}/step", self.base, self.episode);
        let t0 = std::time::Instant::now();
        let reply: StepReply = (self.agent.post(&url))
            .set("Content-Type", "application/octet-stream")
            .send_bytes(frame)
            .map_err(|e| failure("sending a frame", e))?
            .into_json()
            .map_err(|e| format!("the answer to a frame: {e}"))?;
        self.latencies.push(t0.elapsed().as_secs_f64());
        self.context_full = reply.context_full;
        TurnDecision::from_tokens(reply.tokens, reply.log_probs)
    }
}
