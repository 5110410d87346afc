//! Task ids: every stage of a run numbers its tasks from a base of its own, so an id names one
//! task across the run's logs (`episodes.jsonl`, `demonstrations.jsonl`, `val_*.jsonl`, ...)
//! and a late episode end of one stage can never be counted by another.

/// The stages that hand tasks to the actors.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TaskRange {
    /// `[collect]`: a fixed policy on a split.
    Collect,
    /// `[il]`: the random baseline, the expert's demonstrations and IL's validations.
    Il,
    /// `[rl]`: GRPO's batches and validations.
    Rl,
    /// `[eval]`: greedy evaluation of the run's (or saved) policies.
    Eval,
    /// `[dagger]`: DAgger's rounds of labelled rollouts and its validations.
    Dagger,
}

impl TaskRange {
    /// The first task id of the range. Each range holds 9 × its base ids before it would reach
    /// the next, far more than any stage submits.
    pub const fn first(self) -> u64 {
        match self {
            TaskRange::Collect => 1,
            TaskRange::Il => 1_000_000,
            TaskRange::Rl => 10_000_000,
            TaskRange::Eval => 100_000_000,
            TaskRange::Dagger => 1_000_000_000,
        }
    }
}

/// How an actor marks the reason of an episode that ran but whose start or goal is off
/// simcore's navmesh, or whose goal is unreachable; the learner names and counts such episodes.
pub const NAVMESH_REASON_PREFIX: &str = "navmesh: ";

/// The reason of an episode that ended because the policy's context was full (a training
/// rollout's; evaluations slide their context): its status is early-stopped.
pub const CONTEXT_FULL_REASON: &str = "context full";

/// How the reason of an evaluated episode whose context slid begins ("… at step N (turn T; S
/// slides)"): step N is where a context that cannot slide would have ended the episode.
pub const CONTEXT_SLID_REASON: &str = "context slid";
