//! Service names per run, so two runs on one machine never meet.

use crate::SchemaError;

/// Longest accepted run id, in bytes.
pub const MAX_RUN_ID_LEN: usize = 64;

/// Checks a run id: 1 to [`MAX_RUN_ID_LEN`] bytes of `[A-Za-z0-9_-]`, starting with a letter or
/// digit.
pub fn validate_run_id(run_id: &str) -> Result<(), SchemaError> {
    let bad = |why| {
        Err(SchemaError::InvalidRunId {
            run_id: run_id.to_owned(),
            why,
        })
    };
    if run_id.is_empty() {
        return bad("it is empty");
    }
    if run_id.len() > MAX_RUN_ID_LEN {
        return bad("it is longer than 64 bytes");
    }
    if !run_id
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        return bad("only ASCII letters, digits, '_' and '-' are allowed");
    }
    if !run_id.as_bytes()[0].is_ascii_alphanumeric() {
        return bad("it must start with a letter or digit");
    }
    Ok(())
}

/// The names of every service of one run, `activevln/<run_id>/<service>`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// The validated run id.
    pub run_id: String,
    /// Prefix of the per-actor task services; see [`ServiceNames::tasks_for`].
    pub tasks: String,
    /// Turn records, actors → learner.
    pub turns: String,
    /// Episode ends, actors → learner.
    pub episode_ends: String,
    /// Policy snapshots, learner → actors.
    pub policy: String,
    /// Heartbeats, actors → learner.
    pub heartbeat: String,
    /// Control commands, learner → actors.
    pub control: String,
    /// Actor hellos, actors → learner.
    pub hello: String,
    /// The learner's hello, learner → actors (kept for late joiners).
    pub learner_hello: String,
    /// Actors' [`crate::HelloProof`]s, actors → learner (shared-memory plane).
    pub hello_proof: String,
}

impl ServiceNames {
    /// The names for `run_id`, or [`SchemaError::InvalidRunId`].
    pub fn for_run(run_id: &str) -> Result<Self, SchemaError> {
        validate_run_id(run_id)?;
        let n = |s: &str| format!("activevln/{run_id}/{s}");
        Ok(Self {
            run_id: run_id.to_owned(),
            tasks: n("tasks"),
            turns: n("turns"),
            episode_ends: n("episode-ends"),
            policy: n("policy"),
            heartbeat: n("heartbeat"),
            control: n("control"),
            hello: n("hello"),
            learner_hello: n("hello/learner"),
            hello_proof: n("hello/proof"),
        })
    }

    /// The task service of one actor, `activevln/<run_id>/tasks/<actor_id>`.
    pub fn tasks_for(&self, actor_id: u32) -> String {
        format!("{}/{actor_id}", self.tasks)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_per_run() {
        let a = ServiceNames::for_run("run-a").unwrap();
        let b = ServiceNames::for_run("run_b").unwrap();
        assert_eq!(a.policy, "activevln/run-a/policy");
        assert_eq!(a.tasks_for(3), "activevln/run-a/tasks/3");
        assert_ne!(a.turns, b.turns);
    }

    #[test]
    fn bad_run_ids_refused() {
        for bad in ["", "-x", "a/b", "a b", &"x".repeat(65), "é"] {
            let err = ServiceNames::for_run(bad).unwrap_err();
            assert!(err.to_string().starts_with("invalid run id"), "{err}");
        }
    }
}
