//! The shared-memory plane's proof of the run secret: an HMAC-SHA256 over who is saying hello.
//!
//! HTTP and Zenoh authenticate every connection with the secret itself (a bearer header, Zenoh's
//! user/password). iceoryx2 has no connection to authenticate: whoever can open the run's
//! segments can publish. So an actor sends a [`HelloProof`] just before each hello, and the
//! learner accepts the hello only with a proof whose digest it recomputes from its own copy of
//! the secret. The digest covers the run id, actor id and pid, so it proves nothing for another
//! run or another start of this one (`launch` draws a new secret each start) and the secret
//! itself never enters shared memory.

use hmac::{Hmac, Mac};
use sha2::Sha256;
use shm_schema::{Hello, HelloProof, SchemaError};

type HmacSha256 = Hmac<Sha256>;

/// Domain separation: these digests are used for nothing else.
const CONTEXT: &[u8] = b"activevln-rs hello proof v1";

fn keyed(secret: &str, run_id: &str, actor_id: u32, pid: u32) -> HmacSha256 {
    // HMAC takes keys of any length; `new_from_slice` cannot fail for it.
    let mut mac = HmacSha256::new_from_slice(secret.as_bytes()).expect("HMAC accepts any key");
    mac.update(CONTEXT);
    mac.update(&(run_id.len() as u64).to_le_bytes());
    mac.update(run_id.as_bytes());
    mac.update(&actor_id.to_le_bytes());
    mac.update(&pid.to_le_bytes());
    mac
}

/// The proof for `hello` under `secret` (all zero without one).
pub(crate) fn prove(secret: Option<&str>, run_id: &str, hello: &Hello) -> HelloProof {
    let mac = secret.map_or([0; 32], |s| {
        keyed(s, run_id, hello.actor_id, hello.pid)
            .finalize()
            .into_bytes()
            .into()
    });
    HelloProof {
        actor_id: hello.actor_id,
        pid: hello.pid,
        mac,
    }
}

/// Whether `proof` proves `hello` under `secret`; always, without a secret. Compares in
/// constant time.
pub(crate) fn check(
    secret: Option<&str>,
    run_id: &str,
    hello: &Hello,
    proof: Option<&HelloProof>,
) -> Result<(), SchemaError> {
    let Some(secret) = secret else {
        return Ok(());
    };
    let refused = |why| SchemaError::Unauthenticated {
        actor_id: hello.actor_id,
        pid: hello.pid,
        why,
    };
    let proof = proof.ok_or_else(|| refused("no proof came before its hello"))?;
    keyed(secret, run_id, hello.actor_id, hello.pid)
        .verify_slice(&proof.mac)
        .map_err(|_| refused("wrong digest (another run's secret, or an earlier start's)"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_schema::Role;

    #[test]
    fn only_the_same_secret_run_actor_and_pid_pass() {
        let hello = Hello::new(Role::Actor, 3, 77);
        let p = prove(Some("s3cret"), "run-a", &hello);
        assert!(check(Some("s3cret"), "run-a", &hello, Some(&p)).is_ok());
        for (secret, run) in [("other", "run-a"), ("s3cret", "run-b")] {
            let e = check(Some(secret), run, &hello, Some(&p)).unwrap_err();
            assert!(e.to_string().contains("wrong digest"), "{e}");
        }
        let other_pid = Hello::new(Role::Actor, 3, 78);
        assert!(check(Some("s3cret"), "run-a", &other_pid, Some(&p)).is_err());
        let e = check(Some("s3cret"), "run-a", &hello, None).unwrap_err();
        assert_eq!(
            e.to_string(),
            "actor 3 (pid 77) did not prove this run's secret: no proof came before its hello"
        );
        // Without a secret nothing is checked and nothing secret is sent.
        assert!(check(None, "run-a", &hello, None).is_ok());
        assert_eq!(prove(None, "run-a", &hello).mac, [0; 32]);
    }
}
