//! bench_transport: measures the transports (iceoryx2, HTTP, Zenoh over TCP loopback) with the same payloads, in one run, and prints the
//! measured figures only.
//!
//! * turn-record throughput: one actor thread sends 64×64×3 RGB turn records as fast as it can,
//!   the learner receives them and reads every frame byte;
//! * round trip: the actor sends a turn record, the learner answers with a task, the actor waits
//!   for it (blocking waits on both sides; iceoryx2 also with both sides spinning);
//! * policy snapshot publish of 1, 10 and 50 MB to 1, 2 and 4 actor threads: the learner's publish
//!   call, and until every actor holds the verified copy.
//!
//! A run removes its shared-memory files when it ends or is interrupted (Ctrl-C, SIGTERM), and
//! those of earlier runs that were killed outright.
//!
//! Usage: `bench_transport [--quick] [--rtt-only | --throughput-only]` (the last two measure
//! iceoryx2 alone, for profiling). Endpoints are not `Send`, so each thread
//! opens its own.

use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use shm_schema::{Pose, TaskAssignment, TurnRecordHeader};
use transport::{
    LearnerEndpoint, LearnerEvent, TransportConfig, TransportError, TransportKind, connect_actor,
    connect_learner,
};

const W: u32 = 64;
const H: u32 = 64;
const FRAME: usize = (W * H * 3) as usize;

type Res<T> = Result<T, TransportError>;

fn base_config(kind: TransportKind, tag: &str) -> TransportConfig {
    let mut cfg = TransportConfig::new(kind, &format!("bench-{}-{tag}", std::process::id()));
    cfg.iox_prefix = format!("bench{}{tag}_", std::process::id());
    cfg.iox_root = std::env::temp_dir().join(format!("avln-bench-{}", std::process::id()));
    cfg.max_actors = 4;
    cfg.max_snapshot_bytes = 1 << 20;
    cfg
}

fn header(i: u32) -> TurnRecordHeader {
    TurnRecordHeader {
        task_id: 1,
        policy_version: 1,
        turn_index: i,
        actor_id: 0,
        pose: Pose {
            x: i as f32,
            y: 0.0,
            z: 1.0,
            yaw: 0.5,
        },
        action_tokens: [1, 2, 3, 4],
        logprobs: [-0.1, -0.2, -0.3, -0.4],
        n_tokens: 4,
        frame_width: W,
        frame_height: H,
        frame_channels: 3,
        steps_before: i,
        flags: 0,
        distance_to_goal: 4.0,
        n_label_tokens: 0,
        label_tokens: [0; 4],
    }
}

/// A rendered-looking frame: smooth gradients plus noise, so PNG neither collapses nor explodes.
fn test_frame() -> Vec<u8> {
    let mut x: u32 = 12345;
    (0..FRAME)
        .map(|i| {
            x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let p = i / 3;
            ((p % 64) as u32 * 2 + (p / 64) as u32 + (x >> 28)) as u8
        })
        .collect()
}

fn wait_hellos(l: &mut dyn LearnerEndpoint, n: usize) -> Res<()> {
    let mut seen = 0;
    let deadline = Instant::now() + Duration::from_secs(20);
    while seen < n {
        l.poll_timeout(Duration::from_millis(10), &mut |e| {
            if matches!(e, LearnerEvent::Hello(_)) {
                seen += 1;
            }
        })?;
        if Instant::now() > deadline {
            return Err(TransportError::Protocol("actors did not say hello".into()));
        }
    }
    Ok(())
}

/// A sum over every byte of `frame`, taken as little-endian u64 words (which vectorises), so the
/// learner reads each record in full as a consumer copying it out would, at memory speed.
fn touch(frame: &[u8]) -> u64 {
    let words = frame.chunks_exact(8);
    let tail: u64 = words.remainder().iter().map(|&b| u64::from(b)).sum();
    words
        .map(|w| u64::from_le_bytes(w.try_into().expect("8-byte chunk")))
        .fold(tail, u64::wrapping_add)
}

/// Returns (records/s, MB/s).
fn throughput(kind: TransportKind, n: u32) -> Res<(f64, f64)> {
    let cfg = base_config(kind, "tp");
    let mut learner = connect_learner(&cfg)?;
    let acfg = learner.actor_config();
    let (go_tx, go_rx) = mpsc::channel::<()>();
    let actor = thread::spawn(move || -> Res<()> {
        let mut a = connect_actor(&acfg, 0)?;
        let frame = test_frame();
        go_rx.recv().ok();
        for i in 0..n {
            a.send_turn(&header(i), &frame)?;
        }
        // Keep the actor's ports alive until the learner has drained them.
        go_rx.recv().ok();
        Ok(())
    });
    wait_hellos(learner.as_mut(), 1)?;
    let mut got = 0u32;
    let mut checksum = 0u64;
    let t0 = Instant::now();
    go_tx.send(()).ok();
    while got < n {
        learner.poll_timeout(Duration::from_millis(100), &mut |e| {
            if let LearnerEvent::Turn(t) = e {
                got += 1;
                checksum = checksum.wrapping_add(touch(t.frame));
            }
        })?;
    }
    let secs = t0.elapsed().as_secs_f64();
    go_tx.send(()).ok();
    actor
        .join()
        .map_err(|_| TransportError::Protocol("actor thread panicked".into()))??;
    std::hint::black_box(checksum);
    let bytes = n as f64 * (FRAME + std::mem::size_of::<TurnRecordHeader>()) as f64;
    Ok((n as f64 / secs, bytes / secs / 1e6))
}

/// Round trip turn → task; returns sorted latencies in µs.
/// `spin`: both sides busy-poll; otherwise they use the transport's waits, which poll for
/// `spin_wait` before blocking.
fn round_trip(kind: TransportKind, n: u32, spin: bool, spin_wait: Duration) -> Res<Vec<f64>> {
    let tag = format!(
        "rt{}{}",
        if spin { "s" } else { "b" },
        spin_wait.as_micros()
    );
    let mut cfg = base_config(kind, &tag);
    cfg.spin_wait = spin_wait;
    let mut learner = connect_learner(&cfg)?;
    let acfg = learner.actor_config();
    // Start only once the learner has seen the hello: turns arriving while it waits for hellos
    // would be dropped by that wait, and the round trip would stall.
    let (go_tx, go_rx) = std::sync::mpsc::channel::<()>();
    let actor = thread::spawn(move || -> Res<Vec<f64>> {
        let mut a = connect_actor(&acfg, 0)?;
        go_rx.recv().ok();
        let frame = test_frame();
        let mut lat = Vec::with_capacity(n as usize);
        for i in 0..n + 100 {
            let t0 = Instant::now();
            a.send_turn(&header(i), &frame)?;
            let task = if spin {
                loop {
                    if let Some(t) = a.try_recv_task()? {
                        break t;
                    }
                }
            } else {
                match a.recv_task(Duration::from_secs(10))? {
                    Some(t) => t,
                    None => return Err(TransportError::Protocol("round trip timed out".into())),
                }
            };
            let dt = t0.elapsed().as_secs_f64() * 1e6;
            if task.task_id != i as u64 {
                return Err(TransportError::Protocol(
                    "round trip answered out of order".into(),
                ));
            }
            if i >= 100 {
                lat.push(dt); // the first 100 are warm-up
            }
        }
        Ok(lat)
    });
    wait_hellos(learner.as_mut(), 1)?;
    go_tx.send(()).ok();
    let mut answered = 0u32;
    while answered < n + 100 {
        if actor.is_finished() {
            break; // it failed; join reports why
        }
        let mut turns = Vec::new();
        let mut on = |e: LearnerEvent<'_>| {
            if let LearnerEvent::Turn(t) = e {
                turns.push(t.header.turn_index);
            }
        };
        if spin {
            learner.poll(&mut on)?;
        } else {
            learner.poll_timeout(Duration::from_millis(100), &mut on)?;
        }
        for i in turns {
            let task = TaskAssignment {
                task_id: i as u64,
                ..TaskAssignment::default()
            };
            learner.send_task(0, &task)?;
            answered += 1;
        }
    }
    let mut lat = actor
        .join()
        .map_err(|_| TransportError::Protocol("actor thread panicked".into()))??;
    lat.sort_by(f64::total_cmp);
    Ok(lat)
}

fn pct(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// Median over `reps` of (publish call ms, until all actors verified ms).
fn snapshot(kind: TransportKind, size: usize, n_actors: u32, reps: u64) -> Res<(f64, f64)> {
    let mut cfg = base_config(kind, &format!("s{size}n{n_actors}"));
    cfg.max_snapshot_bytes = size;
    let mut learner = connect_learner(&cfg)?;
    let acfg = learner.actor_config();
    let (done_tx, done_rx) = mpsc::channel::<(u32, u64)>();
    let actors: Vec<_> = (0..n_actors)
        .map(|id| {
            let (acfg, done_tx) = (acfg.clone(), done_tx.clone());
            thread::spawn(move || -> Res<()> {
                let mut a = connect_actor(&acfg, id)?;
                loop {
                    match a.latest_policy()? {
                        Some(s) => {
                            done_tx.send((id, s.header.version)).ok();
                            if s.header.version == reps {
                                return Ok(());
                            }
                        }
                        None => thread::sleep(Duration::from_micros(50)),
                    }
                }
            })
        })
        .collect();
    wait_hellos(learner.as_mut(), n_actors as usize)?;
    let bytes: Vec<u8> = (0..size).map(|i| (i * 31 % 251) as u8).collect();
    let (mut publish, mut delivered) = (Vec::new(), Vec::new());
    for v in 1..=reps {
        let t0 = Instant::now();
        learner.publish_policy(v, 1, &bytes)?;
        publish.push(t0.elapsed().as_secs_f64() * 1e3);
        let mut got = 0;
        while got < n_actors {
            if let Ok((_, ver)) = done_rx.recv_timeout(Duration::from_millis(1)) {
                if ver == v {
                    got += 1;
                }
            } else {
                learner.poll(&mut |_| {})?;
            }
        }
        delivered.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    for a in actors {
        a.join()
            .map_err(|_| TransportError::Protocol("actor thread panicked".into()))??;
    }
    publish.sort_by(f64::total_cmp);
    delivered.sort_by(f64::total_cmp);
    Ok((pct(&publish, 0.5), pct(&delivered, 0.5)))
}

fn name(kind: TransportKind) -> &'static str {
    match kind {
        TransportKind::Iceoryx2 => "iceoryx2",
        TransportKind::Http => "http",
        TransportKind::Zenoh => "zenoh",
    }
}

/// Removes the shared-memory files and iceoryx2 root of benchmark process `pid` (iceoryx2
/// keeps one 16-byte global_mgmt file per prefix on purpose, and a killed run leaves all).
fn cleanup_files_of(pid: u32) {
    let prefix = format!("bench{pid}");
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for e in dir.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            // `bench<pid>` then the tag, never a digit: bench12 must not take bench123's files.
            if name
                .strip_prefix(&prefix)
                .is_some_and(|rest| !rest.starts_with(|c: char| c.is_ascii_digit()))
            {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    let _ = std::fs::remove_dir_all(std::env::temp_dir().join(format!("avln-bench-{pid}")));
}

fn cleanup_files() {
    cleanup_files_of(std::process::id());
}

/// What earlier benchmark runs killed by a signal (SIGKILL cannot be caught) left behind:
/// the files of `bench<pid>` prefixes whose process is gone.
fn cleanup_dead_runs() {
    let Ok(dir) = std::fs::read_dir("/dev/shm") else {
        return;
    };
    let mut dead = std::collections::BTreeSet::new();
    for e in dir.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(rest) = name.strip_prefix("bench") else {
            continue;
        };
        let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
        if let Ok(pid) = digits.parse::<u32>()
            && !std::path::Path::new(&format!("/proc/{pid}")).exists()
        {
            dead.insert(pid);
        }
    }
    for pid in dead {
        cleanup_files_of(pid);
        println!("removed the shared memory a killed bench_transport (pid {pid}) left");
    }
}

/// Measures the iceoryx2 and HTTP transports with the same payloads, in one run.
#[derive(clap::Parser)]
#[command(name = "bench_transport")]
struct Args {
    /// Fewer records and round trips (a smoke run)
    #[arg(long)]
    quick: bool,
    /// iceoryx2 turn-record throughput only (for profiling)
    #[arg(long, conflicts_with = "rtt_only")]
    throughput_only: bool,
    /// iceoryx2 blocking round trip only (for profiling)
    #[arg(long)]
    rtt_only: bool,
}

fn main() -> Result<(), TransportError> {
    let args = <Args as clap::Parser>::parse();
    cleanup_dead_runs();
    // Ctrl-C or SIGTERM mid-run: remove this run's files, then exit as interrupted.
    let _ = ctrlc::set_handler(|| {
        cleanup_files();
        std::process::exit(130);
    });
    let quick = args.quick;
    let (n_iox, n_http) = if quick { (5_000, 500) } else { (50_000, 3_000) };
    let (rt_iox, rt_http) = if quick { (2_000, 300) } else { (20_000, 2_000) };
    let (n_zenoh, rt_zenoh) = if quick { (3_000, 500) } else { (30_000, 5_000) };
    let cores = thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "bench_transport: turn record = {}-byte header + {W}x{H}x3 RGB ({FRAME} bytes); {cores} cores",
        std::mem::size_of::<TurnRecordHeader>()
    );
    if args.throughput_only {
        let (rps, mbs) = throughput(TransportKind::Iceoryx2, n_iox)?;
        println!("iceoryx2: {n_iox} records  {rps:.0} records/s  {mbs:.1} MB/s");
        cleanup_files();
        return Ok(());
    }
    if args.rtt_only {
        let lat = round_trip(TransportKind::Iceoryx2, rt_iox, false, Duration::ZERO)?;
        let slow = lat.iter().filter(|&&l| l > 4000.0).count();
        println!(
            "iceoryx2 blocking rtt: p50 {:.1} p99 {:.1} max {:.1} µs, {slow} over 4 ms",
            pct(&lat, 0.5),
            pct(&lat, 0.99),
            lat[lat.len() - 1]
        );
        cleanup_files();
        return Ok(());
    }

    println!("\n== turn-record throughput (1 actor thread -> learner, learner reads every byte)");
    let mut tput = Vec::new();
    for (kind, n) in [
        (TransportKind::Iceoryx2, n_iox),
        (TransportKind::Http, n_http),
        (TransportKind::Zenoh, n_zenoh),
    ] {
        let (rps, mbs) = throughput(kind, n)?;
        println!(
            "{:>9}: {n:>6} records  {rps:>10.0} records/s  {mbs:>8.1} MB/s",
            name(kind)
        );
        tput.push(rps);
    }
    println!("iceoryx2 / http throughput: {:.1}x", tput[0] / tput[1]);
    println!("zenoh / http throughput: {:.1}x", tput[2] / tput[1]);

    println!("\n== round trip: actor sends turn record, learner answers with a task (µs)");
    let window = TransportConfig::new(TransportKind::Iceoryx2, "x").spin_wait;
    for (kind, n, spin, spin_wait, label) in [
        (
            TransportKind::Iceoryx2,
            rt_iox,
            false,
            Duration::ZERO,
            "(blocking waits)".to_string(),
        ),
        (
            TransportKind::Iceoryx2,
            rt_iox,
            false,
            window,
            format!("(waits, {} µs spin)", window.as_micros()),
        ),
        (
            TransportKind::Iceoryx2,
            rt_iox,
            true,
            Duration::ZERO,
            "(both sides spinning)".to_string(),
        ),
        (
            TransportKind::Http,
            rt_http,
            false,
            Duration::ZERO,
            "(blocking waits)".to_string(),
        ),
        (
            TransportKind::Zenoh,
            rt_zenoh,
            false,
            Duration::ZERO,
            "(tcp loopback)".to_string(),
        ),
    ] {
        let lat = round_trip(kind, n, spin, spin_wait)?;
        println!(
            "{:>9} {:<22} n={n:>6}  p50 {:>9.1}  p99 {:>9.1}  max {:>9.1}",
            name(kind),
            label,
            pct(&lat, 0.5),
            pct(&lat, 0.99),
            lat[lat.len() - 1]
        );
    }

    println!("\n== policy snapshot, median of reps (ms): publish call / all actors verified");
    for kind in [
        TransportKind::Iceoryx2,
        TransportKind::Http,
        TransportKind::Zenoh,
    ] {
        for mb in [1usize, 10, 50] {
            for n in [1u32, 2, 4] {
                let reps = if mb == 50 { 5 } else { 10 };
                let (p, d) = snapshot(kind, mb << 20, n, reps)?;
                println!(
                    "{:>9} {mb:>3} MiB to {n} actor(s): publish {p:>8.2}   delivered+verified {d:>8.2}",
                    name(kind)
                );
            }
        }
    }
    cleanup_files();
    Ok(())
}
