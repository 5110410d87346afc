//! End-to-end tests of the rollout plane: `launch` with 2 real actor processes and the real
//! learner, over iceoryx2 (and HTTP), on a CI-sized dataset.

use std::process::Command;
use std::time::{Duration, Instant};

use e2e_tests::{COLLECT_50, Sandbox, check_fifty, text};
use simcore::datagen::{DatasetConfig, split_files};
use simcore::dataset::EpisodeDataset;

#[test]
fn two_actors_run_fifty_expert_episodes_exactly_once() {
    let sb = Sandbox::new("fifty");
    let out = sb.launch(&sb.run_config(COLLECT_50)).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    check_fifty(&sb);
    assert!(
        sb.stale_shm().is_empty(),
        "stale shared memory: {:?}",
        sb.stale_shm()
    );
    let resolved = std::fs::read_to_string(sb.path("run/config.toml")).unwrap();
    assert!(
        resolved.contains("[collect]"),
        "the resolved config is in the run directory"
    );
}

#[test]
fn the_http_baseline_carries_the_same_run() {
    let sb = Sandbox::new("http");
    let out = sb
        .launch(&sb.run_config(COLLECT_50))
        .args(["--transport", "http"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    check_fifty(&sb);
    // The run's secret, which every request carried: this user's only.
    use std::os::unix::fs::PermissionsExt;
    let secret = std::fs::metadata(sb.path("run/secret")).expect("run/secret");
    assert_eq!(secret.permissions().mode() & 0o777, 0o600);
    assert_eq!(
        std::fs::read_to_string(sb.path("run/secret"))
            .unwrap()
            .len(),
        64
    );
}

#[test]
fn a_killed_actor_is_restarted_and_every_episode_still_counts_once() {
    let sb = Sandbox::new("kill");
    let child = slow_run_under_way(&sb, 8, "", 15);
    let victim = actor_pid(&sb, 0).expect("actor 0's pid in its log");
    e2e_tests::signal(victim, "-9");
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("actor 0 exited") && err.contains("restarting"),
        "{}",
        text(&out)
    );
    check_fifty(&sb);
    assert!(
        sb.stale_shm().is_empty(),
        "stale shared memory: {:?}",
        sb.stale_shm()
    );
}

/// SIGSTOP stalls an actor past the heartbeat timeout: its tasks go to the other actor; after
/// SIGCONT it is heard from again, takes new work, and every episode still counts once.
#[test]
fn a_stalled_actor_gets_work_again_once_it_resumes() {
    stalled_run("stall", &[0], 2000, 15);
}

/// Stopped for 20 s (twenty heartbeat timeouts): its tasks are re-issued, and its process, its
/// wait interrupted by the stop, carries on when continued.
#[test]
fn an_actor_stopped_for_twenty_seconds_keeps_its_process() {
    // Slower turns, so that the other actor is still busy when it resumes.
    stalled_run("stall20", &[1], 20_000, 100);
}

/// Both actors stalled for longer than six heartbeat timeouts (when a run with live but stuck
/// actors would give up): the learner waits (`run.actor_wait_s`) and the run heals.
#[test]
fn a_run_whose_actors_all_stall_heals_when_they_resume() {
    stalled_run("stallall", &[0, 1], 8000, 15);
}

/// The 50-episode collection (heartbeat timeout 1 s) with `victims` stopped for `stall_ms`
/// after a few episodes, then continued: it finishes with every episode once, the learner
/// logged the silence and the return, and each victim ended more episodes after it resumed
/// than the tasks_per_actor (2) it held when it stalled, so it was given new work. A stop
/// interrupts the actor's waits; it never ends its process (no restart).
fn stalled_run(name: &str, victims: &[u32], stall_ms: u64, turn_delay_ms: u64) {
    let sb = Sandbox::new(name);
    let child = slow_run_under_way(&sb, 6, "heartbeat_timeout_s = 1.0\n", turn_delay_ms);
    let pids: Vec<u32> = (victims.iter())
        .map(|&i| actor_pid(&sb, i).expect("the actor's pid in its log"))
        .collect();
    let signal = |sig: &str| {
        for &pid in &pids {
            e2e_tests::signal(pid, sig);
        }
    };
    signal("-STOP");
    std::thread::sleep(Duration::from_millis(stall_ms));
    let during = sb.episodes().len();
    signal("-CONT");
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    check_fifty(&sb);
    assert!(text(&out).contains("restarts 0,"), "{}", text(&out));
    for (&v, &pid) in victims.iter().zip(&pids) {
        assert_eq!(actor_pid(&sb, v), Some(pid), "actor {v} kept its process");
    }
    let log = std::fs::read_to_string(sb.path("run/logs/learner.log")).unwrap();
    assert!(
        log.contains("silent") && log.contains("heard from again"),
        "the learner logs the stall and the return:\n{log}"
    );
    let after: Vec<_> = sb.episodes().into_iter().skip(during).collect();
    for &v in victims {
        let n = (after.iter())
            .filter(|e| e["actor_id"].as_u64() == Some(v as u64))
            .count();
        assert!(n > 2, "actor {v} ended {n} episodes after SIGCONT");
    }
}

/// The 50-episode collection with slow turns (`turn_delay_ms` each, so it is still going when
/// something is killed), `run_keys` added to its `[run]` section, started and waited on until
/// `episodes` episodes have ended.
fn slow_run_under_way(
    sb: &Sandbox,
    episodes: usize,
    run_keys: &str,
    turn_delay_ms: u64,
) -> std::process::Child {
    let body = COLLECT_50.replace("[run]\n", &format!("[run]\n{run_keys}"));
    let cfg = sb.run_config(&format!("{body}[actor]\nturn_delay_ms = {turn_delay_ms}\n"));
    let child = sb.spawn_launch(&cfg, &[]);
    let deadline = Instant::now() + Duration::from_secs(120);
    while sb.episodes().len() < episodes {
        assert!(Instant::now() < deadline, "the run did not start");
        std::thread::sleep(Duration::from_millis(20));
    }
    child
}

/// The pid actor `i` logged when it came up (the newest one).
fn actor_pid(sb: &Sandbox, i: u32) -> Option<u32> {
    let log = std::fs::read_to_string(sb.path(&format!("run/logs/actor-{i}.log"))).ok()?;
    let line = log.lines().rev().find(|l| l.contains("actor up"))?;
    let digits: String = line
        .rsplit("pid")
        .next()?
        .chars()
        .filter(|c| c.is_ascii_digit())
        .collect();
    digits.parse().ok()
}

#[test]
fn a_learner_with_another_schema_version_is_refused_naming_both() {
    let sb = Sandbox::new("schema");
    let out = sb
        .launch(&sb.run_config(COLLECT_50))
        .args(["--learner-layout-version", "999"])
        .output()
        .unwrap();
    assert!(!out.status.success(), "{}", text(&out));
    let all = text(&out);
    let v = shm_version();
    assert!(
        all.contains("v999") && all.contains(&format!("v{v}")),
        "the message names both versions: {all}"
    );
    assert!(
        sb.stale_shm().is_empty(),
        "stale shared memory: {:?}",
        sb.stale_shm()
    );
}

fn shm_version() -> u32 {
    // The actor's layout version as it reports it (the real one): read it from a normal hello
    // would need the crate; the schema's version is 1 until it changes.
    let src =
        std::fs::read_to_string(e2e_tests::workspace().join("shm-schema/src/layout.rs")).unwrap();
    let line = src
        .lines()
        .find(|l| l.starts_with("pub const LAYOUT_VERSION"))
        .unwrap();
    line.split('=')
        .nth(1)
        .unwrap()
        .trim()
        .trim_end_matches(';')
        .parse()
        .unwrap()
}

#[test]
fn a_task_with_a_missing_scene_or_episode_fails_alone_with_its_reason_logged() {
    let sb = Sandbox::new("badtask");
    // Generate the dataset, then break two episodes: one names a missing scene, one loses its
    // ground truth. The launcher reuses the files (same config).
    let dcfg = DatasetConfig::load(&sb.path("dataset.toml")).unwrap();
    simcore::datagen::generate(&dcfg, false, &|_, _| {}).unwrap();
    let (ep_path, gt_path) = split_files(&dcfg.out_dir, "train");
    let mut ds = EpisodeDataset::read(&ep_path).unwrap();
    ds.episodes[2].scene_id = "missing/nowhere.glb".into();
    ds.write(&ep_path).unwrap();
    let mut gt = simcore::dataset::read_gt(&gt_path).unwrap();
    gt.remove(&ds.episodes[5].episode_id);
    simcore::dataset::write_gt(&gt_path, &gt).unwrap();
    let body = "[run]\nname = \"bad\"\nactors = 2\n[collect]\npolicy = \"expert\"\nsplit = \"train\"\nepisodes = 12\n";
    let out = sb.launch(&sb.run_config(body)).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let eps = sb.episodes();
    assert_eq!(eps.len(), 12);
    let errors: Vec<_> = eps.iter().filter(|e| e["status"] == "error").collect();
    assert_eq!(errors.len(), 2, "{errors:?}");
    let log = std::fs::read_to_string(sb.path("run/logs/learner.log")).unwrap();
    assert!(
        log.contains("missing/nowhere.glb"),
        "the reason reaches the learner's log:\n{log}"
    );
    assert!(log.contains("has no ground truth"), "{log}");
    assert_eq!(
        eps.iter().filter(|e| e["status"] == "success").count(),
        10,
        "the actors kept serving"
    );
}

/// `launch --set` changes the run (here 8 episodes instead of 50 and another seed), the run
/// directory's config records it, and a bad value is refused naming the key and the override.
#[test]
fn set_overrides_reach_the_run_and_its_recorded_config() {
    let sb = Sandbox::new("setcfg");
    let cfg = sb.run_config(COLLECT_50);
    let out = (sb.launch(&cfg))
        .args(["--set", "collect.episodes=8", "--set", "run.seed=5"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(sb.episodes().len(), 8, "collect.episodes=8 ran 8 episodes");
    let resolved = std::fs::read_to_string(sb.path("run/config.toml")).unwrap();
    assert!(resolved.contains("seed = 5"), "{resolved}");
    let bad = Sandbox::new("setbad");
    let out = (bad.launch(&bad.run_config(COLLECT_50)))
        .args(["--set", "run.actors=0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("run.actors") && err.contains("--set run.actors"),
        "{err}"
    );
}

#[test]
fn a_malformed_config_is_refused_with_every_problem() {
    let sb = Sandbox::new("badcfg");
    let cfg = sb.run_config("[run]\nactors = 0\nname = \"no spaces\"\n[actor]\nmax_chunk = 7\n[collect]\nsplit = \"nope\"\n");
    let out = sb.launch(&cfg).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    for field in ["run.actors", "run.name", "actor.max_chunk", "collect.split"] {
        assert!(err.contains(field), "{field} missing from: {err}");
    }
    assert!(!sb.path("run").exists(), "nothing was started");
}

#[test]
fn a_learner_killed_by_a_signal_is_named_by_launch() {
    let sb = Sandbox::new("abrt");
    let child = slow_run_under_way(&sb, 4, "", 15);
    let learner = e2e_tests::learner_pid(child.id()).expect("the learner process");
    e2e_tests::signal(learner, "-ABRT");
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success(), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("learner killed by SIGABRT"), "{}", text(&out));
    assert!(sb.stale_shm().is_empty(), "{:?}", sb.stale_shm());
}

#[test]
fn a_fresh_run_refuses_a_directory_that_holds_a_run() {
    let sb = Sandbox::new("reuse");
    std::fs::create_dir_all(sb.path("run")).unwrap();
    std::fs::write(sb.path("run/il_log.jsonl"), "{}\n").unwrap();
    let out = sb.launch(&sb.run_config(COLLECT_50)).output().unwrap();
    assert!(!out.status.success(), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("exists and holds files") && err.contains("--resume"),
        "{}",
        text(&out)
    );
    assert_eq!(
        std::fs::read_to_string(sb.path("run/il_log.jsonl")).unwrap(),
        "{}\n",
        "nothing of the old run is touched"
    );
}

/// The HTTP learner under a flood: twelve clients without the run secret hammer it (plain
/// requests, forged episode ends, oversized bodies) for the whole run; each gets 401 or 413
/// at once, the run's actors keep being served, and every episode counts once.
#[test]
fn a_flood_of_unauthenticated_http_requests_does_not_fail_the_run() {
    use std::io::{Read, Write};
    let sb = Sandbox::new("flood");
    let cfg = sb.run_config(&format!("{COLLECT_50}[actor]\nturn_delay_ms = 10\n"));
    let child = sb.spawn_launch(&cfg, &["--transport", "http"]);
    // The learner's address, from its command line.
    let deadline = Instant::now() + Duration::from_secs(120);
    let addr = loop {
        let found = e2e_tests::learner_pid(child.id()).and_then(|pid| {
            let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
            let args: Vec<String> = cmd
                .split(|&b| b == 0)
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect();
            let i = args.iter().position(|a| a == "--http-addr")?;
            args.get(i + 1).cloned()
        });
        if let Some(a) = found {
            break a;
        }
        assert!(Instant::now() < deadline, "no learner");
        std::thread::sleep(Duration::from_millis(10));
    };
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let statuses = std::sync::Arc::new(std::sync::Mutex::new(std::collections::BTreeMap::new()));
    let flood: Vec<_> = (0..12)
        .map(|i| {
            let (addr, stop, statuses) = (addr.clone(), stop.clone(), statuses.clone());
            std::thread::spawn(move || {
                let forged = r#"{"task_id":1,"policy_version":0,"actor_id":0,"status":1}"#;
                let requests = [
                    "GET /tasks/0?wait_ms=5000 HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n"
                        .to_string(),
                    format!("POST /episode-ends HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Length: {}\r\n\r\n{forged}", forged.len()),
                    "POST /turns HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Length: 300000000\r\n\r\n".to_string(),
                ];
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    let Ok(mut s) = std::net::TcpStream::connect(&addr) else {
                        continue;
                    };
                    let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
                    let _ = s.write_all(requests[i % 3].as_bytes());
                    let mut reply = String::new();
                    let _ = s.read_to_string(&mut reply);
                    let code = reply.split_whitespace().nth(1).unwrap_or("none").to_string();
                    *statuses.lock().unwrap().entry(code).or_insert(0u64) += 1;
                }
            })
        })
        .collect();
    let out = child.wait_with_output().unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for t in flood {
        t.join().unwrap();
    }
    assert!(out.status.success(), "{}", text(&out));
    check_fifty(&sb);
    let statuses = statuses.lock().unwrap().clone();
    let refused: u64 = ["401", "413"].iter().filter_map(|c| statuses.get(*c)).sum();
    assert!(refused > 100, "the flood was answered: {statuses:?}");
    assert!(
        statuses
            .keys()
            .all(|c| c == "401" || c == "413" || c == "none"),
        "only refusals (or closed connections once the run ended): {statuses:?}"
    );
    eprintln!("flood answers: {statuses:?}");
}

/// Another local user pre-creates a shared-memory file with the run's iceoryx2 prefix: launch
/// refuses at once, naming the file, instead of hanging on it. (Skipped where the test cannot
/// give a file to another user, i.e. when not run as root.)
#[test]
fn a_shared_memory_file_of_another_user_is_refused_by_name() {
    let sb = Sandbox::new("foreignshm");
    let name = format!("{}iox2_global_mgmt", sb.iox_prefix);
    let path = std::path::Path::new("/dev/shm").join(&name);
    std::fs::write(&path, [0u8; 16]).unwrap();
    let given = Command::new("chown").arg("65534").arg(&path).status();
    if !given.is_ok_and(|s| s.success()) {
        let _ = std::fs::remove_file(&path);
        eprintln!(
            "skipped: cannot give {} to another user (not root)",
            path.display()
        );
        return;
    }
    let t0 = Instant::now();
    let out = sb.launch(&sb.run_config(COLLECT_50)).output().unwrap();
    let _ = std::fs::remove_file(&path);
    assert!(!out.status.success(), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&name) && err.contains("another user"),
        "{}",
        text(&out)
    );
    assert!(
        t0.elapsed() < Duration::from_secs(30),
        "refused, not waited on"
    );
}
