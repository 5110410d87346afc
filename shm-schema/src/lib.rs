//! shm-schema: the `#[repr(C)]` message types exchanged between the learner and the actors, their
//! layout version, the handshake that refuses a layout mismatch, and the per-run service names.
//!
//! Every message is `Copy`, pointer-free and [`ZeroCopySend`](iceoryx2::prelude::ZeroCopySend),
//! so iceoryx2 can place it in shared memory as is; its size is pinned by a compile-time
//! assertion. Enumerations travel as raw `u32` fields (an invalid discriminant read from shared
//! memory must not be undefined behaviour) and are decoded with accessor methods.
//!
//! Architecture invariant: this crate depends on no other crate of the workspace.
//!
//! ```
//! use shm_schema::{Hello, Role, ServiceNames, check_hello};
//! let names = ServiceNames::for_run("exp-01")?;
//! assert_eq!(names.turns, "activevln/exp-01/turns");
//! let learner = Hello::new(Role::Learner, 0, 1);
//! let actor = Hello::new(Role::Actor, 3, 2);
//! check_hello(&learner, &actor)?;
//! # Ok::<(), shm_schema::SchemaError>(())
//! ```

mod error;
mod fixed_str;
mod layout;
mod messages;
mod names;

pub use error::SchemaError;
pub use fixed_str::{FixedStr, Reason, SceneId};
pub use layout::{
    HELLO_MAGIC, Hello, LAYOUT_VERSION, MAX_LAYOUT_TYPES, Role, TypeEntry, TypeLayout, check_hello,
    layout_table,
};
pub use messages::{
    Control, ControlCommand, EpisodeEnd, EpisodeMetrics, EpisodeRef, EpisodeStatus, Heartbeat,
    HelloProof, MAX_TURN_TOKENS, PolicyKind, PolicySnapshotHeader, Pose, TaskAssignment,
    TurnRecordHeader, TurnTokens, snapshot_checksum,
};
pub use names::{MAX_RUN_ID_LEN, ServiceNames, validate_run_id};
