//! shm-schema: the `#[repr(C)]` message types exchanged over iceoryx2 between the learner and
//! the actors, and their layout version.
//!
//! Not built yet: the rollout-plane issue fills this crate. It must depend on no other crate of
//! ours.
