//! Episode rewards for RL: the paper's three reward designs, computed from a small
//! [`EpisodeOutcome`].
//!
//! Every reward is paid once per episode (on the last action token, as the released
//! ActiveVLN code does), so a trajectory's score is simply [`Reward::total`].
//!
//! # Soft success, as coded
//!
//! The paper prints `R = 15 · 1[success] · d/3`, which would pay *more* the farther from the
//! goal the agent stops. That is a typo: the released code
//! (`vlnce_server/env.py::set_ending_signals`, `REWARD_WEIGHTED_SUCCESS`) computes
//! `15 · 1[success] · (1 − min(d/3, 1))`, and so do we.
//!
//! # Success
//!
//! `success = STOP called ∧ d < success_distance` (habitat's `Success` measure and the paper's
//! "within 3 m"). The released code tests `d ≤ 3.0`; the two differ only for the hard reward at
//! exactly `d = 3.0` (the soft ramp is 0 there either way).
//!
//! # Failures
//!
//! An early-stopped rollout (the step budget `α_roll · |τ*|` ran out) is a failure and gets 0,
//! whatever its distance or nDTW; so does an episode without STOP. Infinite (or NaN) distances
//! count as "not within the radius" and never produce NaN.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The reward scale the paper uses for every design (15).
pub const REWARD_SCALE: f64 = 15.0;

/// The default success radius in metres (3).
pub const SUCCESS_DISTANCE: f64 = 3.0;

/// Which reward the RL stage optimises (config key `reward`).
///
/// Serialised with a `kind` tag, e.g. `{ kind = "soft_success" }` or
/// `{ kind = "path_alignment", w_succ = 10.0, w_ndtw = 5.0 }`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RewardKind {
    /// `15 · 1[success] · (1 − d/r)`, `r` the success radius (the paper's main reward).
    #[default]
    SoftSuccess,
    /// `15 · 1[success]`.
    HardSuccess,
    /// `w_succ · 1[success] · (1 − d/r) + w_ndtw · nDTW`, with `w_succ + w_ndtw = 15`; the nDTW
    /// term is paid only when the episode ends by STOP (as the released code does).
    PathAlignment {
        /// Weight of the soft-success term.
        w_succ: f64,
        /// Weight of the nDTW term.
        w_ndtw: f64,
    },
}

/// What the environment reports when an episode ends.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeOutcome {
    /// The agent issued STOP.
    pub stop_called: bool,
    /// Geodesic distance to the goal in metres at the end; may be `f64::INFINITY`.
    pub distance_to_goal: f64,
    /// nDTW of the rollout against the reference path, in `[0, 1]`.
    pub ndtw: f64,
    /// The rollout was cut off by the step budget (dynamic early stopping).
    pub early_stopped: bool,
    /// Success radius in metres ([`SUCCESS_DISTANCE`] in the benchmarks).
    pub success_distance: f64,
}

impl EpisodeOutcome {
    /// Whether the episode succeeded: STOP within the radius and not early-stopped.
    pub fn success(&self) -> bool {
        !self.early_stopped
            && self.stop_called
            // NaN and +inf compare false here, so they fail.
            && self.distance_to_goal < self.success_distance
    }

    /// `1[success] · (1 − d/r)`, in `[0, 1]` (the unscaled soft-success term).
    pub fn soft_success(&self) -> f64 {
        if !self.success() {
            return 0.0;
        }
        let d = self.distance_to_goal.max(0.0);
        (1.0 - (d / self.success_distance).min(1.0)).clamp(0.0, 1.0)
    }
}

/// Whether any member of a group succeeded: the test the learner's group sampler
/// wants (ActiveVLN re-rolls on `task_success`, not on a positive reward).
pub fn any_success(group: &[EpisodeOutcome]) -> bool {
    group.iter().any(EpisodeOutcome::success)
}

/// A reward and its parts; `total = success_term + ndtw_term`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reward {
    /// The trajectory's score.
    pub total: f64,
    /// The success part (soft or hard, already weighted).
    pub success_term: f64,
    /// The nDTW part (already weighted; 0 except for [`RewardKind::PathAlignment`]).
    pub ndtw_term: f64,
    /// Whether the episode counted as a success.
    pub success: bool,
}

impl RewardKind {
    /// Checks the weights: finite, non-negative, and for path alignment summing to 15.
    pub fn validate(&self) -> Result<()> {
        let problems = self.problems();
        if problems.is_empty() {
            Ok(())
        } else {
            Err(Error::InvalidConfig(problems.join("; ")))
        }
    }

    /// Every problem with the weights (empty when valid).
    pub fn problems(&self) -> Vec<String> {
        let mut problems = Vec::new();
        if let Self::PathAlignment { w_succ, w_ndtw } = *self {
            for (name, w) in [("w_succ", w_succ), ("w_ndtw", w_ndtw)] {
                if !w.is_finite() || w < 0.0 {
                    problems.push(format!(
                        "reward.{name} must be finite and non-negative, got {w}"
                    ));
                }
            }
            if ((w_succ + w_ndtw) - REWARD_SCALE).abs() > 1e-9 {
                problems.push(format!(
                    "reward.w_succ + reward.w_ndtw must be {REWARD_SCALE}, got {}",
                    w_succ + w_ndtw
                ));
            }
        }
        problems
    }

    /// The reward for one finished episode. Never NaN for any distance; a non-finite nDTW
    /// counts as 0 and a finite one is clamped to `[0, 1]`.
    pub fn reward(&self, outcome: &EpisodeOutcome) -> Reward {
        let success = outcome.success();
        let (success_term, ndtw_term) = match *self {
            Self::SoftSuccess => (REWARD_SCALE * outcome.soft_success(), 0.0),
            Self::HardSuccess => (if success { REWARD_SCALE } else { 0.0 }, 0.0),
            Self::PathAlignment { w_succ, w_ndtw } => {
                let paid = outcome.stop_called && !outcome.early_stopped;
                let ndtw = if paid && outcome.ndtw.is_finite() {
                    outcome.ndtw.clamp(0.0, 1.0)
                } else {
                    0.0
                };
                (w_succ * outcome.soft_success(), w_ndtw * ndtw)
            }
        };
        Reward {
            total: success_term + ndtw_term,
            success_term,
            ndtw_term,
            success,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(stop: bool, d: f64) -> EpisodeOutcome {
        EpisodeOutcome {
            stop_called: stop,
            distance_to_goal: d,
            ndtw: 0.6,
            early_stopped: false,
            success_distance: SUCCESS_DISTANCE,
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn soft_success_hand_cases() {
        let soft = RewardKind::SoftSuccess;
        // d = 0: 15 · (1 − 0/3) = 15.
        assert!(close(soft.reward(&outcome(true, 0.0)).total, 15.0));
        // d = 1.5: 15 · (1 − 0.5) = 7.5.
        assert!(close(soft.reward(&outcome(true, 1.5)).total, 7.5));
        // d = 2.999: 15 · (1 − 2.999/3) = 15 · 0.001/3 = 0.005.
        let r = soft.reward(&outcome(true, 2.999));
        assert!(r.success && close(r.total, 0.005), "{r:?}");
        // d = 3.0: not within the radius (strict <), 0.
        let r = soft.reward(&outcome(true, 3.0));
        assert!(!r.success && r.total == 0.0);
        // d = inf: 0, not NaN.
        let r = soft.reward(&outcome(true, f64::INFINITY));
        assert!(!r.success && r.total == 0.0 && !r.total.is_nan());
        // d = NaN: also a plain failure.
        assert_eq!(soft.reward(&outcome(true, f64::NAN)).total, 0.0);
        // No STOP at d = 0: 0.
        assert_eq!(soft.reward(&outcome(false, 0.0)).total, 0.0);
        // Early-stopped at d = 0 with STOP flagged: still 0 (a failure).
        let mut o = outcome(true, 0.0);
        o.early_stopped = true;
        let r = soft.reward(&o);
        assert!(!r.success && r.total == 0.0);
    }

    #[test]
    fn any_success_uses_the_success_test() {
        let mut early = outcome(true, 0.5);
        early.early_stopped = true;
        assert!(!any_success(&[
            outcome(false, 0.0),
            outcome(true, 3.0),
            early
        ]));
        assert!(any_success(&[outcome(false, 0.0), outcome(true, 2.5)]));
        assert!(!any_success(&[]));
    }

    #[test]
    fn hard_success_hand_cases() {
        let hard = RewardKind::HardSuccess;
        assert_eq!(hard.reward(&outcome(true, 0.0)).total, 15.0);
        assert_eq!(hard.reward(&outcome(true, 2.999)).total, 15.0);
        assert_eq!(hard.reward(&outcome(true, 3.0)).total, 0.0);
        assert_eq!(hard.reward(&outcome(true, f64::INFINITY)).total, 0.0);
        assert_eq!(hard.reward(&outcome(false, 1.0)).total, 0.0);
        let mut o = outcome(true, 1.0);
        o.early_stopped = true;
        assert_eq!(hard.reward(&o).total, 0.0);
    }

    #[test]
    fn path_alignment_hand_cases() {
        let pa = RewardKind::PathAlignment {
            w_succ: 10.0,
            w_ndtw: 5.0,
        };
        pa.validate().unwrap();
        // d = 1.5, nDTW 0.6: 10 · 0.5 + 5 · 0.6 = 5 + 3 = 8.
        let r = pa.reward(&outcome(true, 1.5));
        assert!(close(r.success_term, 5.0) && close(r.ndtw_term, 3.0) && close(r.total, 8.0));
        // STOP far away (d = inf): success term 0, nDTW still paid: 5 · 0.6 = 3.
        let r = pa.reward(&outcome(true, f64::INFINITY));
        assert!(close(r.total, 3.0) && !r.total.is_nan());
        // No STOP: nothing.
        assert_eq!(pa.reward(&outcome(false, 1.5)).total, 0.0);
        // Early-stopped: nothing.
        let mut o = outcome(true, 1.5);
        o.early_stopped = true;
        assert_eq!(pa.reward(&o).total, 0.0);
        // NaN nDTW counts as 0, nDTW > 1 is clamped.
        let mut o = outcome(true, 3.5);
        o.ndtw = f64::NAN;
        assert_eq!(pa.reward(&o).total, 0.0);
        o.ndtw = 1.5;
        assert!(close(pa.reward(&o).total, 5.0));
    }

    #[test]
    fn path_alignment_weights_validated() {
        let bad = RewardKind::PathAlignment {
            w_succ: 10.0,
            w_ndtw: 10.0,
        };
        assert!(bad.validate().is_err());
        let neg = RewardKind::PathAlignment {
            w_succ: 20.0,
            w_ndtw: -5.0,
        };
        let problems = neg.problems();
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(RewardKind::SoftSuccess.validate().is_ok());
    }

    #[test]
    fn serde_round_trip() {
        let pa = RewardKind::PathAlignment {
            w_succ: 12.0,
            w_ndtw: 3.0,
        };
        let s = toml::to_string(&pa).unwrap();
        assert_eq!(toml::from_str::<RewardKind>(&s).unwrap(), pa);
        let soft: RewardKind = toml::from_str("kind = \"soft_success\"").unwrap();
        assert_eq!(soft, RewardKind::SoftSuccess);
        // Unknown keys are rejected on the weighted variant (serde cannot check them on the
        // field-less ones) and unknown kinds always.
        let typo = "kind = \"path_alignment\"\nw_succ = 10.0\nw_ndtw = 5.0\nw_ntdw = 1.0";
        assert!(toml::from_str::<RewardKind>(typo).is_err());
        assert!(toml::from_str::<RewardKind>("kind = \"soft\"").is_err());
    }
}
