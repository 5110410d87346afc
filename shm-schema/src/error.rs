//! The one error type of the crate.

use crate::layout::Role;

/// Everything that can go wrong when building, decoding or checking a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SchemaError {
    /// The two sides were built with different layout versions.
    #[error(
        "schema mismatch: {local_role} has layout v{local_version}, {remote_role} has layout v{remote_version}"
    )]
    VersionMismatch {
        /// Role of the checking process.
        local_role: Role,
        /// Its layout version.
        local_version: u32,
        /// Role of the peer.
        remote_role: Role,
        /// The peer's layout version.
        remote_version: u32,
    },
    /// Same version number, but a type's size or layout hash differs.
    #[error(
        "schema mismatch: both sides claim layout v{version} but {type_name} differs ({local_role}: {local_size} bytes, hash {local_hash:#018x}; {remote_role}: {remote_size} bytes, hash {remote_hash:#018x})"
    )]
    LayoutMismatch {
        /// The shared version number.
        version: u32,
        /// The type that differs.
        type_name: &'static str,
        /// Role of the checking process.
        local_role: Role,
        /// Local size in bytes.
        local_size: u32,
        /// Local layout hash.
        local_hash: u64,
        /// Role of the peer.
        remote_role: Role,
        /// Peer size in bytes.
        remote_size: u32,
        /// Peer layout hash.
        remote_hash: u64,
    },
    /// The handshake did not start with [`crate::HELLO_MAGIC`].
    #[error("not a hello message: magic {0:#018x}")]
    BadHello(u64),
    /// A string does not fit a fixed-size field.
    #[error("string of {len} bytes does not fit a {capacity}-byte field")]
    StringTooLong {
        /// Length of the offered string.
        len: usize,
        /// Capacity of the field.
        capacity: usize,
    },
    /// A fixed-size string field holds bytes that are not UTF-8 or a length past its capacity.
    #[error("fixed-size string field is corrupt")]
    CorruptString,
    /// An enumeration field holds a value with no meaning.
    #[error("invalid {field} value {value}")]
    InvalidEnum {
        /// Which field.
        field: &'static str,
        /// The raw value.
        value: u32,
    },
    /// A hello on the shared-memory plane without a valid [`crate::HelloProof`] of the run
    /// secret.
    #[error("actor {actor_id} (pid {pid}) did not prove this run's secret: {why}")]
    Unauthenticated {
        /// The hello's actor id.
        actor_id: u32,
        /// The hello's process id.
        pid: u32,
        /// No proof arrived with the hello, or its digest is wrong.
        why: &'static str,
    },
    /// A run id is empty, too long or uses characters outside `[A-Za-z0-9_-]`.
    #[error("invalid run id {run_id:?}: {why}")]
    InvalidRunId {
        /// The offered id.
        run_id: String,
        /// What is wrong with it.
        why: &'static str,
    },
    /// A policy snapshot's bytes do not match its header.
    #[error(
        "policy snapshot v{version} is corrupt: header says {expected_len} bytes with checksum {expected:#018x}, got {actual_len} bytes with checksum {actual:#018x}"
    )]
    ChecksumMismatch {
        /// Snapshot version.
        version: u64,
        /// Length in the header.
        expected_len: u64,
        /// Length received.
        actual_len: u64,
        /// Checksum in the header.
        expected: u64,
        /// Checksum of the received bytes.
        actual: u64,
    },
    /// A turn record's frame does not match its width × height × channels.
    #[error("frame of {actual} bytes does not match {width}x{height}x{channels}")]
    FrameSize {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// Channels per pixel.
        channels: u32,
        /// Bytes received.
        actual: usize,
    },
}
