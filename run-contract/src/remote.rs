//! The `[remote]` section: actors on other machines joining the run over Zenoh.
//!
//! ```toml
//! [remote]
//! listen = "tcp/0.0.0.0:7447"   # where the learner listens for remote actors (default: off)
//! max_actors = 4                # remote actor slots; their ids follow the local actors'
//! # zenoh_config = "zenoh.json5"  a Zenoh config to start from (TLS certificates, say)
//! ```
//!
//! A remote actor joins with `actor --connect <endpoint> --config <this run's config>
//! --run-id <id> --secret-file <copy of the run's secret> --run-dir <a local directory>`.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// Remote actors (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RemoteSection {
    /// The Zenoh endpoint the learner listens on, `tcp/<ip>:<port>` or `tls/<ip>:<port>`
    /// (port 0: a free one, printed by launch). Default `tcp/127.0.0.1:7447`, loopback only:
    /// name the interface other machines reach.
    pub listen: String,
    /// Remote actors that may be joined at once (default 4).
    pub max_actors: u32,
    /// A Zenoh config file (JSON5) both sides start from; mode, endpoints, scouting and
    /// authentication are set on top. Default none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub zenoh_config: Option<PathBuf>,
}

impl Default for RemoteSection {
    fn default() -> Self {
        Self {
            listen: "tcp/127.0.0.1:7447".into(),
            max_actors: 4,
            zenoh_config: None,
        }
    }
}

impl RemoteSection {
    /// Lists every problem, each naming its key.
    pub fn problems(&self, p: &mut Vec<String>) {
        let ok = self.listen.split_once('/').is_some_and(|(proto, addr)| {
            matches!(proto, "tcp" | "tls")
                && addr
                    .split('#')
                    .next()
                    .is_some_and(|a| a.parse::<std::net::SocketAddr>().is_ok())
        });
        if !ok {
            p.push(format!(
                "remote.listen {:?} must be tcp/<ip>:<port> or tls/<ip>:<port>",
                self.listen
            ));
        }
        if !(1..=64).contains(&self.max_actors) {
            p.push(format!(
                "remote.max_actors {} is outside 1..=64",
                self.max_actors
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::RunConfig;

    #[test]
    fn a_bad_remote_section_is_reported_key_by_key() {
        let e = RunConfig::from_toml(
            "[remote]\nlisten = \"127.0.0.1:7447\"\nmax_actors = 0\n",
            "r.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("remote.listen") && e.contains("remote.max_actors"),
            "{e}"
        );
        let ok =
            RunConfig::from_toml("[remote]\nlisten = \"tcp/0.0.0.0:7447\"\n", "r.toml").unwrap();
        assert_eq!(ok.remote.unwrap().max_actors, 4);
    }

    #[test]
    fn the_actor_digest_follows_what_actors_share() {
        let a = RunConfig::default();
        let mut b = a.clone();
        b.run.name = "other".into();
        assert_eq!(
            a.actor_digest(),
            b.actor_digest(),
            "the run name is not the actors' business"
        );
        b.actor.max_chunk += 1;
        assert_ne!(a.actor_digest(), b.actor_digest());
    }
}
