//! Layout version, per-type layout hashes and the `Hello` handshake that refuses a mismatch.
//!
//! A type's layout hash is an FNV-1a hash, computed at compile time, of its name, size,
//! alignment and every field's name and offset. Bump [`LAYOUT_VERSION`] with any change to a
//! message type; the hash table catches a forgotten bump.

use std::mem::{align_of, offset_of, size_of};

use iceoryx2::prelude::ZeroCopySend;
use static_assertions::assert_eq_size;

use crate::messages::{
    Control, EpisodeEnd, EpisodeMetrics, EpisodeRef, Heartbeat, HelloProof, PolicySnapshotHeader,
    Pose, TaskAssignment, TurnRecordHeader,
};
use crate::{SceneId, SchemaError};

#[cfg(feature = "serde")]
use serde::{Deserialize, Serialize};

/// Version of the message layouts in this crate. Bump it with every layout change.
pub const LAYOUT_VERSION: u32 = 5;

/// First word of every [`Hello`]: `b"AVLNHELO"` read as a little-endian `u64`.
pub const HELLO_MAGIC: u64 = u64::from_le_bytes(*b"AVLNHELO");

/// Capacity of the type table in a [`Hello`].
pub const MAX_LAYOUT_TYPES: usize = 12;

/// Name, size, alignment and layout hash of one message type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TypeLayout {
    /// Type name.
    pub name: &'static str,
    /// `size_of`.
    pub size: u32,
    /// `align_of`.
    pub align: u32,
    /// FNV-1a of name, size, alignment, field names and offsets.
    pub hash: u64,
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

const fn fnv_bytes(mut h: u64, b: &[u8]) -> u64 {
    let mut i = 0;
    while i < b.len() {
        h ^= b[i] as u64;
        h = h.wrapping_mul(FNV_PRIME);
        i += 1;
    }
    h
}

const fn fnv_u64(h: u64, v: u64) -> u64 {
    fnv_bytes(h, &v.to_le_bytes())
}

macro_rules! layout_of {
    ($t:ty, $name:literal { $($f:ident),* $(,)? }) => {{
        let mut h = fnv_bytes(FNV_OFFSET, $name.as_bytes());
        h = fnv_u64(h, size_of::<$t>() as u64);
        h = fnv_u64(h, align_of::<$t>() as u64);
        $(
            h = fnv_bytes(h, stringify!($f).as_bytes());
            h = fnv_u64(h, offset_of!($t, $f) as u64);
        )*
        TypeLayout { name: $name, size: size_of::<$t>() as u32, align: align_of::<$t>() as u32, hash: h }
    }};
}

const LAYOUTS: [TypeLayout; 11] = [
    layout_of!(TaskAssignment, "TaskAssignment" {
        task_id, episode, group_id, seed, policy_version, rollout_index, step_budget,
        temperature, policy_kind, flags, expert_mix
    }),
    layout_of!(EpisodeRef, "EpisodeRef" { split, reserved, index, episode_id }),
    layout_of!(SceneId, "FixedStr<64>" {}),
    layout_of!(TurnRecordHeader, "TurnRecordHeader" {
        task_id, policy_version, turn_index, actor_id, pose, action_tokens, logprobs,
        n_tokens, frame_width, frame_height, frame_channels, steps_before, flags,
        distance_to_goal, n_label_tokens, label_tokens
    }),
    layout_of!(Pose, "Pose" { x, y, z, yaw }),
    layout_of!(EpisodeEnd, "EpisodeEnd" {
        task_id, policy_version, actor_id, status, error_code, n_turns, collisions,
        early_stopped, metrics, reason
    }),
    layout_of!(EpisodeMetrics, "EpisodeMetrics" {
        distance_to_goal, path_length, spl, ndtw, sdtw, steps, oracle_success, reserved
    }),
    layout_of!(PolicySnapshotHeader, "PolicySnapshotHeader" {
        version, byte_len, checksum, model_shape_hash
    }),
    layout_of!(Heartbeat, "Heartbeat" { actor_id, pid, tasks_done, timestamp_us }),
    layout_of!(Control, "Control" { seq, command, reserved }),
    layout_of!(HelloProof, "HelloProof" { actor_id, pid, mac }),
];

const _: () = assert!(LAYOUTS.len() <= MAX_LAYOUT_TYPES);

/// The layout table of this build, in a fixed order.
pub fn layout_table() -> &'static [TypeLayout] {
    &LAYOUTS
}

/// Which side of the run a process is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Role {
    /// The learner (one per run).
    Learner = 1,
    /// A rollout actor.
    Actor = 2,
}

impl Role {
    /// Decodes the raw field of a [`Hello`].
    pub fn from_u32(v: u32) -> Result<Self, SchemaError> {
        match v {
            1 => Ok(Self::Learner),
            2 => Ok(Self::Actor),
            value => Err(SchemaError::InvalidEnum {
                field: "role",
                value,
            }),
        }
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Learner => "learner",
            Self::Actor => "actor",
        })
    }
}

/// Size and layout hash of one type, as carried in a [`Hello`].
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
#[repr(C)]
pub struct TypeEntry {
    /// [`TypeLayout::hash`].
    pub hash: u64,
    /// [`TypeLayout::size`].
    pub size: u32,
    /// [`TypeLayout::align`].
    pub align: u32,
}
assert_eq_size!(TypeEntry, [u8; 16]);

/// The handshake each process sends when it connects. Its own layout must never change: the
/// version and table are what tell two builds apart.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
#[repr(C)]
pub struct Hello {
    /// [`HELLO_MAGIC`].
    pub magic: u64,
    /// The sender's [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Raw [`Role`].
    pub role: u32,
    /// Actor id (0 for the learner).
    pub actor_id: u32,
    /// Process id.
    pub pid: u32,
    /// Valid entries in `types`.
    pub type_count: u32,
    /// Always zero.
    #[cfg_attr(feature = "serde", serde(skip))]
    pub reserved: u32,
    /// The sender's [`layout_table`], sizes and hashes.
    pub types: [TypeEntry; MAX_LAYOUT_TYPES],
}
assert_eq_size!(Hello, [u8; 224]);

impl Hello {
    /// The hello of this build.
    pub fn new(role: Role, actor_id: u32, pid: u32) -> Self {
        let mut types = [TypeEntry::default(); MAX_LAYOUT_TYPES];
        for (slot, l) in types.iter_mut().zip(LAYOUTS.iter()) {
            *slot = TypeEntry {
                hash: l.hash,
                size: l.size,
                align: l.align,
            };
        }
        Self {
            magic: HELLO_MAGIC,
            layout_version: LAYOUT_VERSION,
            role: role as u32,
            actor_id,
            pid,
            type_count: LAYOUTS.len() as u32,
            reserved: 0,
            types,
        }
    }

    /// The decoded role.
    pub fn role(&self) -> Result<Role, SchemaError> {
        Role::from_u32(self.role)
    }
}

/// Refuses `remote` unless it was built with the same layout as `local`.
///
/// A version difference is reported with both versions, e.g.
/// `schema mismatch: learner has layout v3, actor has layout v4`; equal versions with a
/// different type table name the first differing type.
pub fn check_hello(local: &Hello, remote: &Hello) -> Result<(), SchemaError> {
    if remote.magic != HELLO_MAGIC {
        return Err(SchemaError::BadHello(remote.magic));
    }
    let local_role = local.role()?;
    let remote_role = remote.role()?;
    if local.layout_version != remote.layout_version {
        return Err(SchemaError::VersionMismatch {
            local_role,
            local_version: local.layout_version,
            remote_role,
            remote_version: remote.layout_version,
        });
    }
    let n = (local.type_count.max(remote.type_count) as usize).min(MAX_LAYOUT_TYPES);
    for i in 0..n {
        let (l, r) = (local.types[i], remote.types[i]);
        if l != r {
            return Err(SchemaError::LayoutMismatch {
                version: local.layout_version,
                type_name: LAYOUTS.get(i).map_or("<unknown type>", |t| t.name),
                local_role,
                local_size: l.size,
                local_hash: l.hash,
                remote_role,
                remote_size: r.size,
                remote_hash: r.hash,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_build_accepted() {
        check_hello(
            &Hello::new(Role::Learner, 0, 1),
            &Hello::new(Role::Actor, 2, 3),
        )
        .unwrap();
    }

    #[test]
    fn version_mismatch_names_both_versions() {
        let learner = Hello {
            layout_version: 3,
            ..Hello::new(Role::Learner, 0, 1)
        };
        let actor = Hello {
            layout_version: 4,
            ..Hello::new(Role::Actor, 1, 2)
        };
        let err = check_hello(&learner, &actor).unwrap_err().to_string();
        assert_eq!(
            err,
            "schema mismatch: learner has layout v3, actor has layout v4"
        );
    }

    #[test]
    fn table_mismatch_names_the_type() {
        let learner = Hello::new(Role::Learner, 0, 1);
        let mut actor = Hello::new(Role::Actor, 1, 2);
        actor.types[3].size += 8;
        let err = check_hello(&learner, &actor).unwrap_err().to_string();
        assert!(err.contains("TurnRecordHeader"), "{err}");
    }

    #[test]
    fn bad_magic_refused() {
        let learner = Hello::new(Role::Learner, 0, 1);
        let other = Hello {
            magic: 7,
            ..learner
        };
        assert!(matches!(
            check_hello(&learner, &other),
            Err(SchemaError::BadHello(7))
        ));
    }

    #[test]
    fn hashes_are_distinct() {
        let t = layout_table();
        for (i, a) in t.iter().enumerate() {
            for b in &t[i + 1..] {
                assert_ne!(a.hash, b.hash, "{} vs {}", a.name, b.name);
            }
        }
    }
}
