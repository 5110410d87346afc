//! actor: the rollout worker (scene cache, multi-turn rollouts, transport clients).
//!
//! Not built yet: the rollout-plane issue fills this crate. Nothing may depend on it.
