//! Actors on "other machines": a run with 2 local iceoryx2 actors and actors that join over
//! Zenoh on 127.0.0.1 (`actor --connect`), one of them killed mid-run and another joining in
//! its place. Every episode still counts once with the metrics of running it in-process, the
//! remote actors did part of the work, and an actor with a wrong secret never joins.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use e2e_tests::{COLLECT_50, Sandbox, bin_dir, check_fifty, text};

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

/// `launch` of `cfg` in the background, once its learner is up, with the run id it logged.
fn launch_until_learner_up(sb: &Sandbox, cfg: &std::path::Path) -> (Child, String) {
    let launch = sb.spawn_launch(cfg, &[]);
    let deadline = Instant::now() + Duration::from_secs(120);
    let id = loop {
        if let Some(id) = run_id(sb) {
            break id;
        }
        assert!(Instant::now() < deadline, "the learner never came up");
        std::thread::sleep(Duration::from_millis(20));
    };
    (launch, id)
}

/// The run id the learner logged once it was up.
fn run_id(sb: &Sandbox) -> Option<String> {
    let log = std::fs::read_to_string(sb.path("run/logs/learner.log")).ok()?;
    let line = log.lines().find(|l| l.contains("learner up"))?;
    let rest = line.split("run=").nth(1)?;
    Some(rest.split_whitespace().next()?.to_owned())
}

/// A remote actor joining the run at `endpoint` with the secret in `secret_file`.
fn remote_actor(sb: &Sandbox, endpoint: &str, run: &str, secret_file: &str, n: u32) -> Child {
    let dir = sb.path(&format!("remote-{n}"));
    std::fs::create_dir_all(&dir).unwrap();
    let log = std::fs::File::create(dir.join("actor.log")).unwrap();
    Command::new(bin_dir().join("actor"))
        .current_dir(sb.dir.path())
        .args(["--connect", endpoint, "--run-id", run])
        .arg("--config")
        .arg(sb.path("run/config.toml"))
        .arg("--run-dir")
        .arg(&dir)
        .arg("--secret-file")
        .arg(secret_file)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap()
}

fn remote_log(sb: &Sandbox, n: u32) -> String {
    std::fs::read_to_string(sb.path(&format!("remote-{n}/actor.log"))).unwrap_or_default()
}

#[test]
fn remote_actors_join_over_zenoh_and_a_killed_one_is_replaced() {
    let sb = Sandbox::new("remote");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let body = COLLECT_50.replace("[run]\n", "[run]\nheartbeat_timeout_s = 1.0\n");
    let cfg = sb.run_config(&format!(
        "{body}[actor]\nturn_delay_ms = 15\n[remote]\nlisten = \"{endpoint}\"\nmax_actors = 2\n"
    ));
    let (launch, run) = launch_until_learner_up(&sb, &cfg);
    let secret = sb.path("run/secret").display().to_string();
    std::fs::write(sb.path("wrong-secret"), "0".repeat(64)).unwrap();
    let wrong = sb.path("wrong-secret").display().to_string();

    let mut intruder = remote_actor(&sb, &endpoint, &run, &wrong, 9);
    let mut victim = remote_actor(&sb, &endpoint, &run, &secret, 0);
    let mut other = remote_actor(&sb, &endpoint, &run, &secret, 1);
    // Kill the first remote actor once it has ended an episode.
    let deadline = Instant::now() + Duration::from_secs(60);
    while !sb
        .episodes()
        .iter()
        .any(|e| e["actor_id"].as_u64() >= Some(2))
    {
        assert!(
            Instant::now() < deadline,
            "no remote actor ended an episode:\n{}\n{}",
            remote_log(&sb, 0),
            remote_log(&sb, 1)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    victim.kill().unwrap();
    victim.wait().unwrap();
    let mut replacement = remote_actor(&sb, &endpoint, &run, &secret, 2);

    let out = launch.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    check_fifty(&sb);
    let eps = sb.episodes();
    let remote = eps
        .iter()
        .filter(|e| e["actor_id"].as_u64() >= Some(2))
        .count();
    assert!(remote >= 2, "remote actors ended {remote} of 50 episodes");
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(sb.path("run/collect_summary.json")).unwrap(),
    )
    .unwrap();
    let host = summary["actors"]["2"]["host"]
        .as_str()
        .unwrap_or_default()
        .to_owned();
    assert!(
        !host.is_empty() && host != "local" && summary["actors"]["0"]["host"] == "local",
        "collect_summary.json names the remote actors' host: {summary}"
    );
    let learner_log = std::fs::read_to_string(sb.path("run/logs/learner.log")).unwrap();
    assert!(
        learner_log.contains("Invalid password") && learner_log.contains("actor left"),
        "the learner logs the refused link and the killed actor's leaving:\n{learner_log}"
    );
    for (n, child) in [(1, &mut other), (2, &mut replacement)] {
        let st = child.wait().unwrap();
        assert!(st.success(), "remote actor {n}:\n{}", remote_log(&sb, n));
    }
    // The intruder never got in: it never logged being up, and it is refused or still trying.
    let _ = intruder.kill();
    intruder.wait().unwrap();
    let log = remote_log(&sb, 9);
    assert!(
        !log.contains("actor up"),
        "an actor with a wrong secret joined:\n{log}"
    );
    assert!(
        sb.stale_shm().is_empty(),
        "stale shared memory: {:?}",
        sb.stale_shm()
    );
}

/// A remote actor stopped for longer than Zenoh's lease (1 s here, from `[remote]
/// zenoh_config`) loses its link: the learner sees it leave and re-issues its tasks; once
/// continued it notices, joins again and takes new work; every episode counts once.
#[test]
fn a_remote_actor_whose_link_was_cut_joins_again() {
    let sb = Sandbox::new("relink");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let zenoh = sb.path("zenoh.json5");
    std::fs::write(&zenoh, "{ transport: { link: { tx: { lease: 1000 } } } }").unwrap();
    let body = COLLECT_50
        .replace("[run]\n", "[run]\nheartbeat_timeout_s = 1.0\n")
        .replace("episodes = 50", "episodes = 144");
    let cfg = sb.run_config(&format!(
        "{body}[actor]\nturn_delay_ms = 30\n[remote]\nlisten = \"{endpoint}\"\nmax_actors = 2\nzenoh_config = {:?}\n",
        zenoh.display().to_string()
    ));
    let (launch, run) = launch_until_learner_up(&sb, &cfg);
    let secret = sb.path("run/secret").display().to_string();
    let mut remote = remote_actor(&sb, &endpoint, &run, &secret, 0);
    let deadline = Instant::now() + Duration::from_secs(60);
    while !sb
        .episodes()
        .iter()
        .any(|e| e["actor_id"].as_u64() == Some(2))
    {
        assert!(
            Instant::now() < deadline,
            "the remote actor ended no episode:\n{}",
            remote_log(&sb, 0)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    e2e_tests::signal(remote.id(), "-STOP");
    std::thread::sleep(Duration::from_millis(3000));
    let before = sb.episodes().len();
    e2e_tests::signal(remote.id(), "-CONT");
    let out = launch.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let st = remote.wait().unwrap();
    let log = remote_log(&sb, 0);
    assert!(st.success(), "remote actor:\n{log}");
    let learner_log = std::fs::read_to_string(sb.path("run/logs/learner.log")).unwrap();
    assert!(
        log.contains("joining again") && log.contains("actor joined again"),
        "{log}\nlearner:\n{learner_log}"
    );
    let eps = sb.episodes();
    let tasks: std::collections::BTreeSet<u64> =
        eps.iter().map(|e| e["task_id"].as_u64().unwrap()).collect();
    assert_eq!(eps.len(), 144, "one line per episode");
    assert_eq!(tasks, (1..=144).collect(), "each task exactly once");
    let after = eps[before..]
        .iter()
        .filter(|e| e["actor_id"].as_u64() >= Some(2))
        .count();
    assert!(after > 0, "the rejoined actor ended no episode:\n{log}");
    assert!(learner_log.contains("actor left"), "{learner_log}");
}
