//! Joining a learner over Zenoh: the run secret is required (a wrong or missing one never gets
//! an id, and the learner keeps serving), ids are assigned from `zenoh_first_actor` up and
//! freed when an actor's session ends, an actor with another run config is refused, and a
//! learner serving iceoryx2 and Zenoh at once routes each actor's tasks to its own plane.

use std::time::{Duration, Instant};

use shm_schema::{EpisodeRef, PolicyKind, SceneId, TaskAssignment};
use transport::{
    ANY_ACTOR, ActorEndpoint, LearnerEndpoint, MixedLearner, OwnedLearnerEvent, TransportConfig,
    TransportError, TransportKind, connect_actor, connect_learner,
};

/// A test's temporary root; on drop it also removes the `global_mgmt` file iceoryx2 keeps for
/// the test's prefix (never used again).
struct Root {
    dir: tempfile::TempDir,
    prefix: String,
}

impl Root {
    fn path(&self) -> &std::path::Path {
        self.dir.path()
    }
}

impl Drop for Root {
    fn drop(&mut self) {
        for e in std::fs::read_dir("/dev/shm")
            .into_iter()
            .flatten()
            .flatten()
        {
            if e.file_name().to_string_lossy().starts_with(&self.prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

fn config(kind: TransportKind, tag: &str) -> (TransportConfig, Root) {
    let dir = tempfile::tempdir().unwrap();
    let mut c = TransportConfig::new(kind, &format!("zjoin-{tag}-{}", std::process::id()));
    c.iox_prefix = format!("zj{}{tag}_", std::process::id());
    c.iox_root = dir.path().to_path_buf();
    c.max_actors = 4;
    c.zenoh_first_actor = 2;
    c.max_snapshot_bytes = 1 << 20;
    let root = Root {
        dir,
        prefix: c.iox_prefix.clone(),
    };
    (c, root)
}

fn task(id: u64) -> TaskAssignment {
    TaskAssignment {
        task_id: id,
        episode: EpisodeRef {
            split: 0,
            reserved: 0,
            index: id,
            episode_id: SceneId::new(&format!("ep_{id}")).unwrap(),
        },
        group_id: 0,
        seed: id,
        policy_version: 1,
        rollout_index: 0,
        step_budget: 10,
        temperature: 1.0,
        policy_kind: PolicyKind::Random as u32,
        flags: 0,
        expert_mix: 0.0,
    }
}

/// Hellos the learner reports within 10 s, until `n` arrived.
fn hellos(learner: &mut dyn LearnerEndpoint, n: usize) -> Vec<u32> {
    let mut ids = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while ids.len() < n && Instant::now() < deadline {
        learner
            .poll_timeout(Duration::from_millis(10), &mut |e| {
                if let OwnedLearnerEvent::Hello(h) = e.to_owned_event() {
                    ids.push(h.actor_id);
                }
            })
            .unwrap();
    }
    ids
}

fn recv(actor: &mut dyn ActorEndpoint) -> Option<u64> {
    actor
        .recv_task(Duration::from_secs(5))
        .unwrap()
        .map(|t| t.task_id)
}

#[test]
fn joins_need_the_run_secret_and_ids_are_assigned() {
    let (mut cfg, _root) = config(TransportKind::Zenoh, "secret");
    cfg.secret = Some("s3cret".into());
    let mut learner = connect_learner(&cfg).unwrap();
    let acfg = learner.actor_config();
    assert_ne!(
        acfg.zenoh_connect, "tcp/127.0.0.1:0",
        "the bound port is reported"
    );

    for secret in [Some("guess"), None] {
        let mut wrong = acfg.clone();
        wrong.secret = secret.map(str::to_owned);
        let err = connect_actor(&wrong, ANY_ACTOR)
            .err()
            .unwrap_or_else(|| panic!("secret {secret:?} was let in"));
        assert!(
            matches!(
                err,
                TransportError::Zenoh { .. } | TransportError::Refused(_)
            ),
            "{err}"
        );
    }

    let mut a = connect_actor(&acfg, ANY_ACTOR).unwrap();
    let mut b = connect_actor(&acfg, ANY_ACTOR).unwrap();
    assert_eq!(
        (a.actor_id(), b.actor_id()),
        (2, 3),
        "ids from zenoh_first_actor up"
    );
    let err = connect_actor(&acfg, ANY_ACTOR)
        .err()
        .expect("no id is left");
    assert!(err.to_string().contains("taken"), "{err}");
    assert_eq!(hellos(learner.as_mut(), 2), [2, 3]);

    learner.send_task(3, &task(7)).unwrap();
    assert_eq!(recv(b.as_mut()), Some(7));
    assert_eq!(
        a.try_recv_task().unwrap(),
        None,
        "a task reaches its actor only"
    );

    // An actor whose session ends frees its id for the next one.
    drop(b);
    let deadline = Instant::now() + Duration::from_secs(20);
    let c = loop {
        match connect_actor(&acfg, ANY_ACTOR) {
            Ok(c) => break c,
            Err(e) if Instant::now() < deadline => {
                assert!(e.to_string().contains("taken"), "{e}");
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => panic!("id 3 never freed: {e}"),
        }
    };
    assert_eq!(c.actor_id(), 3);
}

#[test]
fn an_actor_with_another_run_config_is_refused() {
    let (mut cfg, _root) = config(TransportKind::Zenoh, "digest");
    cfg.run_digest = 0x1234;
    let learner = connect_learner(&cfg).unwrap();
    let mut other = learner.actor_config();
    other.run_digest = 0x9999;
    let err = connect_actor(&other, ANY_ACTOR).err().expect("refused");
    assert!(
        matches!(&err, TransportError::Refused(m) if m.contains("run config differs")),
        "{err}"
    );
}

#[test]
fn a_mixed_learner_serves_iceoryx2_and_zenoh_actors_at_once() {
    let (cfg, _root) = config(TransportKind::Iceoryx2, "mixed");
    let mut learner = MixedLearner::new(&cfg).unwrap();
    let acfg = learner.actor_config();
    let mut local = connect_actor(&acfg, 0).unwrap();
    let mut zcfg = acfg.clone();
    zcfg.kind = TransportKind::Zenoh;
    let mut remote = connect_actor(&zcfg, ANY_ACTOR).unwrap();
    assert_eq!(remote.actor_id(), 2);
    let mut ids = hellos(&mut learner, 2);
    ids.sort();
    assert_eq!(ids, [0, 2]);
    learner.send_task(0, &task(1)).unwrap();
    learner.send_task(2, &task(2)).unwrap();
    assert_eq!(recv(local.as_mut()), Some(1));
    assert_eq!(recv(remote.as_mut()), Some(2));
    // One snapshot reaches both planes.
    learner.publish_policy(5, 1, &[1, 2, 3]).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let (mut got_local, mut got_remote) = (None, None);
    while (got_local.is_none() || got_remote.is_none()) && Instant::now() < deadline {
        learner.poll(&mut |_| {}).unwrap();
        got_local = got_local.or(local.latest_policy().unwrap().map(|s| s.header.version));
        got_remote = got_remote.or(remote.latest_policy().unwrap().map(|s| s.header.version));
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!((got_local, got_remote), (Some(5), Some(5)));
}

#[test]
fn trajectories_reach_the_learners_directory_before_their_episode_end() {
    let (mut cfg, root) = config(TransportKind::Zenoh, "traj");
    let dir = root.path().join("trajectories");
    cfg.trajectories_dir = Some(dir.clone());
    let mut learner = connect_learner(&cfg).unwrap();
    let mut actor = connect_actor(&learner.actor_config(), ANY_ACTOR).unwrap();
    let id = actor.actor_id();
    assert!(
        actor
            .send_trajectory("{\"task_id\":5,\"steps\":[]}")
            .unwrap()
    );
    assert!(
        actor.send_trajectory("not json").unwrap(),
        "sent, then dropped by the learner"
    );
    let end = shm_schema::EpisodeEnd {
        task_id: 5,
        actor_id: id,
        ..Default::default()
    };
    actor.send_episode_end(&end).unwrap();
    let file = dir.join(format!("actor-{id}.jsonl"));
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut seen = None;
    while seen.is_none() && Instant::now() < deadline {
        learner
            .poll_timeout(Duration::from_millis(10), &mut |e| {
                if let OwnedLearnerEvent::EpisodeEnd(_) = e.to_owned_event() {
                    seen = Some(std::fs::read_to_string(&file).unwrap_or_default());
                }
            })
            .unwrap();
    }
    assert_eq!(seen.as_deref(), Some("{\"task_id\":5,\"steps\":[]}\n"));
}

/// Certificates for a TLS test in `dir` (a CA and a server certificate for 127.0.0.1), made by
/// the `openssl` command; `None` (the test says why it skips) where it is missing.
fn test_certificates(dir: &std::path::Path) -> Option<std::path::PathBuf> {
    let run = |args: &[&str]| {
        std::process::Command::new("openssl")
            .args(args)
            .current_dir(dir)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    std::fs::write(dir.join("ext.cnf"), "subjectAltName=IP:127.0.0.1\n").unwrap();
    let ok = run(&[
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=test-ca",
    ]) && run(&[
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "server.key",
        "-out",
        "server.csr",
        "-subj",
        "/CN=learner",
    ]) && run(&[
        "x509",
        "-req",
        "-in",
        "server.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "server.pem",
        "-days",
        "2",
        "-extfile",
        "ext.cnf",
    ]);
    if !ok {
        eprintln!("skipped: the openssl command is missing or failed, so no test certificates");
        return None;
    }
    let p = |f: &str| dir.join(f).display().to_string();
    let config = dir.join("zenoh.json5");
    std::fs::write(
        &config,
        format!(
            "{{ transport: {{ link: {{ tls: {{ root_ca_certificate: {:?}, listen_private_key: {:?}, listen_certificate: {:?} }} }} }} }}",
            p("ca.pem"),
            p("server.key"),
            p("server.pem")
        ),
    )
    .unwrap();
    Some(config)
}

#[test]
fn actors_join_over_tls_with_a_zenoh_config_file() {
    let (mut cfg, root) = config(TransportKind::Zenoh, "tls");
    let Some(zenoh_config) = test_certificates(root.path()) else {
        return;
    };
    cfg.zenoh_listen = "tls/127.0.0.1:0".into();
    cfg.zenoh_config = Some(zenoh_config);
    cfg.secret = Some("s3cret".into());
    let mut learner = connect_learner(&cfg).unwrap();
    let acfg = learner.actor_config();
    assert!(
        acfg.zenoh_connect.starts_with("tls/127.0.0.1:"),
        "{}",
        acfg.zenoh_connect
    );
    let mut actor = connect_actor(&acfg, ANY_ACTOR).unwrap();
    assert_eq!(hellos(learner.as_mut(), 1), [2]);
    learner.send_task(2, &task(9)).unwrap();
    assert_eq!(recv(actor.as_mut()), Some(9));
    // Plain TCP to the TLS endpoint gets nowhere.
    let mut plain = acfg.clone();
    plain.zenoh_connect = acfg.zenoh_connect.replacen("tls/", "tcp/", 1);
    plain.zenoh_config = None;
    assert!(
        connect_actor(&plain, ANY_ACTOR).is_err(),
        "a plain TCP client joined a TLS learner"
    );
}
