//! The scene cache and preloader: an LRU of loaded [`World`]s under a byte budget, and a thread
//! that loads the scenes of upcoming work while current work runs.
//!
//! A scene requested while the preloader is already loading it is waited for, not loaded twice.

use std::collections::BTreeSet;
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender};

use crate::error::Result;
use crate::world::World;

/// Loads a world from a scene id.
pub type Loader = Arc<dyn Fn(&str) -> Result<World> + Send + Sync>;

/// Counters of a [`SceneCache`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CacheStats {
    /// Requests answered from the cache (including ones that waited for a preload in flight).
    pub hits: u64,
    /// Requests that had to load.
    pub misses: u64,
    /// Loads done by the preloader.
    pub preloads: u64,
    /// Worlds dropped to respect the budget.
    pub evictions: u64,
    /// Total time spent loading, by anyone.
    pub load_time: Duration,
    /// Bytes held now.
    pub bytes: usize,
    /// Worlds held now.
    pub entries: usize,
}

struct Entry {
    id: String,
    world: Arc<World>,
    bytes: usize,
    last_use: u64,
}

struct Inner {
    entries: Vec<Entry>,
    loading: BTreeSet<String>,
    clock: u64,
    stats: CacheStats,
}

/// LRU cache of loaded worlds with a byte budget. Always keeps at least the newest world, even
/// when it alone exceeds the budget.
pub struct SceneCache {
    budget: usize,
    loader: Loader,
    inner: Mutex<Inner>,
    loaded: Condvar,
}

impl SceneCache {
    /// A cache holding up to `budget_bytes` of worlds, loading with `loader`.
    pub fn new(budget_bytes: usize, loader: Loader) -> Self {
        let inner = Inner {
            entries: Vec::new(),
            loading: BTreeSet::new(),
            clock: 0,
            stats: CacheStats::default(),
        };
        Self {
            budget: budget_bytes,
            loader,
            inner: Mutex::new(inner),
            loaded: Condvar::new(),
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> CacheStats {
        let g = self.inner.lock().expect("scene cache poisoned");
        CacheStats {
            bytes: g.entries.iter().map(|e| e.bytes).sum(),
            entries: g.entries.len(),
            ..g.stats
        }
    }

    /// Whether `id` is loaded now.
    pub fn contains(&self, id: &str) -> bool {
        self.inner
            .lock()
            .expect("scene cache poisoned")
            .entries
            .iter()
            .any(|e| e.id == id)
    }

    /// The world for `id`, from the cache or loaded now.
    pub fn get(&self, id: &str) -> Result<Arc<World>> {
        self.fetch(id, false)
    }

    /// Loads `id` if it is neither cached nor being loaded (the preloader's entry point).
    pub fn preload(&self, id: &str) -> Result<()> {
        self.fetch(id, true).map(|_| ())
    }

    fn fetch(&self, id: &str, preload: bool) -> Result<Arc<World>> {
        let mut g = self.inner.lock().expect("scene cache poisoned");
        loop {
            g.clock += 1;
            let now = g.clock;
            if let Some(e) = g.entries.iter_mut().find(|e| e.id == id) {
                e.last_use = now;
                let w = e.world.clone();
                if !preload {
                    g.stats.hits += 1;
                }
                return Ok(w);
            }
            if !g.loading.contains(id) {
                break;
            }
            g = self.loaded.wait(g).expect("scene cache poisoned");
        }
        g.loading.insert(id.to_string());
        if preload {
            g.stats.preloads += 1;
        } else {
            g.stats.misses += 1;
        }
        drop(g);
        let t0 = Instant::now();
        let result = (self.loader)(id);
        let elapsed = t0.elapsed();
        let mut g = self.inner.lock().expect("scene cache poisoned");
        g.loading.remove(id);
        g.stats.load_time += elapsed;
        let out = result.map(|world| {
            let world = Arc::new(world);
            g.clock += 1;
            let entry = Entry {
                id: id.to_string(),
                bytes: world.byte_size(),
                world: world.clone(),
                last_use: g.clock,
            };
            g.entries.push(entry);
            self.evict(&mut g);
            world
        });
        drop(g);
        self.loaded.notify_all();
        out
    }

    fn evict(&self, g: &mut Inner) {
        while g.entries.len() > 1 && g.entries.iter().map(|e| e.bytes).sum::<usize>() > self.budget
        {
            let (i, _) = g
                .entries
                .iter()
                .enumerate()
                .min_by_key(|(_, e)| e.last_use)
                .expect("non-empty");
            let e = g.entries.remove(i);
            tracing::debug!(scene = %e.id, bytes = e.bytes, "evicted from scene cache");
            g.stats.evictions += 1;
        }
    }
}

/// A thread that preloads scenes into a cache, in the order asked.
pub struct Preloader {
    tx: Option<Sender<String>>,
    handle: Option<JoinHandle<()>>,
}

impl Preloader {
    /// Starts the preloader thread for `cache`.
    pub fn spawn(cache: Arc<SceneCache>) -> Self {
        let (tx, rx): (Sender<String>, Receiver<String>) = crossbeam_channel::unbounded();
        let handle = std::thread::Builder::new()
            .name("scene-preloader".into())
            .spawn(move || {
                for id in rx {
                    if let Err(e) = cache.preload(&id) {
                        tracing::warn!(scene = %id, error = %e, "preload failed");
                    }
                }
            })
            .expect("spawning the preloader thread");
        Self {
            tx: Some(tx),
            handle: Some(handle),
        }
    }

    /// Queues `id` for loading.
    pub fn request(&self, id: &str) {
        if let Some(tx) = &self.tx {
            // The receiver lives as long as the thread, which lives as long as `self`.
            let _ = tx.send(id.to_string());
        }
    }
}

impl Drop for Preloader {
    fn drop(&mut self) {
        self.tx.take();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::two_rooms;
    use crate::navmesh::NavMeshSettings;

    fn loader(delay_ms: u64) -> Loader {
        Arc::new(move |id: &str| {
            std::thread::sleep(Duration::from_millis(delay_ms));
            if id == "missing" {
                return Err(crate::Error::bad_scene(id, "no such scene"));
            }
            let mut s = two_rooms();
            s.id = id.to_string();
            World::build(s, &NavMeshSettings::default())
        })
    }

    #[test]
    fn hits_misses_and_lru_eviction() {
        let one = World::build(two_rooms(), &NavMeshSettings::default())
            .unwrap()
            .byte_size();
        let cache = SceneCache::new(one * 2 + one / 2, loader(0));
        cache.get("a").unwrap();
        cache.get("b").unwrap();
        cache.get("a").unwrap();
        cache.get("c").unwrap(); // evicts b, the least recently used
        assert!(cache.contains("a") && cache.contains("c") && !cache.contains("b"));
        let st = cache.stats();
        assert_eq!((st.hits, st.misses, st.evictions, st.entries), (1, 3, 1, 2));
        assert!(cache.get("missing").is_err());
        assert!(!cache.contains("missing"));
    }

    #[test]
    fn preloaded_scene_is_a_hit() {
        let cache = Arc::new(SceneCache::new(usize::MAX, loader(30)));
        let pre = Preloader::spawn(cache.clone());
        pre.request("next");
        // Whether it is still loading or done, the request must not load it again.
        std::thread::sleep(Duration::from_millis(5));
        cache.get("next").unwrap();
        drop(pre);
        let st = cache.stats();
        assert_eq!((st.preloads, st.misses, st.hits), (1, 0, 1), "{st:?}");
    }
}
