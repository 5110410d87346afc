//! The server's open episodes: each one's decoder (its KV cache), sampler and clock, behind a
//! lock of its own so that episodes decode concurrently; a cap on how many are open, and
//! expiry of the idle ones.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use policy::{EpisodeDecoder, Sampling};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

use super::protocol::ApiError;

/// One open episode.
pub struct Episode {
    /// The decoder with everything the episode has seen.
    pub decoder: EpisodeDecoder,
    /// Greedy or sampled.
    pub sampling: Sampling,
    /// The sampler's random stream.
    pub rng: Pcg64Mcg,
    /// Turns decoded so far.
    pub turns: u32,
    /// Ended by STOP.
    pub ended: bool,
}

impl Episode {
    /// A fresh episode; `seed` drives a sampled one.
    pub fn new(decoder: EpisodeDecoder, sampling: Sampling, seed: u64) -> Self {
        Self {
            decoder,
            sampling,
            rng: Pcg64Mcg::seed_from_u64(seed),
            turns: 0,
            ended: false,
        }
    }
}

struct Slot {
    episode: Arc<Mutex<Episode>>,
    last_used: Instant,
}

/// The open episodes by id.
pub struct Episodes {
    slots: Mutex<HashMap<String, Slot>>,
    max: usize,
    idle: Duration,
    /// Mixed into ids so that they are not guessable from one another.
    salt: u64,
    next: std::sync::atomic::AtomicU64,
}

impl Episodes {
    /// At most `max` open at once; closed after `idle` without a request.
    pub fn new(max: usize, idle: Duration) -> Self {
        let salt = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64)
            ^ u64::from(std::process::id()).rotate_left(32);
        Self {
            slots: Mutex::new(HashMap::new()),
            max,
            idle,
            salt,
            next: 0.into(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, HashMap<String, Slot>> {
        // A worker that panicked while holding the table left it consistent (every change is
        // one insert or remove), so a poisoned lock is still usable.
        self.slots.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Episodes open now.
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    /// Whether none is open.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Closes the episodes idle for longer than the timeout; returns how many.
    pub fn expire(&self, now: Instant) -> usize {
        let mut slots = self.lock();
        let before = slots.len();
        slots.retain(|_, s| now.saturating_duration_since(s.last_used) <= self.idle);
        before - slots.len()
    }

    /// Opens `episode` under a new id; 429 when the cap is reached (after expiring the idle).
    pub fn open(&self, episode: Episode) -> Result<String, ApiError> {
        self.expire(Instant::now());
        let mut slots = self.lock();
        if slots.len() >= self.max {
            return Err(ApiError::new(
                429,
                format!(
                    "{} episodes are open, the server's limit: close one (DELETE) or wait \
                     for idle ones to expire",
                    self.max
                ),
            ));
        }
        let n = self.next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let id = format!("{:016x}", splitmix(n ^ self.salt));
        slots.insert(
            id.clone(),
            Slot {
                episode: Arc::new(Mutex::new(episode)),
                last_used: Instant::now(),
            },
        );
        Ok(id)
    }

    /// The episode `id` (its clock restarted); 404 when unknown or expired.
    pub fn get(&self, id: &str) -> Result<Arc<Mutex<Episode>>, ApiError> {
        let now = Instant::now();
        self.expire(now);
        let mut slots = self.lock();
        let slot = slots.get_mut(id).ok_or_else(|| {
            ApiError::new(404, format!("no open episode {id:?} (closed or expired)"))
        })?;
        slot.last_used = now;
        Ok(slot.episode.clone())
    }

    /// Closes `id`; 404 when it is not open.
    pub fn close(&self, id: &str) -> Result<(), ApiError> {
        match self.lock().remove(id) {
            Some(_) => Ok(()),
            None => Err(ApiError::new(404, format!("no open episode {id:?}"))),
        }
    }
}

/// SplitMix64's finaliser: distinct inputs give distinct, scattered ids.
fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}
