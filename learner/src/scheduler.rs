//! The learner's task scheduler: hands tasks to connected actors (a few queued per actor so
//! their preloaders can look ahead), tracks what is in flight where, re-issues an actor's
//! in-flight tasks when it restarts (a new hello with another pid) or falls silent (no heartbeat
//! within the timeout), gives work again to a silent actor that is heard from again (a stalled
//! process resumed), and counts every task's episode end exactly once.
//!
//! Pure bookkeeping: the caller moves messages between it and the transport.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use shm_schema::{EpisodeEnd, TaskAssignment};

/// What the scheduler knows of one actor.
#[derive(Clone, Debug)]
struct ActorSlot {
    pid: u32,
    last_seen: Instant,
    alive: bool,
}

/// Why an episode end was not counted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ignored {
    /// The task had already finished (a re-issued duplicate, or a late report).
    Duplicate,
    /// No such task was ever issued.
    Unknown,
    /// The task was never given to the actor that reported it (a forged or misrouted result).
    NotLeased,
}

/// Counters for logs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SchedulerStats {
    /// Tasks sent to actors, re-issues included.
    pub sent: u64,
    /// Tasks put back in the queue because their actor restarted or went silent.
    pub reissued: u64,
    /// Episode ends not counted (duplicates, unknown tasks, results from an actor the task was
    /// never given to).
    pub ignored: u64,
    /// Of those, results from an actor the task was never given to.
    pub not_leased: u64,
    /// Actor restarts seen (a hello from a known actor id with a new pid).
    pub restarts: u64,
    /// Actors declared dead for silence and later heard from again (heartbeat or result).
    pub revived: u64,
}

/// Task bookkeeping for one batch of work.
pub struct Scheduler {
    per_actor: usize,
    heartbeat_timeout: Duration,
    queue: VecDeque<TaskAssignment>,
    in_flight: BTreeMap<u64, (u32, TaskAssignment)>,
    sent_at: BTreeMap<u64, Instant>,
    /// Every actor each unfinished task was sent to: only they may report it (an actor whose
    /// task was re-issued while it was silent may still finish it first).
    holders: BTreeMap<u64, Vec<u32>>,
    lease: Duration,
    done: BTreeMap<u64, EpisodeEnd>,
    actors: BTreeMap<u32, ActorSlot>,
    total: usize,
    stats: SchedulerStats,
    /// Scene key of each (split code, episode index), when known ([`Self::set_scene_keys`]).
    scene_keys: BTreeMap<(u32, u64), u64>,
    /// The actor each scene's episodes go to (the one that has it cached).
    scene_owner: BTreeMap<u64, u32>,
}

impl Scheduler {
    /// A scheduler keeping up to `per_actor` tasks queued at each actor, declaring an actor
    /// dead after `heartbeat_timeout` of silence.
    pub fn new(per_actor: usize, heartbeat_timeout: Duration) -> Self {
        Self {
            per_actor: per_actor.max(1),
            heartbeat_timeout,
            queue: VecDeque::new(),
            in_flight: BTreeMap::new(),
            sent_at: BTreeMap::new(),
            holders: BTreeMap::new(),
            lease: heartbeat_timeout * 6,
            done: BTreeMap::new(),
            actors: BTreeMap::new(),
            total: 0,
            stats: SchedulerStats::default(),
            scene_keys: BTreeMap::new(),
            scene_owner: BTreeMap::new(),
        }
    }

    /// Tells the scheduler which scene each episode is in, as a key per (split code, episode
    /// index). Dispatch then sends a scene's episodes to the actor that first got one of them
    /// (scene affinity: each actor loads and caches fewer scenes), falling back to any task
    /// when none of that actor's scenes is queued, so no actor idles.
    pub fn set_scene_keys(&mut self, keys: BTreeMap<(u32, u64), u64>) {
        self.scene_keys = keys;
    }

    /// The queue position of the task to give `actor` next: the first (within a look-ahead
    /// window) of a scene it owns, else of a scene nobody owns yet, else the front.
    fn pick(&self, actor: u32, window: usize) -> usize {
        if self.scene_keys.is_empty() {
            return 0;
        }
        let key = |t: &TaskAssignment| {
            self.scene_keys
                .get(&(t.episode.split, t.episode.index))
                .copied()
        };
        let mut unowned = None;
        for (i, t) in self.queue.iter().take(window).enumerate() {
            match key(t).and_then(|k| self.scene_owner.get(&k)) {
                Some(&owner) if owner == actor => return i,
                None if unowned.is_none() && key(t).is_some() => unowned = Some(i),
                _ => {}
            }
        }
        unowned.unwrap_or(0)
    }

    /// Adds tasks to run (task ids must be unique).
    pub fn submit(&mut self, tasks: impl IntoIterator<Item = TaskAssignment>) {
        for t in tasks {
            self.queue.push_back(t);
            self.total += 1;
        }
    }

    /// An actor said hello. A known actor id with a new pid has restarted: its in-flight tasks
    /// go back to the front of the queue.
    pub fn on_hello(&mut self, actor: u32, pid: u32, now: Instant) {
        let restarted = self.actors.get(&actor).is_some_and(|a| a.pid != pid);
        let revived = self.actors.get(&actor).is_some_and(|a| !a.alive);
        self.actors.insert(
            actor,
            ActorSlot {
                pid,
                last_seen: now,
                alive: true,
            },
        );
        if restarted {
            self.stats.restarts += 1;
        }
        if restarted || revived {
            self.requeue_actor(actor);
        }
    }

    /// An actor is alive. One declared dead for silence takes work again (its tasks were
    /// re-issued when it fell silent; whatever it still finishes of them counts once, first
    /// come). Returns whether the actor was revived by this message.
    pub fn on_heartbeat(&mut self, actor: u32, now: Instant) -> bool {
        let Some(a) = self.actors.get_mut(&actor) else {
            return false;
        };
        a.last_seen = now;
        if a.alive {
            return false;
        }
        a.alive = true;
        self.stats.revived += 1;
        true
    }

    /// How long a task may stay in flight before it is re-issued even though its actor is
    /// alive (a message lost in transport must not stall the run). Default: six heartbeat
    /// timeouts.
    pub fn set_lease(&mut self, lease: Duration) {
        self.lease = lease;
    }

    /// Marks actors silent for longer than the timeout as dead and re-queues their tasks, and
    /// re-queues tasks whose lease ran out; returns the actors declared dead now.
    pub fn check_timeouts(&mut self, now: Instant) -> Vec<u32> {
        let expired: Vec<u64> = self
            .sent_at
            .iter()
            .filter(|(id, t)| {
                self.in_flight.contains_key(id) && now.duration_since(**t) > self.lease
            })
            .map(|(&id, _)| id)
            .collect();
        for id in expired {
            if let Some((_, task)) = self.in_flight.remove(&id) {
                self.sent_at.remove(&id);
                self.queue.push_front(task);
                self.stats.reissued += 1;
            }
        }
        let dead: Vec<u32> = self
            .actors
            .iter()
            .filter(|(_, a)| a.alive && now.duration_since(a.last_seen) > self.heartbeat_timeout)
            .map(|(&id, _)| id)
            .collect();
        for &id in &dead {
            if let Some(a) = self.actors.get_mut(&id) {
                a.alive = false;
            }
            self.requeue_actor(id);
        }
        dead
    }

    fn requeue_actor(&mut self, actor: u32) {
        let ids: Vec<u64> = self
            .in_flight
            .iter()
            .filter(|(_, (a, _))| *a == actor)
            .map(|(&id, _)| id)
            .collect();
        // Re-issue in the original order, ahead of untouched work.
        for id in ids.into_iter().rev() {
            if let Some((_, task)) = self.in_flight.remove(&id) {
                self.queue.push_front(task);
                self.stats.reissued += 1;
            }
        }
    }

    /// Hands queued tasks to live actors with room, through `send(actor, task)`; a task whose
    /// send fails stays queued. Returns how many were sent.
    pub fn dispatch<E>(
        &mut self,
        mut send: impl FnMut(u32, &TaskAssignment) -> Result<(), E>,
    ) -> usize {
        let mut sent = 0;
        let live: Vec<u32> = self
            .actors
            .iter()
            .filter(|(_, a)| a.alive)
            .map(|(&id, _)| id)
            .collect();
        'outer: loop {
            let mut progressed = false;
            for &actor in &live {
                let load = self.in_flight.values().filter(|(a, _)| *a == actor).count();
                if load >= self.per_actor {
                    continue;
                }
                if self.queue.is_empty() {
                    break 'outer;
                }
                let window = 4 * self.per_actor * live.len();
                let at = self.pick(actor, window);
                let task = self.queue.remove(at).expect("index within the queue");
                if send(actor, &task).is_err() {
                    self.queue.insert(at, task);
                    continue;
                }
                if let Some(&k) = self
                    .scene_keys
                    .get(&(task.episode.split, task.episode.index))
                {
                    self.scene_owner.entry(k).or_insert(actor);
                }
                self.in_flight.insert(task.task_id, (actor, task));
                self.sent_at.insert(task.task_id, Instant::now());
                self.holders.entry(task.task_id).or_default().push(actor);
                self.stats.sent += 1;
                sent += 1;
                progressed = true;
            }
            if !progressed {
                break;
            }
        }
        sent
    }

    /// Counts an episode end, once per task.
    pub fn on_episode_end(&mut self, end: &EpisodeEnd) -> Result<(), Ignored> {
        if self.done.contains_key(&end.task_id) {
            self.stats.ignored += 1;
            return Err(Ignored::Duplicate);
        }
        if !self.was_given(end.task_id, end.actor_id) {
            self.stats.ignored += 1;
            let known = self.in_flight.contains_key(&end.task_id)
                || self.queue.iter().any(|t| t.task_id == end.task_id);
            if !known {
                return Err(Ignored::Unknown);
            }
            self.stats.not_leased += 1;
            return Err(Ignored::NotLeased);
        }
        self.sent_at.remove(&end.task_id);
        self.holders.remove(&end.task_id);
        let known = self.in_flight.remove(&end.task_id).is_some()
            || self.queue.iter().any(|t| t.task_id == end.task_id);
        if !known {
            self.stats.ignored += 1;
            return Err(Ignored::Unknown);
        }
        // A report for a task that had been re-queued still counts; drop the queued copy.
        self.queue.retain(|t| t.task_id != end.task_id);
        self.done.insert(end.task_id, *end);
        Ok(())
    }

    /// Whether `task_id` (unfinished) was ever sent to `actor`: only such an actor's turn
    /// records and result are taken.
    pub fn was_given(&self, task_id: u64, actor: u32) -> bool {
        self.holders
            .get(&task_id)
            .is_some_and(|h| h.contains(&actor))
    }

    /// Whether every submitted task has finished.
    pub fn finished(&self) -> bool {
        self.done.len() == self.total
    }

    /// Finished episodes by task id.
    pub fn results(&self) -> &BTreeMap<u64, EpisodeEnd> {
        &self.done
    }

    /// Tasks not yet finished.
    pub fn remaining(&self) -> usize {
        self.total - self.done.len()
    }

    /// How long since any actor was last heard from (`None` before the first hello).
    pub fn silent_for(&self, now: Instant) -> Option<Duration> {
        let last = self.actors.values().map(|a| a.last_seen).max()?;
        Some(now.saturating_duration_since(last))
    }

    /// Actors currently believed alive.
    pub fn live_actors(&self) -> usize {
        self.actors.values().filter(|a| a.alive).count()
    }

    /// Counters.
    pub fn stats(&self) -> SchedulerStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn task(id: u64) -> TaskAssignment {
        TaskAssignment {
            task_id: id,
            ..Default::default()
        }
    }

    fn end(id: u64) -> EpisodeEnd {
        EpisodeEnd {
            task_id: id,
            ..Default::default()
        }
    }

    /// The end of task `id` as reported by the first actor it was given to (actor 0 when
    /// none was).
    fn ended(s: &Scheduler, id: u64) -> EpisodeEnd {
        EpisodeEnd {
            actor_id: s.holders.get(&id).map_or(0, |h| h[0]),
            ..end(id)
        }
    }

    #[test]
    fn a_result_from_an_actor_never_given_the_task_is_not_counted() {
        let t0 = Instant::now();
        let mut s = Scheduler::new(1, Duration::from_secs(5));
        s.submit((1..=2).map(task));
        s.on_hello(0, 100, t0);
        s.on_hello(1, 200, t0);
        s.dispatch(|_, _| -> Result<(), ()> { Ok(()) });
        let holder = s.holders[&1][0];
        let forged = EpisodeEnd {
            actor_id: 1 - holder,
            ..end(1)
        };
        assert_eq!(s.on_episode_end(&forged), Err(Ignored::NotLeased));
        assert_eq!(s.stats().not_leased, 1);
        assert!(s.was_given(1, holder) && !s.was_given(1, 1 - holder));
        s.on_episode_end(&ended(&s, 1)).unwrap();
        assert_eq!(s.results()[&1].actor_id, holder);
        assert_eq!(s.remaining(), 1);
    }

    #[test]
    fn restart_reissues_in_flight_tasks_and_counts_each_once() {
        let t0 = Instant::now();
        let mut s = Scheduler::new(2, Duration::from_secs(5));
        s.submit((1..=6).map(task));
        s.on_hello(0, 100, t0);
        s.on_hello(1, 200, t0);
        let mut sent = Vec::new();
        assert_eq!(
            s.dispatch(|a, t| -> Result<(), ()> {
                sent.push((a, t.task_id));
                Ok(())
            }),
            4
        );
        assert_eq!(sent, vec![(0, 1), (1, 2), (0, 3), (1, 4)]);
        s.on_episode_end(&ended(&s, 1)).unwrap();
        // Actor 1 crashes and comes back with a new pid: tasks 2 and 4 are re-issued first.
        s.on_hello(1, 201, t0);
        assert_eq!(s.stats().restarts, 1);
        let mut again = Vec::new();
        s.dispatch(|a, t| -> Result<(), ()> {
            again.push((a, t.task_id));
            Ok(())
        });
        assert_eq!(again, vec![(0, 2), (1, 4), (1, 5)]);
        // A late report of task 2 from before the crash counts; the re-run's report does not.
        s.on_episode_end(&ended(&s, 2)).unwrap();
        assert_eq!(s.on_episode_end(&ended(&s, 2)), Err(Ignored::Duplicate));
        assert_eq!(s.on_episode_end(&ended(&s, 99)), Err(Ignored::Unknown));
        for id in [3, 4, 5] {
            s.on_episode_end(&ended(&s, id)).unwrap();
        }
        s.dispatch(|_, _| -> Result<(), ()> { Ok(()) });
        s.on_episode_end(&ended(&s, 6)).unwrap();
        assert!(s.finished());
        assert_eq!(s.results().len(), 6);
    }

    #[test]
    fn silent_actor_is_declared_dead_and_failed_sends_stay_queued() {
        let t0 = Instant::now();
        let mut s = Scheduler::new(1, Duration::from_millis(100));
        s.submit((1..=2).map(task));
        s.on_hello(0, 1, t0);
        s.on_hello(1, 2, t0);
        s.dispatch(|a, _| if a == 1 { Err(()) } else { Ok(()) });
        assert_eq!(s.stats().sent, 1);
        s.on_heartbeat(1, t0 + Duration::from_millis(150));
        assert_eq!(s.check_timeouts(t0 + Duration::from_millis(200)), vec![0]);
        assert_eq!(s.live_actors(), 1);
        let mut got = Vec::new();
        s.dispatch(|a, t| -> Result<(), ()> {
            got.push((a, t.task_id));
            Ok(())
        });
        assert_eq!(got, vec![(1, 1)], "task 1 moved to the live actor");
    }

    /// A stalled actor (SIGSTOP, a long pause) is declared dead and its tasks re-issued; when
    /// it is heard from again it gets new work, and its late result of a re-issued task counts
    /// once, whoever reports first.
    #[test]
    fn a_silent_actor_heard_from_again_gets_work_again() {
        let t0 = Instant::now();
        let ms = |m| t0 + Duration::from_millis(m);
        let mut s = Scheduler::new(1, Duration::from_millis(100));
        s.submit((1..=4).map(task));
        s.on_hello(0, 1, t0);
        s.on_hello(1, 2, t0);
        let mut sent = Vec::new();
        let record = |s: &mut Scheduler, sent: &mut Vec<(u32, u64)>| {
            s.dispatch(|a, t| -> Result<(), ()> {
                sent.push((a, t.task_id));
                Ok(())
            });
        };
        record(&mut s, &mut sent);
        assert_eq!(sent, vec![(0, 1), (1, 2)]);
        // Actor 0 stalls; actor 1 keeps beating and gets task 1 once it finished task 2.
        s.on_heartbeat(1, ms(150));
        assert_eq!(s.check_timeouts(ms(150)), vec![0]);
        s.on_episode_end(&ended(&s, 2)).unwrap();
        sent.clear();
        record(&mut s, &mut sent);
        assert_eq!(sent, vec![(1, 1)]);
        // Actor 0 resumes: revived once, and dispatch gives it the next task.
        assert!(s.on_heartbeat(0, ms(300)));
        assert!(!s.on_heartbeat(0, ms(310)));
        assert_eq!((s.live_actors(), s.stats().revived), (2, 1));
        sent.clear();
        record(&mut s, &mut sent);
        assert_eq!(sent, vec![(0, 3)]);
        // Its late report of task 1 counts; actor 1's copy is the duplicate.
        s.on_episode_end(&ended(&s, 1)).unwrap();
        assert_eq!(s.on_episode_end(&ended(&s, 1)), Err(Ignored::Duplicate));
        s.on_heartbeat(1, ms(310));
        assert!(s.check_timeouts(ms(320)).is_empty());
    }

    #[test]
    fn an_expired_lease_reissues_a_task_of_a_live_actor() {
        let t0 = Instant::now();
        let mut s = Scheduler::new(1, Duration::from_secs(60));
        s.set_lease(Duration::from_millis(1));
        s.submit([task(7)]);
        s.on_hello(0, 1, t0);
        s.dispatch(|_, _| -> Result<(), ()> { Ok(()) });
        std::thread::sleep(Duration::from_millis(5));
        assert!(
            s.check_timeouts(Instant::now()).is_empty(),
            "the actor is alive"
        );
        assert_eq!(s.stats().reissued, 1);
        let mut again = Vec::new();
        s.dispatch(|a, t| -> Result<(), ()> {
            again.push((a, t.task_id));
            Ok(())
        });
        assert_eq!(again, vec![(0, 7)]);
    }

    #[test]
    fn scene_affinity_keeps_a_scenes_episodes_on_one_actor_without_idling() {
        let t0 = Instant::now();
        let mut s = Scheduler::new(1, Duration::from_secs(60));
        // Episodes 0..8 of split 0: scenes A B A B A B A A (keys 10 and 20).
        let scenes = [10u64, 20, 10, 20, 10, 20, 10, 10];
        s.set_scene_keys(
            scenes
                .iter()
                .enumerate()
                .map(|(i, &k)| ((0, i as u64), k))
                .collect(),
        );
        s.submit((0..8).map(|i| {
            let mut t = task(100 + i);
            t.episode.index = i;
            t
        }));
        s.on_hello(0, 1, t0);
        s.on_hello(1, 2, t0);
        let mut sent: Vec<(u32, u64)> = Vec::new();
        let take = |s: &mut Scheduler, sent: &mut Vec<(u32, u64)>| {
            s.dispatch(|a, t| -> Result<(), ()> {
                sent.push((a, t.episode.index));
                Ok(())
            });
        };
        take(&mut s, &mut sent);
        // Actor 0 takes the front (scene A); actor 1 takes the first unowned scene (B).
        assert_eq!(sent, vec![(0, 0), (1, 1)]);
        for round in 0..3 {
            let (done0, done1) = (sent[sent.len() - 2].1, sent[sent.len() - 1].1);
            s.on_episode_end(&ended(&s, 100 + done0)).unwrap();
            s.on_episode_end(&ended(&s, 100 + done1)).unwrap();
            take(&mut s, &mut sent);
            assert!(
                sent.len() >= 2 * (round + 2) - 1,
                "no actor idles: {sent:?}"
            );
        }
        for &(a, i) in &sent {
            let want = if scenes[i as usize] == 10 { 0 } else { 1 };
            // Scene B runs out after three episodes; actor 1 then helps with scene A.
            if !(a == 1 && scenes[i as usize] == 10) {
                assert_eq!(
                    a, want,
                    "episode {i} of scene {} went to actor {a}: {sent:?}",
                    scenes[i as usize]
                );
            }
        }
        let b_on_1 = sent
            .iter()
            .filter(|&&(a, i)| a == 1 && scenes[i as usize] == 20)
            .count();
        assert_eq!(b_on_1, 3, "every scene-B episode on actor 1: {sent:?}");
    }
}
