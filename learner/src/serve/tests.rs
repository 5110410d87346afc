//! The server over loopback with a small random policy: answers equal the in-process
//! decoder's, every malformed request gets its 4xx, and the server keeps serving.

use std::time::Duration;

use burn::tensor::Device;
use policy::{Policy, PolicyConfig, Sampling};
use simcore::dataset::Vocab;

use super::protocol::{Info, Opened, StepReply};
use super::{ServeOptions, ServedModel, Server};

/// The test model's vocabulary: pad, unknown, then `w2`, `w3`, ….
fn vocab() -> Vocab {
    let words = (0..PolicyConfig::tiny_for_tests().vocab_size).map(|i| match i {
        0 => Vocab::PAD_TOKEN.to_owned(),
        1 => Vocab::UNK_TOKEN.to_owned(),
        i => format!("w{i}"),
    });
    Vocab::new(words.collect())
}

fn model() -> ServedModel {
    let config = PolicyConfig::tiny_for_tests();
    ServedModel {
        policy: Policy::new(&config, &Device::flex()).unwrap(),
        vocab: vocab(),
        version: 7,
        checkpoint: "il_step_000010".to_owned(),
    }
}

fn server(opts: ServeOptions) -> (Server, String) {
    serve(model(), opts)
}

fn serve(model: ServedModel, opts: ServeOptions) -> (Server, String) {
    let opts = ServeOptions {
        addr: "127.0.0.1:0".parse().unwrap(),
        ..opts
    };
    let s = Server::start(model, opts).unwrap();
    let base = format!("http://{}", s.addr());
    (s, base)
}

/// Status and body of a request, whatever the status.
fn call(req: ureq::Request, body: Option<(&str, &[u8])>) -> (u16, String) {
    let result = match body {
        Some((ctype, bytes)) => req.set("Content-Type", ctype).send_bytes(bytes),
        None => req.call(),
    };
    match result {
        Ok(r) => (r.status(), r.into_string().unwrap()),
        Err(ureq::Error::Status(code, r)) => (code, r.into_string().unwrap()),
        Err(e) => panic!("transport error: {e}"),
    }
}

fn frame(t: u8) -> Vec<u8> {
    (0..16 * 16 * 3)
        .map(|i| (i as u8).wrapping_mul(t))
        .collect()
}

fn png(raw: &[u8]) -> Vec<u8> {
    let img = image::RgbImage::from_raw(16, 16, raw.to_vec()).unwrap();
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

fn open(base: &str, body: &str) -> Opened {
    let (status, text) = call(
        ureq::post(&format!("{base}/v1/episodes")),
        Some(("application/json", body.as_bytes())),
    );
    assert_eq!(status, 201, "{text}");
    serde_json::from_str(&text).unwrap()
}

#[test]
fn greedy_turns_over_http_equal_the_in_process_decoder() {
    let served = model();
    let policy = served.policy.clone();
    let (s, base) = serve(served, ServeOptions::default());
    let (status, info) = call(ureq::get(&format!("{base}/v1/info")), None);
    assert_eq!(status, 200);
    let info: Info = serde_json::from_str(&info).unwrap();
    assert_eq!(
        (info.policy_version, info.image_size, info.actions.len()),
        (7, 16, 11)
    );

    let opened = open(&base, r#"{"instruction": "w5 w9 nowhere w3"}"#);
    assert_eq!(opened.instruction_tokens, vec![5, 9, 1, 3]);
    assert_eq!(opened.unknown_words, 1);
    assert!(!opened.instruction_truncated);
    let long = format!(r#"{{"instruction": "{}"}}"#, "w2 ".repeat(20));
    let cut = open(&base, &long);
    assert!(cut.instruction_truncated, "12 positions in the tiny policy");
    assert_eq!(cut.instruction_tokens.len(), 12);
    let mut local = policy.start_episode(&opened.instruction_tokens).unwrap();
    let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(0);
    for t in 0..6u8 {
        let raw = frame(t + 1);
        // PNG and raw bytes alternate; both are the same pixels.
        let (ctype, body) = if t % 2 == 0 {
            ("image/png", png(&raw))
        } else {
            ("application/octet-stream", raw.clone())
        };
        let url = format!("{base}/v1/episodes/{}/step", opened.episode);
        let (status, text) = call(ureq::post(&url), Some((ctype, &body)));
        if !local.has_room() {
            assert_eq!(status, 409, "{text}");
            break;
        }
        assert_eq!(status, 200, "{text}");
        let reply: StepReply = serde_json::from_str(&text).unwrap();
        let want = local.act(&raw, Sampling::Greedy, &mut rng).unwrap();
        assert_eq!(reply.tokens, want.tokens, "turn {t}");
        assert_eq!(reply.log_probs, want.log_probs, "turn {t}");
        assert_eq!(reply.turn, u32::from(t));
        assert_eq!(reply.policy_version, 7);
        if reply.stop {
            let (status, _) = call(ureq::post(&url), Some((ctype, &body)));
            assert_eq!(status, 409, "no turn after STOP");
            break;
        }
    }
    let url = format!("{base}/v1/episodes/{}", opened.episode);
    assert_eq!(call(ureq::delete(&url), None).0, 204);
    assert_eq!(call(ureq::delete(&url), None).0, 404, "closed once");
    s.shutdown();
}

#[test]
fn malformed_requests_get_their_4xx_and_the_server_keeps_serving() {
    let opts = ServeOptions {
        max_episodes: 2,
        max_body_bytes: 4096,
        ..ServeOptions::default()
    };
    let (s, base) = server(opts);
    let post = |path: &str, ctype: &str, body: &[u8]| {
        call(ureq::post(&format!("{base}{path}")), Some((ctype, body)))
    };
    let json = "application/json";
    let refusals = [
        (
            "bad JSON",
            post("/v1/episodes", json, b"{\"instruction\": "),
            400,
            "episode request",
        ),
        (
            "unknown field",
            post("/v1/episodes", json, br#"{"text": "w2"}"#),
            400,
            "unknown field",
        ),
        (
            "no instruction",
            post("/v1/episodes", json, b"{}"),
            400,
            "exactly one",
        ),
        (
            "bad temperature",
            post(
                "/v1/episodes",
                json,
                br#"{"instruction": "w2", "temperature": -1}"#,
            ),
            400,
            "temperature",
        ),
        (
            "token out of the vocabulary",
            post(
                "/v1/episodes",
                json,
                br#"{"instruction_tokens": [2, 4000]}"#,
            ),
            400,
            "instruction",
        ),
        (
            "oversized body",
            post("/v1/episodes", json, &vec![b' '; 5000]),
            413,
            "at most 4096",
        ),
        (
            "unknown episode",
            post(
                "/v1/episodes/0123/step",
                "application/octet-stream",
                &frame(1),
            ),
            404,
            "no open episode",
        ),
        (
            "unknown path",
            call(ureq::get(&format!("{base}/v2/info")), None),
            404,
            "no such path",
        ),
        (
            "wrong method",
            call(ureq::get(&format!("{base}/v1/episodes")), None),
            405,
            "not served",
        ),
    ];
    for (what, (status, body), want, says) in refusals {
        assert_eq!(status, want, "{what}: {body}");
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        assert!(
            v["error"].as_str().unwrap().contains(says),
            "{what}: {body}"
        );
    }
    let a = open(&base, r#"{"instruction_tokens": [4, 5, 0, 0]}"#);
    assert_eq!(a.instruction_tokens, vec![4, 5], "padding dropped");
    let step = format!("/v1/episodes/{}/step", a.episode);
    let wrong = [
        (
            post(&step, "application/octet-stream", &frame(1)[..100]),
            400,
        ),
        (post(&step, "image/png", b"\x89PNG nope"), 400),
        (post(&step, "text/plain", b"hello"), 415),
    ];
    for ((status, body), want) in wrong {
        assert_eq!(status, want, "{body}");
    }
    open(&base, r#"{"instruction": "w2"}"#);
    let (status, body) = post("/v1/episodes", json, br#"{"instruction": "w2"}"#);
    assert_eq!(status, 429, "the cap: {body}");
    // Still serving: the first episode takes a frame.
    let (status, body) = post(&step, "application/octet-stream", &frame(2));
    assert_eq!(status, 200, "{body}");
    s.shutdown();
}

#[test]
fn idle_episodes_expire() {
    let opts = ServeOptions {
        idle_timeout: Duration::from_millis(200),
        ..ServeOptions::default()
    };
    let (s, base) = server(opts);
    let a = open(&base, r#"{"instruction": "w2 w3"}"#);
    std::thread::sleep(Duration::from_millis(400));
    let url = format!("{base}/v1/episodes/{}/step", a.episode);
    let (status, body) = call(
        ureq::post(&url),
        Some(("application/octet-stream", &frame(1))),
    );
    assert_eq!(status, 404, "{body}");
    assert!(body.contains("expired"), "{body}");
    s.shutdown();
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig { cases: 64, ..Default::default() })]

    /// Arbitrary bodies to every route: a 2xx or a 4xx, never a 5xx, and the server answers
    /// `/v1/info` afterwards.
    #[test]
    fn arbitrary_bodies_get_an_answer_never_a_server_error(
        body in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..300),
        json_like in "[{}\\[\\]\":,a-z0-9 ._-]{0,80}",
        route in 0usize..3,
    ) {
        use std::sync::OnceLock;
        static SERVER: OnceLock<(Server, String)> = OnceLock::new();
        let opts = ServeOptions { max_episodes: 10_000, ..ServeOptions::default() };
        let (_, base) = SERVER.get_or_init(|| server(opts));
        let opened = open(base, r#"{"instruction": "w2"}"#);
        let step = format!("/v1/episodes/{}/step", opened.episode);
        let (path, ctype) = [
            ("/v1/episodes", "application/json"),
            (step.as_str(), "image/png"),
            (step.as_str(), "application/octet-stream"),
        ][route];
        for b in [&body[..], json_like.as_bytes()] {
            let (status, text) = call(ureq::post(&format!("{base}{path}")), Some((ctype, b)));
            proptest::prop_assert!(status < 500, "{status}: {text}");
        }
        let (status, _) = call(ureq::get(&format!("{base}/v1/info")), None);
        proptest::prop_assert_eq!(status, 200);
    }
}

/// Cases of the decoder fuzz test: `FUZZ_CASES`, else 256 (CI's short run;
/// `FUZZ_CASES=1000000` for the figures in BENCHMARKS.md).
fn fuzz_cases() -> u32 {
    std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(256)
}

/// A valid 64×64 PNG frame and open-episode body, to mutate.
fn seeds() -> &'static (Vec<u8>, Vec<u8>) {
    static SEEDS: std::sync::OnceLock<(Vec<u8>, Vec<u8>)> = std::sync::OnceLock::new();
    SEEDS.get_or_init(|| {
        let img = image::RgbImage::from_fn(64, 64, |x, y| {
            image::Rgb([(x * 4) as u8, (y * 4) as u8, ((x + y) * 2) as u8])
        });
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        let open = br#"{"instruction_tokens": [2, 3, 4, 0, 0], "temperature": 0.7, "seed": 3}"#;
        (png, open.to_vec())
    })
}

/// `bytes` cut to a share `keep` of its length, with bytes at the given positions replaced.
fn mutate(bytes: &[u8], keep: f64, flips: &[(usize, u8)]) -> Vec<u8> {
    let mut out = bytes[..(bytes.len() as f64 * keep) as usize].to_vec();
    for &(at, b) in flips {
        if !out.is_empty() {
            let n = out.len();
            out[at % n] = b;
        }
    }
    out
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig { cases: fuzz_cases(), ..Default::default() })]

    /// The request decoders behind every route, without the HTTP around them: a valid PNG or
    /// episode request cut short with up to five bytes replaced, arbitrary bytes, and
    /// arbitrary `X-Frame-Size` headers give a frame, a request or a 4xx, never a panic; so
    /// does tokenising whatever text they hold.
    #[test]
    fn the_request_decoders_never_panic(
        keep in 0.0f64..=1.0,
        flips in proptest::collection::vec((proptest::prelude::any::<usize>(), proptest::prelude::any::<u8>()), 0..5),
        bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..400),
        size in "[0-9xX ]{0,12}",
    ) {
        use super::frames::{FrameBody, decode};
        let (png, open) = seeds();
        let client_error = |e: &super::protocol::ApiError| (400..500).contains(&e.status);
        for body in [mutate(png, keep, &flips), bytes.clone()] {
            if let Err(e) = decode(FrameBody::Png, &body, 64, false) {
                proptest::prop_assert!(client_error(&e), "{e:?}");
            }
        }
        match FrameBody::from_headers(Some("application/octet-stream"), Some(&size)) {
            Ok(kind) => {
                if let Err(e) = decode(kind, &bytes, 64, false) {
                    proptest::prop_assert!(client_error(&e), "{e:?}");
                }
            }
            Err(e) => proptest::prop_assert!(client_error(&e), "{e:?}"),
        }
        let vocab = vocab();
        for body in [mutate(open, keep, &flips), bytes] {
            if let Ok(req) = serde_json::from_slice::<super::protocol::OpenEpisode>(&body) {
                // What `open` does with a text instruction.
                let _ = vocab.tokenize(req.instruction.as_deref().unwrap_or(""));
            }
            let _ = vocab.tokenize(&String::from_utf8_lossy(&body));
        }
    }
}
