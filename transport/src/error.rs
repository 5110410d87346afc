//! The one error type of the crate.

use shm_schema::SchemaError;

/// Everything a transport operation can fail with.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A schema check failed: hello mismatch, corrupt snapshot, bad frame size, bad string.
    #[error(transparent)]
    Schema(#[from] SchemaError),
    /// The learner refused a hello: another live process holds this actor id's session.
    #[error("the actor id is in use: {0}")]
    IdInUse(String),
    /// The configuration is unusable.
    #[error("invalid transport config: {0}")]
    Config(String),
    /// An iceoryx2 call failed.
    #[error("iceoryx2 {op} failed: {detail}")]
    Iceoryx {
        /// The operation.
        op: &'static str,
        /// iceoryx2's error, as debug text.
        detail: String,
    },
    /// An HTTP request failed or got an unexpected answer.
    #[error("http {op} failed: {detail}")]
    Http {
        /// The operation.
        op: &'static str,
        /// What went wrong.
        detail: String,
    },
    /// A Zenoh call failed.
    #[error("zenoh: {op} failed: {detail}")]
    Zenoh {
        /// The operation.
        op: &'static str,
        /// What went wrong.
        detail: String,
    },
    /// The learner's session ended: the run is over, the learner was killed, or the link was
    /// cut past Zenoh's lease. An actor may join again.
    #[error("lost the learner: {0}")]
    Disconnected(String),
    /// The learner refused this actor's join (wrong secret, other run config, id in use).
    #[error("the learner refused this actor: {0}")]
    Refused(String),
    /// A task reached no actor: that actor is not connected or its queue is full.
    #[error("task for actor {actor_id} was not delivered (actor not connected or queue full)")]
    NotDelivered {
        /// The addressed actor.
        actor_id: u32,
    },
    /// A send gave up because the receiver did not drain its queue in time.
    #[error("{service}: receiver queue stayed full past the send timeout")]
    Backpressure {
        /// Which stream.
        service: &'static str,
    },
    /// A payload is larger than the configured maximum.
    #[error("{what} of {len} bytes exceeds the configured maximum of {max}")]
    TooLarge {
        /// Frame or snapshot.
        what: &'static str,
        /// Its size.
        len: usize,
        /// The maximum.
        max: usize,
    },
    /// The peer sent something that does not decode.
    #[error("protocol error: {0}")]
    Protocol(String),
}

impl TransportError {
    /// [`TransportError::TooLarge`] when `len` exceeds `max`.
    pub(crate) fn check_size(what: &'static str, len: usize, max: usize) -> Result<(), Self> {
        if len > max {
            return Err(Self::TooLarge { what, len, max });
        }
        Ok(())
    }
}

/// Maps an iceoryx2 error (which are `Debug` enums) into [`TransportError::Iceoryx`].
pub(crate) fn iox_err<E: std::fmt::Debug>(op: &'static str) -> impl FnOnce(E) -> TransportError {
    move |e| TransportError::Iceoryx {
        op,
        detail: format!("{e:?}"),
    }
}
