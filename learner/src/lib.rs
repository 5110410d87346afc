//! learner: action vocabulary, policy, imitation learning, GRPO, checkpoints and evaluation.
//!
//! Not built yet: the policy/IL and GRPO issues fill this crate.
