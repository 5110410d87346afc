//! A CI-trained checkpoint served over HTTP (`learner serve`): the `drive` robot runs the
//! validation episodes with the server's actions and gets the run's own trajectories and
//! metrics; the Python client runs turns, and whole episodes against `drive --env-server`
//! with the same result; malformed requests get their 4xx and the server keeps serving. The same checkpoint exported (`learner checkpoint export --out DIR`) loads
//! into PyTorch and reproduces the export's check episode, where torch is installed.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};

use e2e_tests::{Sandbox, bin_dir, text};

/// A server in the background (`learner serve`, `drive --env-server`) and the address it
/// printed; killed when dropped, so a failing assertion leaves no process behind.
struct Served {
    child: Child,
    addr: String,
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn serve(run_dir: &std::path::Path) -> Served {
    let mut child = Command::new(bin_dir().join("learner"))
        .arg("serve")
        .arg(run_dir)
        .args(["--addr", "127.0.0.1:0", "--max-body-bytes", "100000"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    // "serving <dir> (policy version N) on http://127.0.0.1:PORT (GET /v1/info)"
    let addr = line
        .split("http://")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .unwrap_or_else(|| panic!("no address in {line:?}"))
        .to_owned();
    Served { child, addr }
}

/// One raw HTTP/1.1 request; the status code and body.
fn raw(addr: &str, head: &str, body: &[u8]) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    write!(
        s,
        "{head} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n\r\n",
        body.len()
    )
    .unwrap();
    // The server may answer (413) before reading everything; a reset then is fine.
    let _ = s.write_all(body);
    let mut reply = String::new();
    let _ = s.read_to_string(&mut reply);
    let status = reply
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no status in {reply:?}"));
    let body = reply.split("\r\n\r\n").nth(1).unwrap_or("").to_owned();
    (status, body)
}

#[test]
fn a_served_checkpoint_drives_the_validation_episodes_as_the_run_did() {
    let sb = Sandbox::new("serve");
    let body = e2e_tests::ci_config("ci_il.toml")
        .replace("steps = 300", "steps = 60")
        .replace("val_every = 300", "val_every = 60");
    let out = sb.launch(&sb.run_config(&body)).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sb.path("run/il_summary.json")).unwrap())
            .unwrap();
    let il = &summary["il"];
    let val_log = il["log"].as_str().unwrap().trim_end_matches(".jsonl");
    let server = serve(&sb.path("run"));

    // The robot: the run's validation episodes, every turn answered by the server.
    let out = Command::new(bin_dir().join("drive"))
        .current_dir(sb.dir.path())
        .args(["--server", &format!("http://{}", server.addr)])
        .arg("--config")
        .arg(sb.path("run/config.toml"))
        .args(["--split", "val_unseen", "--episodes", "54", "--out"])
        .arg(sb.path("driven.json"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let read = |p: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(sb.path(p)).unwrap()).unwrap()
    };
    let (driven, run) = (
        read("driven.json"),
        read(&format!("run/{val_log}_predictions.json")),
    );
    assert_eq!(driven.as_object().unwrap().len(), 54);
    assert_eq!(
        driven, run,
        "trajectories driven through the server differ from the run's"
    );
    let metrics = read("driven.metrics.json");
    for (ours, theirs) in [("sr", "success"), ("spl", "spl"), ("ndtw", "ndtw")] {
        let (a, b) = (
            il[ours].as_f64().unwrap(),
            metrics[theirs].as_f64().unwrap(),
        );
        assert!((a - b).abs() < 1e-6, "{ours}: run {a}, driven {b}");
    }

    // Malformed requests: each its 4xx, and the server goes on serving.
    let addr = &server.addr;
    let cases: [(&str, &[u8], u16); 5] = [
        ("POST /v1/episodes", b"{not json", 400),
        ("POST /v1/episodes", &[b' '; 200_000], 413),
        ("POST /v1/episodes/ffff/step", &[0; 12288], 404),
        ("GET /v1/nothing", b"", 404),
        ("PUT /v1/info", b"", 405),
    ];
    for (head, body, want) in cases {
        let (status, reply) = raw(addr, head, body);
        assert_eq!(status, want, "{head}: {reply}");
    }
    let (status, reply) = raw(
        addr,
        "POST /v1/episodes",
        br#"{"instruction": "go to the sofa"}"#,
    );
    assert_eq!(status, 201, "{reply}");
    let id = serde_json::from_str::<serde_json::Value>(&reply).unwrap()["episode"]
        .as_str()
        .unwrap()
        .to_owned();
    let (status, reply) = raw(addr, &format!("POST /v1/episodes/{id}/step"), &[0; 100]);
    assert_eq!(status, 400, "a frame of the wrong size: {reply}");
    assert!(reply.contains("12288 bytes"), "{reply}");
    assert_eq!(raw(addr, "GET /v1/info", b"").0, 200, "still serving");

    // The Python client (standard library only), where python3 exists.
    let script = e2e_tests::workspace().join("examples/policy_client.py");
    let frame = e2e_tests::workspace().join("docs/observation_64.png");
    match Command::new("python3")
        .arg(&script)
        .args([
            "--server",
            &format!("http://{addr}"),
            "--instruction",
            "go to the sofa",
        ])
        .args([&frame, &frame, &frame])
        .output()
    {
        Err(e) => println!("python3 not runnable ({e}): the Python client is not checked"),
        Ok(out) => {
            assert!(out.status.success(), "{}", text(&out));
            let turns = String::from_utf8_lossy(&out.stdout)
                .lines()
                .filter(|l| l.contains("\"turn\""))
                .count();
            assert!(turns >= 1, "{}", text(&out));
        }
    }

    // Whole episodes from Python: `drive` serves the simulator, the client relays each frame
    // to the policy server and its tokens back; the trajectories are the run's own.
    let mut child = Command::new(bin_dir().join("drive"))
        .current_dir(sb.dir.path())
        .args(["--env-server", "127.0.0.1:0", "--config"])
        .arg(sb.path("run/config.toml"))
        .args(["--split", "val_unseen", "--episodes", "54", "--out"])
        .arg(sb.path("relayed.json"))
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(sb.path("drive_env.stderr")).unwrap())
        .spawn()
        .unwrap();
    let mut env_out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    env_out.read_line(&mut line).unwrap();
    let env_url = line
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .unwrap_or_else(|| panic!("no address in {line:?}"))
        .to_owned();
    let mut env = Served {
        child,
        addr: env_url.trim_start_matches("http://").to_owned(),
    };
    let env_addr = env.addr.clone();
    let (status, reply) = raw(&env_addr, "POST /v1/env/turn", br#"{"tokens": [1]}"#);
    assert_eq!(status, 409, "a turn before any episode: {reply}");
    assert!(reply.contains("to open the next episode"), "{reply}");
    assert_eq!(raw(&env_addr, "GET /v1/elsewhere", b"").0, 404);
    let (status, reply) = raw(&env_addr, "GET /v1/env", b"");
    assert_eq!(status, 200, "{reply}");
    assert!(reply.contains("\"next\":0"), "{reply}");
    match Command::new("python3")
        .arg(&script)
        .args(["--server", &format!("http://{addr}"), "--env", &env_url])
        .output()
    {
        Err(e) => {
            println!("python3 not runnable ({e}): whole episodes from Python are not checked");
        }
        Ok(out) => {
            assert!(out.status.success(), "{}", text(&out));
            let status = env.child.wait().unwrap();
            let mut rest = String::new();
            env_out.read_to_string(&mut rest).unwrap();
            let stderr = std::fs::read_to_string(sb.path("drive_env.stderr")).unwrap_or_default();
            assert!(status.success(), "drive --env-server: {line}{rest}{stderr}");
            assert_eq!(
                read("relayed.json"),
                run,
                "trajectories relayed by the Python client differ from the run's"
            );
            let last = String::from_utf8_lossy(&out.stdout)
                .lines()
                .last()
                .unwrap_or("")
                .to_owned();
            let summary: serde_json::Value = serde_json::from_str(&last).unwrap();
            assert_eq!(summary["episodes"], 54, "{last}");
            let sr = summary["mean"]["success"].as_f64().unwrap();
            let run_sr = il["sr"].as_f64().unwrap();
            assert!((sr - run_sr).abs() < 1e-6, "SR: Python {sr}, run {run_sr}");
        }
    }

    // The export, and PyTorch's reproduction of its log-probs.
    sb.export_and_check_in_torch("run");
}
