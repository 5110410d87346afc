//! One conformance suite run against every transport: each test is written once, generic over
//! [`TransportKind`], and instantiated for iceoryx2, HTTP and Zenoh by `conformance!`.
//!
//! Each test gets its own run id, iceoryx2 prefix and temporary root, so parallel tests and test
//! binaries never meet.

use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use shm_schema::{
    ControlCommand, EpisodeEnd, EpisodeMetrics, EpisodeRef, EpisodeStatus, Heartbeat, Hello,
    LAYOUT_VERSION, PolicyKind, PolicySnapshotHeader, Pose, Reason, Role, SceneId, SchemaError,
    TaskAssignment, TurnRecordHeader,
};
use transport::{
    ActorEndpoint, LearnerEndpoint, OwnedLearnerEvent, TransportConfig, TransportError,
    TransportKind, connect_actor, connect_learner,
};

struct Fixture {
    cfg: TransportConfig,
    _root: tempfile::TempDir,
}

impl Drop for Fixture {
    fn drop(&mut self) {
        // iceoryx2 keeps one 16-byte `global_mgmt` file per prefix on purpose; a test prefix is
        // never used again, so remove it.
        for name in shm_files(&self.cfg.iox_prefix) {
            let _ = std::fs::remove_file(format!("/dev/shm/{name}"));
        }
    }
}

fn fixture(kind: TransportKind) -> Fixture {
    static N: AtomicU32 = AtomicU32::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    let root = tempfile::tempdir().unwrap();
    let tag = format!("t{}x{n}x{:x}", std::process::id(), nanos);
    let mut cfg = TransportConfig::new(kind, &format!("run-{tag}"));
    cfg.iox_prefix = format!("{tag}_");
    cfg.iox_root = root.path().to_path_buf();
    cfg.max_actors = 4;
    cfg.max_snapshot_bytes = 1 << 20;
    Fixture { cfg, _root: root }
}

/// Polls the learner until `done` holds for the collected events, or fails after 10 s.
fn pump_until(
    learner: &mut dyn LearnerEndpoint,
    events: &mut Vec<OwnedLearnerEvent>,
    done: impl Fn(&[OwnedLearnerEvent]) -> bool,
) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while !done(events) {
        assert!(
            Instant::now() < deadline,
            "timed out; got {} events",
            events.len()
        );
        learner
            .poll_timeout(Duration::from_millis(10), &mut |e| {
                events.push(e.to_owned_event())
            })
            .unwrap();
    }
}

fn count_hellos(ev: &[OwnedLearnerEvent]) -> usize {
    ev.iter()
        .filter(|e| matches!(e, OwnedLearnerEvent::Hello(_)))
        .count()
}

fn task(id: u64) -> TaskAssignment {
    TaskAssignment {
        task_id: id,
        episode: EpisodeRef {
            split: 2,
            reserved: 0,
            index: 1000 + id,
            episode_id: SceneId::new(&format!("apt_{id:04}/ep_{}", id * 7)).unwrap(),
        },
        group_id: id / 4,
        seed: 0xdead_beef ^ id,
        policy_version: 3,
        rollout_index: (id % 4) as u32,
        step_budget: 500,
        temperature: 0.7,
        policy_kind: PolicyKind::Random as u32,
        flags: TaskAssignment::FLAG_EVAL,
        expert_mix: 0.25,
    }
}

fn frame(seed: u64, len: usize) -> Vec<u8> {
    let mut x = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect()
}

fn turn(task_id: u64, i: u32, w: u32, h: u32) -> TurnRecordHeader {
    TurnRecordHeader {
        task_id,
        policy_version: 9,
        turn_index: i,
        actor_id: 1,
        pose: Pose {
            x: 1.5 + i as f32,
            y: 0.25,
            z: -3.0,
            yaw: 0.125 * i as f32,
        },
        action_tokens: [1, 2, 3, 0xffff],
        logprobs: [-0.5, -1.25, -2.0, -0.01],
        n_tokens: 4,
        frame_width: w,
        frame_height: h,
        frame_channels: 3,
        steps_before: 3 * i,
        flags: 0,
        distance_to_goal: 7.5 - 0.5 * i as f32,
        n_label_tokens: 3,
        label_tokens: [4, 5, 11, 0],
    }
}

fn episode_end(task_id: u64) -> EpisodeEnd {
    EpisodeEnd {
        task_id,
        policy_version: 9,
        actor_id: 1,
        status: EpisodeStatus::EarlyStopped as u32,
        error_code: 0,
        n_turns: 20,
        collisions: 2,
        early_stopped: 1,
        metrics: EpisodeMetrics {
            distance_to_goal: 2.75,
            path_length: 11.5,
            spl: 0.0,
            ndtw: 0.4375,
            sdtw: 0.0,
            steps: 60,
            oracle_success: 1,
            reserved: 0,
        },
        reason: Reason::new("step budget exhausted").unwrap(),
    }
}

fn tasks_reach_one_actor_exactly_once(kind: TransportKind) {
    let fx = fixture(kind);
    let mut learner = connect_learner(&fx.cfg).unwrap();
    let acfg = learner.actor_config();
    let mut a0 = connect_actor(&acfg, 0).unwrap();
    let mut a1 = connect_actor(&acfg, 1).unwrap();
    let mut ev = Vec::new();
    pump_until(learner.as_mut(), &mut ev, |e| count_hellos(e) == 2);
    for id in 0..10 {
        learner.send_task(0, &task(id)).unwrap();
    }
    for id in 100..105 {
        learner.send_task(1, &task(id)).unwrap();
    }
    let recv_all = |a: &mut dyn ActorEndpoint| {
        let mut got = Vec::new();
        while let Some(t) = a.recv_task(Duration::from_millis(200)).unwrap() {
            got.push(t);
        }
        got
    };
    let got0 = recv_all(a0.as_mut());
    let got1 = recv_all(a1.as_mut());
    assert_eq!(got0, (0..10).map(task).collect::<Vec<_>>());
    assert_eq!(got1, (100..105).map(task).collect::<Vec<_>>());
    assert_eq!(
        got0[3].episode.episode_id.as_str().unwrap(),
        "apt_0003/ep_21"
    );
    assert_eq!(got0[3].policy_kind().unwrap(), PolicyKind::Random);
}

fn turns_and_episode_ends_round_trip(kind: TransportKind) {
    let fx = fixture(kind);
    let mut learner = connect_learner(&fx.cfg).unwrap();
    let mut actor = connect_actor(&learner.actor_config(), 1).unwrap();
    let sent: Vec<(TurnRecordHeader, Vec<u8>)> = (0..20)
        .map(|i| {
            // Mostly 64x64, plus other sizes up to the maximum.
            let (w, h) = match i {
                5 => (128, 128),
                6 => (17, 3),
                _ => (64, 64),
            };
            (turn(42, i, w, h), frame(i as u64, (w * h * 3) as usize))
        })
        .collect();
    for (h, f) in &sent {
        actor.send_turn(h, f).unwrap();
    }
    actor.send_episode_end(&episode_end(42)).unwrap();
    let hb = Heartbeat {
        actor_id: 1,
        pid: 77,
        tasks_done: 5,
        timestamp_us: transport::now_us(),
    };
    actor.send_heartbeat(&hb).unwrap();
    let mut ev = Vec::new();
    pump_until(learner.as_mut(), &mut ev, |e| {
        e.iter()
            .any(|x| matches!(x, OwnedLearnerEvent::Heartbeat(_)))
            && e.iter()
                .any(|x| matches!(x, OwnedLearnerEvent::EpisodeEnd(_)))
            && e.iter()
                .filter(|x| matches!(x, OwnedLearnerEvent::Turn { .. }))
                .count()
                == 20
    });
    let turns: Vec<(TurnRecordHeader, Vec<u8>)> = ev
        .iter()
        .filter_map(|e| match e {
            OwnedLearnerEvent::Turn { header, frame } => Some((*header, frame.clone())),
            _ => None,
        })
        .collect();
    assert_eq!(
        turns, sent,
        "turn records must arrive intact and bit-exact, in order"
    );
    let end = ev.iter().find_map(|e| match e {
        OwnedLearnerEvent::EpisodeEnd(x) => Some(*x),
        _ => None,
    });
    assert_eq!(end, Some(episode_end(42)));
    assert_eq!(end.unwrap().status().unwrap(), EpisodeStatus::EarlyStopped);
    assert!(ev.contains(&OwnedLearnerEvent::Heartbeat(hb)));
    // Oversized frames are refused by the sender.
    let big = turn(42, 99, 256, 256);
    let err = actor.send_turn(&big, &frame(1, 256 * 256 * 3)).unwrap_err();
    assert!(matches!(err, TransportError::TooLarge { .. }), "{err}");
    // A frame that does not match its header is refused too.
    let err = actor.send_turn(&turn(42, 0, 64, 64), &[0; 10]).unwrap_err();
    assert!(
        matches!(err, TransportError::Schema(SchemaError::FrameSize { .. })),
        "{err}"
    );
}

fn late_joiner_gets_newest_snapshot_only(kind: TransportKind) {
    let fx = fixture(kind);
    let mut learner = connect_learner(&fx.cfg).unwrap();
    for v in 1..=3u64 {
        learner
            .publish_policy(v, 0xabc, &frame(v, 1000 * v as usize))
            .unwrap();
    }
    let mut actor = connect_actor(&learner.actor_config(), 2).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let snap = loop {
        learner.poll(&mut |_| {}).unwrap();
        if let Some(s) = actor.latest_policy().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "no snapshot reached the late joiner"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    assert_eq!(snap.header.version, 3);
    assert_eq!(snap.header.model_shape_hash, 0xabc);
    assert_eq!(snap.bytes, frame(3, 3000));
    for _ in 0..5 {
        learner.poll(&mut |_| {}).unwrap();
        assert_eq!(
            actor.latest_policy().unwrap(),
            None,
            "an old snapshot came through"
        );
    }
    learner.publish_policy(4, 0xabc, &frame(4, 10)).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Some(s) = actor.latest_policy().unwrap() {
            assert_eq!(s.header.version, 4);
            break;
        }
        assert!(Instant::now() < deadline);
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn corrupted_snapshot_is_refused(kind: TransportKind) {
    let fx = fixture(kind);
    let mut learner = connect_learner(&fx.cfg).unwrap();
    let mut actor = connect_actor(&learner.actor_config(), 0).unwrap();
    let bytes = frame(5, 4096);
    let mut header = PolicySnapshotHeader::for_bytes(1, 7, &bytes);
    header.checksum ^= 1;
    learner.publish_policy_raw(&header, &bytes).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let err = loop {
        learner.poll(&mut |_| {}).unwrap();
        match actor.latest_policy() {
            Err(e) => break e,
            Ok(None) => {}
            Ok(Some(s)) => panic!("corrupt snapshot v{} accepted", s.header.version),
        }
        assert!(Instant::now() < deadline, "corrupt snapshot never arrived");
        std::thread::sleep(Duration::from_millis(5));
    };
    assert!(
        matches!(
            err,
            TransportError::Schema(SchemaError::ChecksumMismatch { version: 1, .. })
        ),
        "{err}"
    );
    let good = learner.publish_policy(2, 7, &bytes).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Some(s) = actor.latest_policy().unwrap() {
            assert_eq!(s.header, good);
            assert_eq!(s.bytes, bytes);
            break;
        }
        assert!(Instant::now() < deadline);
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn schema_mismatch_in_hello_is_refused(kind: TransportKind) {
    let fx = fixture(kind);
    let mut learner = connect_learner(&fx.cfg).unwrap();
    let mut actor = connect_actor(&learner.actor_config(), 3).unwrap();
    let foreign = Hello {
        layout_version: LAYOUT_VERSION + 1,
        ..Hello::new(Role::Actor, 3, 1)
    };
    let expected = format!(
        "schema mismatch: learner has layout v{LAYOUT_VERSION}, actor has layout v{}",
        LAYOUT_VERSION + 1
    );
    // HTTP answers the sender at once; iceoryx2 has no reply path, the learner reports it.
    if let Err(e) = actor.send_hello(&foreign) {
        assert!(
            e.to_string().contains(&format!("v{}", LAYOUT_VERSION + 1)),
            "{e}"
        );
    }
    let mut ev = Vec::new();
    pump_until(learner.as_mut(), &mut ev, |e| {
        e.iter()
            .any(|x| matches!(x, OwnedLearnerEvent::HelloRefused { .. }))
    });
    let msg = ev
        .iter()
        .find_map(|x| match x {
            OwnedLearnerEvent::HelloRefused { error, .. } => Some(error.to_string()),
            _ => None,
        })
        .unwrap();
    assert_eq!(msg, expected);
    // The actor's own, matching hello was accepted.
    assert_eq!(count_hellos(&ev), 1);
}

/// Every plane refuses a peer without the run's secret: HTTP and Zenoh at the connection,
/// iceoryx2 at the hello (its proof's digest is wrong), while an actor with it joins.
fn actor_without_the_secret_is_refused(kind: TransportKind) {
    let mut fx = fixture(kind);
    fx.cfg.secret = Some("the-run-secret".into());
    let mut learner = connect_learner(&fx.cfg).unwrap();
    let mut forged = learner.actor_config();
    forged.secret = Some("a-guess".into());
    let refused_at_connect = match connect_actor(&forged, 1) {
        Err(e) => {
            assert_ne!(kind, TransportKind::Iceoryx2, "{e}");
            true
        }
        Ok(_forger) => {
            let mut ev = Vec::new();
            pump_until(learner.as_mut(), &mut ev, |e| {
                e.iter()
                    .any(|x| matches!(x, OwnedLearnerEvent::HelloRefused { .. }))
            });
            let why = ev.iter().find_map(|x| match x {
                OwnedLearnerEvent::HelloRefused { error, .. } => Some(error.to_string()),
                _ => None,
            });
            assert!(why.unwrap().contains("did not prove this run's secret"));
            assert_eq!(count_hellos(&ev), 0);
            false
        }
    };
    assert_eq!(refused_at_connect, kind != TransportKind::Iceoryx2);
    let _honest = connect_actor(&learner.actor_config(), 2).unwrap();
    let mut ev = Vec::new();
    pump_until(learner.as_mut(), &mut ev, |e| count_hellos(e) == 1);
    assert!(
        matches!(&ev[..], [OwnedLearnerEvent::Hello(h)] if h.actor_id == 2),
        "{ev:?}"
    );
}

fn isolated_runs_never_meet(kind: TransportKind) {
    let fa = fixture(kind);
    let fb = fixture(kind);
    let mut la = connect_learner(&fa.cfg).unwrap();
    let mut lb = connect_learner(&fb.cfg).unwrap();
    let mut aa = connect_actor(&la.actor_config(), 0).unwrap();
    let mut ab = connect_actor(&lb.actor_config(), 0).unwrap();
    let (mut eva, mut evb) = (Vec::new(), Vec::new());
    pump_until(la.as_mut(), &mut eva, |e| count_hellos(e) == 1);
    pump_until(lb.as_mut(), &mut evb, |e| count_hellos(e) == 1);
    la.send_task(0, &task(1)).unwrap();
    la.publish_policy(5, 1, &[1, 2, 3]).unwrap();
    la.publish_control(ControlCommand::Pause).unwrap();
    let mine = TurnRecordHeader {
        actor_id: 0,
        ..turn(1, 0, 8, 8)
    };
    aa.send_turn(&mine, &frame(0, 192)).unwrap();
    pump_until(la.as_mut(), &mut eva, |e| {
        e.iter()
            .any(|x| matches!(x, OwnedLearnerEvent::Turn { .. }))
    });
    assert_eq!(aa.recv_task(Duration::from_secs(5)).unwrap(), Some(task(1)));
    for _ in 0..20 {
        lb.poll_timeout(Duration::from_millis(5), &mut |e| {
            evb.push(e.to_owned_event())
        })
        .unwrap();
    }
    assert_eq!(evb.len(), 1, "run b saw run a's traffic: {evb:?}");
    assert_eq!(ab.recv_task(Duration::from_millis(100)).unwrap(), None);
    assert_eq!(ab.latest_policy().unwrap(), None);
    assert_eq!(ab.try_recv_control().unwrap(), None);
}

fn control_reaches_every_actor_once(kind: TransportKind) {
    let fx = fixture(kind);
    let mut learner = connect_learner(&fx.cfg).unwrap();
    let mut a0 = connect_actor(&learner.actor_config(), 0).unwrap();
    let mut a1 = connect_actor(&learner.actor_config(), 1).unwrap();
    let mut ev = Vec::new();
    pump_until(learner.as_mut(), &mut ev, |e| count_hellos(e) == 2);
    learner.publish_control(ControlCommand::Pause).unwrap();
    learner.publish_control(ControlCommand::Shutdown).unwrap();
    for a in [&mut a0, &mut a1] {
        let mut got = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(10);
        while got.len() < 2 {
            learner.poll(&mut |_| {}).unwrap();
            if let Some(c) = a.try_recv_control().unwrap() {
                got.push(c.command().unwrap());
            }
            assert!(Instant::now() < deadline);
        }
        assert_eq!(got, [ControlCommand::Pause, ControlCommand::Shutdown]);
        assert_eq!(a.try_recv_control().unwrap(), None);
    }
}

fn shm_files(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

fn no_stale_shared_memory_after_drop(kind: TransportKind) {
    let fx = fixture(kind);
    {
        let mut learner = connect_learner(&fx.cfg).unwrap();
        let mut actor = connect_actor(&learner.actor_config(), 0).unwrap();
        let mut ev = Vec::new();
        pump_until(learner.as_mut(), &mut ev, |e| count_hellos(e) == 1);
        learner.send_task(0, &task(1)).unwrap();
        learner.publish_policy(1, 1, &[0; 1000]).unwrap();
        let mine = TurnRecordHeader {
            actor_id: 0,
            ..turn(1, 0, 64, 64)
        };
        actor.send_turn(&mine, &frame(0, 64 * 64 * 3)).unwrap();
        pump_until(learner.as_mut(), &mut ev, |e| e.len() == 2);
        if kind == TransportKind::Iceoryx2 {
            assert!(
                !shm_files(&fx.cfg.iox_prefix).is_empty(),
                "expected live segments"
            );
        }
    }
    // Every file of the run is this user's only, iceoryx2's world-writable management file
    // included (the transport narrows it).
    if kind == TransportKind::Iceoryx2 {
        use std::os::unix::fs::PermissionsExt;
        for name in shm_files(&fx.cfg.iox_prefix) {
            let mode = std::fs::metadata(format!("/dev/shm/{name}"))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o077, 0, "{name} has mode {:o}", mode & 0o777);
        }
    }
    // iceoryx2 keeps one 16-byte `global_mgmt` file per prefix on purpose.
    let left: Vec<String> = shm_files(&fx.cfg.iox_prefix)
        .into_iter()
        .filter(|n| !n.contains("global_mgmt"))
        .collect();
    assert!(left.is_empty(), "stale shared memory left behind: {left:?}");
    let report = transport::cleanup_stale(&fx.cfg).unwrap();
    assert_eq!(
        report,
        transport::CleanupReport::default(),
        "no dead nodes expected"
    );
}

/// An episode's end is never handed on before its turns. Actors publish an episode's turn
/// records and then its end, but the two travel on separate streams with no order between
/// them, so the learner side must keep it: two actors stream short episodes flat out while the
/// learner polls, and every end must find all of its episode's turns already delivered.
fn episode_ends_never_overtake_their_turns(kind: TransportKind) {
    let fx = fixture(kind);
    let mut learner = connect_learner(&fx.cfg).unwrap();
    let (episodes, turns): (u64, u32) = match kind {
        TransportKind::Iceoryx2 => (1500, 3),
        TransportKind::Http => (100, 3),
        TransportKind::Zenoh => (1000, 3),
    };
    let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
    let done_rx = std::sync::Arc::new(std::sync::Mutex::new(done_rx));
    let actors: Vec<_> = (0..2u32)
        .map(|a| {
            let (acfg, done_rx) = (learner.actor_config(), done_rx.clone());
            std::thread::spawn(move || {
                let mut actor = connect_actor(&acfg, a).unwrap();
                for e in 0..episodes {
                    let id = u64::from(a) * 1_000_000 + e;
                    for i in 0..turns {
                        let t = TurnRecordHeader {
                            actor_id: a,
                            ..turn(id, i, 4, 4)
                        };
                        actor.send_turn(&t, &frame(id, 48)).unwrap();
                    }
                    let end = EpisodeEnd {
                        actor_id: a,
                        ..episode_end(id)
                    };
                    actor.send_episode_end(&end).unwrap();
                }
                // Keep the ports (and the samples they own) until the learner has drained them.
                let _ = done_rx.lock().unwrap().recv();
            })
        })
        .collect();
    let mut delivered: std::collections::HashMap<u64, u32> = Default::default();
    let (mut ends, mut early) = (0, Vec::new());
    let deadline = Instant::now() + Duration::from_secs(60);
    while ends < 2 * episodes {
        assert!(
            Instant::now() < deadline,
            "timed out after {ends} episode ends"
        );
        learner
            .poll_timeout(Duration::from_millis(10), &mut |e| match e {
                transport::LearnerEvent::Turn(t) => {
                    *delivered.entry(t.header.task_id).or_default() += 1;
                }
                transport::LearnerEvent::EpisodeEnd(end) => {
                    ends += 1;
                    let got = delivered.get(&end.task_id).copied().unwrap_or(0);
                    if got != turns {
                        early.push((end.task_id, got));
                    }
                }
                _ => {}
            })
            .unwrap();
    }
    for _ in &actors {
        done_tx.send(()).unwrap();
    }
    for a in actors {
        a.join().unwrap();
    }
    assert!(
        early.is_empty(),
        "{} of {ends} episode ends came before all {turns} of their turns (task, turns seen): {:?}",
        early.len(),
        &early[..early.len().min(10)]
    );
}

/// HTTP: an actor's requests carry the session its hello was given, so a process holding the
/// run secret cannot send records in another actor's name; a restarted actor's hello takes
/// its id over.
#[test]
fn http_records_in_another_actors_name_are_refused() {
    let mut fx = fixture(TransportKind::Http);
    fx.cfg.secret = Some("the-run-secret".into());
    let mut learner = connect_learner(&fx.cfg).unwrap();
    let mut a0 = connect_actor(&learner.actor_config(), 0).unwrap();
    let mut a1 = connect_actor(&learner.actor_config(), 1).unwrap();
    let mut ev = Vec::new();
    pump_until(learner.as_mut(), &mut ev, |e| count_hellos(e) == 2);
    let as_0 = TurnRecordHeader {
        actor_id: 0,
        ..turn(1, 0, 4, 4)
    };
    let e = a1.send_turn(&as_0, &frame(1, 48)).unwrap_err();
    assert!(e.to_string().contains("not actor 0's session"), "{e}");
    let e = a1
        .send_episode_end(&EpisodeEnd {
            actor_id: 0,
            ..episode_end(1)
        })
        .unwrap_err();
    assert!(e.to_string().contains("403"), "{e}");
    a0.send_turn(&as_0, &frame(1, 48)).unwrap();
    pump_until(learner.as_mut(), &mut ev, |e| {
        e.iter()
            .any(|x| matches!(x, OwnedLearnerEvent::Turn { .. }))
    });
    let turns: Vec<_> = (ev.iter())
        .filter_map(|x| match x {
            OwnedLearnerEvent::Turn { header, .. } => Some(header.actor_id),
            _ => None,
        })
        .collect();
    assert_eq!(turns, vec![0], "only actor 0's own turn arrived");
    // A hello in actor 0's name from a process holding the run secret but not 0's session: its
    // session is live, so the takeover is refused, and actor 0 goes on as before.
    let cfg = learner.actor_config();
    let poser = ureq::post(&format!("http://{}/hello", cfg.http_addr))
        .set(
            "Authorization",
            &format!("Bearer {}", cfg.secret.as_deref().unwrap()),
        )
        .send_json(cfg.hello(Role::Actor, 0));
    match poser {
        Err(ureq::Error::Status(423, resp)) => {
            let msg = resp.into_string().unwrap();
            assert!(msg.contains("actor 0's session is live"), "{msg}");
        }
        other => panic!("a takeover of a live session: {other:?}"),
    }
    a0.send_turn(&as_0, &frame(2, 48)).unwrap();
    // Actor 0 restarted: once the old process has been silent for the session's window, the
    // new process's hello (retried until then) takes the id, and the old session ends.
    let t0 = Instant::now();
    let mut again = connect_actor(&learner.actor_config(), 0).unwrap();
    assert!(t0.elapsed() >= transport::SESSION_LIVE - Duration::from_millis(500));
    again.send_turn(&as_0, &frame(3, 48)).unwrap();
    assert!(a0.send_turn(&as_0, &frame(4, 48)).is_err());
}

macro_rules! conformance {
    ($($test:ident),* $(,)?) => {
        mod iceoryx2 {
            $(#[test] fn $test() { super::$test(transport::TransportKind::Iceoryx2) })*
        }
        mod http {
            $(#[test] fn $test() { super::$test(transport::TransportKind::Http) })*
        }
        mod zenoh {
            $(#[test] fn $test() { super::$test(transport::TransportKind::Zenoh) })*
        }
    };
}

conformance!(
    tasks_reach_one_actor_exactly_once,
    turns_and_episode_ends_round_trip,
    episode_ends_never_overtake_their_turns,
    late_joiner_gets_newest_snapshot_only,
    corrupted_snapshot_is_refused,
    schema_mismatch_in_hello_is_refused,
    actor_without_the_secret_is_refused,
    isolated_runs_never_meet,
    control_reaches_every_actor_once,
    no_stale_shared_memory_after_drop,
);
