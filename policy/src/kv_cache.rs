//! A true key/value cache for incremental decoding: each layer keeps the keys and values of
//! every position seen so far, so a new token costs one attention row instead of recomputing
//! the prefix (burn's `TransformerEncoder` cache recomputes it).

use burn::tensor::Tensor;

/// Keys and values of one attention layer, `[batch, heads, positions, head_dim]`.
#[derive(Clone, Debug, Default)]
pub struct LayerCache {
    k: Option<Tensor<4>>,
    v: Option<Tensor<4>>,
}

impl LayerCache {
    /// Appends new keys and values along the position axis and returns the full ones.
    pub fn append(&mut self, k: Tensor<4>, v: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let k = match self.k.take() {
            Some(old) => Tensor::cat(vec![old, k], 2),
            None => k,
        };
        let v = match self.v.take() {
            Some(old) => Tensor::cat(vec![old, v], 2),
            None => v,
        };
        self.k = Some(k.clone());
        self.v = Some(v.clone());
        (k, v)
    }

    /// Cached positions.
    pub fn len(&self) -> usize {
        self.k.as_ref().map_or(0, |k| k.dims()[2])
    }

    /// Keeps the first `len` positions.
    pub fn truncate(&mut self, len: usize) {
        if len < self.len() {
            self.k = self.k.take().map(|k| k.narrow(2, 0, len));
            self.v = self.v.take().map(|v| v.narrow(2, 0, len));
        }
    }

    /// Whether nothing is cached.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One [`LayerCache`] per transformer layer plus the per-position key mask.
#[derive(Clone, Debug)]
pub struct KvCache {
    /// Per-layer keys and values.
    pub layers: Vec<LayerCache>,
    /// For each cached position, whether later queries must ignore it (instruction padding).
    pub masked_keys: Vec<bool>,
}

impl KvCache {
    /// An empty cache for `n_layers` layers.
    pub fn new(n_layers: usize) -> Self {
        Self {
            layers: vec![LayerCache::default(); n_layers],
            masked_keys: Vec::new(),
        }
    }

    /// Keeps the first `len` positions (forgets what was decoded after them).
    pub fn truncate(&mut self, len: usize) {
        for layer in &mut self.layers {
            layer.truncate(len);
        }
        self.masked_keys.truncate(len);
    }

    /// Cached positions (the position index of the next token).
    pub fn len(&self) -> usize {
        self.masked_keys.len()
    }

    /// Whether nothing is cached.
    pub fn is_empty(&self) -> bool {
        self.masked_keys.is_empty()
    }
}
