//! One RL iteration's batch while it is being generated: P prompts × G rollouts, ActiveVLN's
//! dynamic sampling (a group without any success is re-rolled whole, up to `max_attempts`
//! attempts in all) and, optionally, DAPO's zero-variance filter with refill rounds of fresh
//! prompts. It is a state machine fed one episode record at a time, so several batches can be
//! in flight at once (staleness > 0); each batch draws from its own RNG, seeded by the run seed
//! and its iteration, so its prompts and sampling seeds do not depend on event timing.

use std::collections::BTreeMap;

use anyhow::Result;
use rand::Rng;
use rand_pcg::Pcg64Mcg;
use shm_schema::TaskAssignment;

use super::{Rollout, outcome_of};
use crate::collect::EpisodeRecord;
use crate::grpo::{DapoFilter, DapoStatus, DapoVerdict, GroupDecision, GroupSampler, GrpoConfig};
use crate::streams::{Purpose, stream};

/// One finished rollout of a group.
pub(super) struct Member {
    pub rec: EpisodeRecord,
    pub roll: Rollout,
    pub index: u32,
}

/// A group as trained on: its slot in the batch (the group id's low bits), its prompt (an
/// index into the train split) and its members in rollout order.
pub(super) struct Group {
    pub slot: usize,
    pub prompt: usize,
    pub members: Vec<Member>,
}

impl Group {
    /// Each member's reward under `g.reward`, in rollout order.
    pub fn rewards(&self, g: &GrpoConfig) -> Vec<f64> {
        self.members
            .iter()
            .map(|m| g.reward.reward(&outcome_of(&m.rec)).total)
            .collect()
    }
}

/// What a batch needs from its surroundings to make tasks.
pub(super) struct TaskSource<'a> {
    /// One task template per train episode (budget, episode reference).
    pub templates: &'a [TaskAssignment],
    /// The train episodes' ids, parallel to `templates`.
    pub ids: &'a [String],
    /// The next free task id (shared by every batch and validation).
    pub next_task: u64,
    /// The policy version new tasks ask for (the newest published).
    pub version: u64,
    /// Sampling temperature.
    pub temperature: f32,
}

/// Counters of one batch's generation.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct BatchCounts {
    /// Groups re-rolled by dynamic sampling (each re-roll counted).
    pub rerolls: usize,
    /// Groups kept although their last attempt still had no success.
    pub still_failed: usize,
    /// Generation rounds (1 without the DAPO filter).
    pub rounds: usize,
    /// Groups the DAPO filter dropped for zero reward variance.
    pub dapo_dropped: usize,
    /// Informative groups the DAPO filter turned away because the batch was full.
    pub dapo_surplus: usize,
}

/// A batch being generated.
pub(super) struct BatchGen {
    /// The iteration it will train.
    pub iteration: u64,
    rng: Pcg64Mcg,
    group_size: usize,
    prompts: usize,
    sampler: GroupSampler,
    dapo: Option<DapoFilter>,
    round: Vec<Group>,
    waiting: BTreeMap<u64, (usize, u32)>,
    kept: Vec<Group>,
    next_slot: usize,
    counts: BatchCounts,
    done: bool,
}

impl BatchGen {
    /// Starts the batch of `iteration`: returns it with the tasks of its first round.
    pub fn start(
        iteration: u64,
        g: &GrpoConfig,
        run_seed: u64,
        train_len: usize,
        src: &mut TaskSource,
    ) -> Result<(Self, Vec<(TaskAssignment, String)>)> {
        let mut b = Self {
            iteration,
            rng: stream(run_seed, Purpose::RlBatch, iteration),
            group_size: g.group_size,
            prompts: g.prompts_per_iteration,
            sampler: GroupSampler::for_iteration(g)?,
            dapo: DapoFilter::for_iteration(g)?,
            round: Vec::new(),
            waiting: BTreeMap::new(),
            kept: Vec::new(),
            next_slot: 0,
            counts: BatchCounts::default(),
            done: false,
        };
        let tasks = b.new_round(g, train_len, src)?;
        Ok((b, tasks))
    }

    /// Whether every group is decided.
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// Whether `task_id` is one of this batch's outstanding tasks.
    pub fn owns(&self, task_id: u64) -> bool {
        self.waiting.contains_key(&task_id)
    }

    /// The kept groups (slot order) and the counters, once done.
    pub fn finish(self) -> (Vec<Group>, BatchCounts) {
        debug_assert!(self.done);
        (self.kept, self.counts)
    }

    fn new_round(
        &mut self,
        g: &GrpoConfig,
        train_len: usize,
        src: &mut TaskSource,
    ) -> Result<Vec<(TaskAssignment, String)>> {
        self.sampler = GroupSampler::for_iteration(g)?;
        self.counts.rounds += 1;
        self.round = (0..self.prompts)
            .map(|k| Group {
                slot: self.next_slot + k,
                prompt: self.rng.random_range(0..train_len),
                members: Vec::new(),
            })
            .collect();
        self.next_slot += self.prompts;
        let mut tasks = Vec::new();
        for gi in 0..self.round.len() {
            tasks.extend(self.tasks_for(gi, src));
        }
        Ok(tasks)
    }

    /// The G tasks of group `gi` of the current round.
    fn tasks_for(&mut self, gi: usize, src: &mut TaskSource) -> Vec<(TaskAssignment, String)> {
        let grp = &self.round[gi];
        let mut t = src.templates[grp.prompt];
        let id = src.ids[grp.prompt].clone();
        t.policy_version = src.version;
        t.temperature = src.temperature;
        t.group_id = (self.iteration << 16) | grp.slot as u64;
        (0..self.group_size)
            .map(|r| {
                t.task_id = src.next_task;
                src.next_task += 1;
                t.rollout_index = r as u32;
                t.seed = self.rng.random();
                self.waiting.insert(t.task_id, (gi, r as u32));
                (t, id.clone())
            })
            .collect()
    }

    /// Takes one of this batch's episode ends; returns the tasks to submit next (re-rolls, or
    /// a DAPO refill round) once the current attempt is complete.
    pub fn on_record(
        &mut self,
        rec: EpisodeRecord,
        roll: Rollout,
        g: &GrpoConfig,
        train_len: usize,
        src: &mut TaskSource,
    ) -> Result<Vec<(TaskAssignment, String)>> {
        let Some((gi, index)) = self.waiting.remove(&rec.task_id) else {
            return Ok(Vec::new());
        };
        self.round[gi].members.push(Member { rec, roll, index });
        if !self.waiting.is_empty() {
            return Ok(Vec::new());
        }
        // The attempt is complete: decide every group still pending.
        let mut tasks = Vec::new();
        for gi in self.sampler.pending() {
            let grp = &mut self.round[gi];
            grp.members.sort_by_key(|m| m.index);
            let success = grp.members.iter().any(|m| outcome_of(&m.rec).success());
            if self.sampler.report(gi, success)? == GroupDecision::Reroll {
                grp.members.clear();
                tasks.extend(self.tasks_for(gi, src));
            }
        }
        if !tasks.is_empty() {
            return Ok(tasks);
        }
        let summary = self.sampler.summary();
        self.counts.rerolls += summary.rerolls;
        self.counts.still_failed += summary.still_failed;
        let round = std::mem::take(&mut self.round);
        let Some(filter) = self.dapo.as_mut() else {
            self.kept = round;
            self.done = true;
            return Ok(Vec::new());
        };
        for grp in round {
            match filter.offer(&grp.rewards(g))? {
                DapoVerdict::Keep => self.kept.push(grp),
                DapoVerdict::ZeroVariance | DapoVerdict::Surplus => {}
            }
        }
        self.counts.dapo_dropped = filter.dropped();
        self.counts.dapo_surplus = filter.surplus();
        match filter.end_round()? {
            DapoStatus::Full => {
                self.done = true;
                Ok(Vec::new())
            }
            DapoStatus::NeedMore => self.new_round(g, train_len, src),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_schema::EpisodeStatus;

    fn record(task_id: u64, success: bool) -> EpisodeRecord {
        EpisodeRecord {
            task_id,
            episode_id: "ep".into(),
            actor_id: 0,
            status: if success {
                EpisodeStatus::Success
            } else {
                EpisodeStatus::Failed
            },
            reason: String::new(),
            turns: 1,
            collisions: 0,
            distance_to_goal: if success { 1.5 } else { 8.0 },
            success,
            oracle_success: success,
            spl: 0.0,
            ndtw: 0.0,
            sdtw: 0.0,
            path_length: 0.0,
            steps: 1,
        }
    }

    struct Fixture {
        templates: Vec<TaskAssignment>,
        ids: Vec<String>,
    }

    impl Fixture {
        fn new(n: usize) -> Self {
            Self {
                templates: (0..n)
                    .map(|i| {
                        let mut t = TaskAssignment::default();
                        t.episode.index = i as u64;
                        t
                    })
                    .collect(),
                ids: (0..n).map(|i| format!("ep{i}")).collect(),
            }
        }
        fn src(&self, next_task: u64) -> TaskSource<'_> {
            TaskSource {
                templates: &self.templates,
                ids: &self.ids,
                next_task,
                version: 7,
                temperature: 0.9,
            }
        }
    }

    /// Feeds every task an outcome from `succeeds(group slot, rollout)`; returns the batch's
    /// groups and counts once it is done, and the number of tasks it issued.
    fn drive(
        g: &GrpoConfig,
        succeeds: impl Fn(u64, u32, usize) -> bool,
    ) -> (Vec<Group>, BatchCounts, usize) {
        let fx = Fixture::new(50);
        let mut src = fx.src(100);
        let (mut b, mut tasks) = BatchGen::start(3, g, 42, 50, &mut src).unwrap();
        let mut issued = 0;
        let mut round = 0;
        while !tasks.is_empty() {
            issued += tasks.len();
            round += 1;
            let mut next = Vec::new();
            for (t, id) in tasks {
                assert_eq!(t.policy_version, 7);
                assert_eq!(t.temperature, 0.9);
                assert_eq!(t.group_id >> 16, 3);
                assert_eq!(id, format!("ep{}", t.episode.index));
                let ok = succeeds(t.group_id & 0xffff, t.rollout_index, round);
                next.extend(
                    b.on_record(record(t.task_id, ok), Rollout::default(), g, 50, &mut src)
                        .unwrap(),
                );
            }
            tasks = next;
        }
        assert!(b.is_done());
        let (groups, counts) = b.finish();
        (groups, counts, issued)
    }

    #[test]
    fn failed_groups_are_rerolled_once_and_kept() {
        let g = GrpoConfig {
            prompts_per_iteration: 3,
            group_size: 2,
            ..Default::default()
        };
        // Slot 0 always succeeds, slot 1 only on its second attempt, slot 2 never.
        let (groups, counts, issued) = drive(&g, |slot, _, round| match slot {
            0 => true,
            1 => round >= 2,
            _ => false,
        });
        assert_eq!(groups.len(), 3);
        assert_eq!(counts.rerolls, 2);
        assert_eq!(counts.still_failed, 1);
        assert_eq!(counts.rounds, 1);
        assert_eq!(issued, 3 * 2 + 2 * 2);
        for grp in &groups {
            assert_eq!(
                grp.members.iter().map(|m| m.index).collect::<Vec<_>>(),
                [0, 1]
            );
        }
        assert!(groups[1].members.iter().all(|m| m.rec.success));
    }

    #[test]
    fn dapo_refills_with_fresh_prompts_until_full() {
        let g = GrpoConfig {
            prompts_per_iteration: 2,
            group_size: 2,
            dynamic_sampling: false,
            dapo_filter: true,
            ..Default::default()
        };
        // Rollout 0 succeeds in every other slot: slots 0, 2, 4... are informative.
        let (groups, counts, issued) = drive(&g, |slot, r, _| slot % 2 == 0 && r == 0);
        assert_eq!(groups.len(), 2);
        assert_eq!(counts.rounds, 2);
        assert_eq!(counts.dapo_dropped, 2);
        assert_eq!(counts.rerolls, 0);
        assert_eq!(issued, 8);
        assert_eq!(groups.iter().map(|g| g.slot).collect::<Vec<_>>(), [0, 2]);
    }

    #[test]
    fn dapo_gives_up_after_max_rounds() {
        let g = GrpoConfig {
            prompts_per_iteration: 2,
            group_size: 2,
            dynamic_sampling: false,
            dapo_filter: true,
            dapo_max_rounds: 2,
            ..Default::default()
        };
        let fx = Fixture::new(10);
        let mut src = fx.src(100);
        let (mut b, mut tasks) = BatchGen::start(1, &g, 0, 10, &mut src).unwrap();
        let mut failed = None;
        'outer: while !tasks.is_empty() {
            let mut next = Vec::new();
            for (t, _) in tasks {
                match b.on_record(
                    record(t.task_id, false),
                    Rollout::default(),
                    &g,
                    10,
                    &mut src,
                ) {
                    Ok(more) => next.extend(more),
                    Err(e) => {
                        failed = Some(e.to_string());
                        break 'outer;
                    }
                }
            }
            tasks = next;
        }
        let msg = failed.expect("two rounds without signal must fail");
        assert!(msg.contains("dapo_max_rounds"), "{msg}");
    }

    #[test]
    fn prompts_and_seeds_depend_on_seed_and_iteration_only() {
        let g = GrpoConfig::default();
        let fx = Fixture::new(100);
        let (mut a, mut b) = (fx.src(100), fx.src(5_000));
        let (_, ta) = BatchGen::start(4, &g, 9, 100, &mut a).unwrap();
        let (_, tb) = BatchGen::start(4, &g, 9, 100, &mut b).unwrap();
        let key = |t: &[(TaskAssignment, String)]| -> Vec<(String, u64, u64)> {
            t.iter()
                .map(|(t, id)| (id.clone(), t.seed, t.group_id))
                .collect()
        };
        assert_eq!(key(&ta), key(&tb));
        let (_, tc) = BatchGen::start(5, &g, 9, 100, &mut a).unwrap();
        assert_ne!(key(&ta), key(&tc));
    }
}
