//! The HTTP transport with a run secret: an actor without it, or with another, is refused
//! (401) and the learner keeps serving the run's actors; oversized bodies get 413 before
//! they are read.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::Duration;

use transport::{TransportConfig, TransportKind, connect_actor, connect_learner};

fn config(secret: Option<&str>) -> TransportConfig {
    let mut c = TransportConfig::new(TransportKind::Http, "secret-test");
    c.secret = secret.map(str::to_owned);
    c
}

/// Status code of one raw request.
fn status(addr: &str, head: &str, extra_headers: &str, body: &[u8]) -> u16 {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "{head} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n{extra_headers}Content-Length: {}\r\n\r\n",
        body.len()
    )
    .unwrap();
    let _ = s.write_all(body);
    let mut reply = String::new();
    let _ = s.read_to_string(&mut reply);
    reply
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no status in {reply:?}"))
}

#[test]
fn peers_without_the_run_secret_are_refused() {
    let learner = connect_learner(&config(Some("s3cret"))).unwrap();
    let actor_cfg = learner.actor_config();
    let addr = actor_cfg.http_addr.clone();
    assert_eq!(
        actor_cfg.secret.as_deref(),
        Some("s3cret"),
        "actors are told the secret"
    );

    let mut wrong = actor_cfg.clone();
    wrong.secret = Some("guess".into());
    let refused = connect_actor(&wrong, 0)
        .err()
        .expect("a wrong secret is refused");
    assert!(refused.to_string().contains("401"), "{refused}");
    let mut none = actor_cfg.clone();
    none.secret = None;
    assert!(connect_actor(&none, 0).is_err(), "no secret is refused");
    assert_eq!(status(&addr, "GET /hello", "", b""), 401);
    assert_eq!(
        status(
            &addr,
            "GET /tasks/0?wait_ms=5000",
            "Authorization: Bearer guess\r\n",
            b""
        ),
        401
    );

    // The run's own actor connects, and oversized bodies are refused before reading.
    connect_actor(&actor_cfg, 0).expect("the run's actor connects");
    let auth = "Authorization: Bearer s3cret\r\n";
    assert_eq!(
        status(&addr, "POST /heartbeat", auth, &[b' '; 100_000]),
        413
    );
    assert_eq!(status(&addr, "POST /heartbeat", auth, b"{nope"), 400);
    drop(learner);
}

/// A holder of the secret opening long polls by the dozen in actors' names: without an actor's
/// session each is refused at once (403), ids past `max_actors` are refused (400), and the
/// real actor's task reaches it, not a poser.
#[test]
fn long_polls_by_the_dozen_do_not_starve_the_workers() {
    let mut cfg = config(Some("s3cret"));
    cfg.max_actors = 2;
    let mut learner = connect_learner(&cfg).unwrap();
    let acfg = learner.actor_config();
    let addr = acfg.http_addr.clone();
    let auth = "Authorization: Bearer s3cret\r\n";
    assert_eq!(status(&addr, "GET /tasks/7?wait_ms=10", auth, b""), 400);
    let started = std::time::Instant::now();
    let pollers: Vec<_> = (0..24)
        .map(|i| {
            let addr = addr.clone();
            std::thread::spawn(move || {
                status(
                    &addr,
                    &format!("GET /tasks/{}?wait_ms=5000", i % 2),
                    auth,
                    b"",
                )
            })
        })
        .collect();
    std::thread::sleep(Duration::from_millis(200));
    // The real actor 1 connects, and its task reaches it while the pollers are out.
    let mut actor = connect_actor(&acfg, 1).unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    let mut hello = false;
    while !hello && std::time::Instant::now() < deadline {
        learner
            .poll_timeout(Duration::from_millis(10), &mut |e| {
                hello |= matches!(e, transport::LearnerEvent::Hello(_))
            })
            .unwrap();
    }
    assert!(hello, "the actor's hello was not served");
    let task = shm_schema::TaskAssignment {
        task_id: 42,
        ..Default::default()
    };
    learner.send_task(1, &task).unwrap();
    let got = actor.recv_task(Duration::from_secs(3)).unwrap();
    let answered: Vec<u16> = pollers.into_iter().map(|p| p.join().unwrap()).collect();
    assert_eq!(
        got.map(|t| t.task_id),
        Some(42),
        "the real actor got its task"
    );
    assert!(
        answered.iter().all(|&c| c == 403),
        "every poser refused: {answered:?}"
    );
    assert!(started.elapsed() < Duration::from_secs(8));
}
