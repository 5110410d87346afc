//! One learner endpoint over two planes: local actors on iceoryx2 (or HTTP) and actors on
//! other machines over Zenoh. Actor ids below [`TransportConfig::zenoh_first_actor`] are local,
//! the rest remote; snapshots and control go to both planes, events come from both.

use std::time::{Duration, Instant};

use shm_schema::{Control, ControlCommand, PolicySnapshotHeader, TaskAssignment};

use crate::{LearnerEndpoint, LearnerEvent, TransportConfig, TransportError, TransportKind};

/// How long one wait on the local plane lasts before the remote queue is looked at again.
const WAIT_SLICE: Duration = Duration::from_millis(2);

/// A learner endpoint serving a local plane and a Zenoh plane at once.
pub struct MixedLearner {
    local: Box<dyn LearnerEndpoint>,
    remote: Box<dyn LearnerEndpoint>,
    first_remote: u32,
}

impl MixedLearner {
    /// Opens the local plane of `cfg.kind` and the Zenoh plane listening on
    /// `cfg.zenoh_listen`; remote actors get ids from `cfg.zenoh_first_actor` up.
    pub fn new(cfg: &TransportConfig) -> Result<Self, TransportError> {
        if cfg.kind == TransportKind::Zenoh {
            return Err(TransportError::Config(
                "a mixed learner's local plane must be iceoryx2 or http, not zenoh".into(),
            ));
        }
        let local = crate::connect_learner(cfg)?;
        let mut zcfg = cfg.clone();
        zcfg.kind = TransportKind::Zenoh;
        let remote = crate::connect_learner(&zcfg)?;
        Ok(Self {
            local,
            remote,
            first_remote: cfg.zenoh_first_actor,
        })
    }

    fn plane(&mut self, actor_id: u32) -> &mut dyn LearnerEndpoint {
        if actor_id < self.first_remote {
            self.local.as_mut()
        } else {
            self.remote.as_mut()
        }
    }
}

impl LearnerEndpoint for MixedLearner {
    fn kind(&self) -> TransportKind {
        self.local.kind()
    }

    /// The local plane's config, with the Zenoh endpoint remote actors connect to.
    fn actor_config(&self) -> TransportConfig {
        let mut c = self.local.actor_config();
        let r = self.remote.actor_config();
        c.zenoh_listen = r.zenoh_listen;
        c.zenoh_connect = r.zenoh_connect;
        c
    }

    fn send_task(&mut self, actor_id: u32, task: &TaskAssignment) -> Result<(), TransportError> {
        self.plane(actor_id).send_task(actor_id, task)
    }

    fn actor_host(&self, actor_id: u32) -> Option<String> {
        if actor_id < self.first_remote {
            self.local.actor_host(actor_id)
        } else {
            self.remote.actor_host(actor_id)
        }
    }

    fn publish_policy_raw(
        &mut self,
        header: &PolicySnapshotHeader,
        bytes: &[u8],
    ) -> Result<(), TransportError> {
        self.local.publish_policy_raw(header, bytes)?;
        self.remote.publish_policy_raw(header, bytes)
    }

    fn publish_control(&mut self, command: ControlCommand) -> Result<Control, TransportError> {
        let c = self.local.publish_control(command)?;
        self.remote.publish_control(command)?;
        Ok(c)
    }

    fn poll(
        &mut self,
        on_event: &mut dyn FnMut(LearnerEvent<'_>),
    ) -> Result<usize, TransportError> {
        Ok(self.local.poll(on_event)? + self.remote.poll(on_event)?)
    }

    fn wait(&mut self, timeout: Duration) -> Result<bool, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            if self.remote.wait(Duration::ZERO)? {
                return Ok(true);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(false);
            }
            if self.local.wait(left.min(WAIT_SLICE))? {
                return Ok(true);
            }
        }
    }
}
