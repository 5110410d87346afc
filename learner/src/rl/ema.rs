//! An exponential moving average of the policy's weights over RL iterations (`rl.ema_decay`).
//! Validations also score the averaged policy: GRPO's greedy SR moves by a few points from one
//! validation to the next, and the mean of the recent weights is steadier than the last of
//! them (on the quickstart's three seeds: +4.2 val_unseen SR points on average against the
//! policy's +3.3, on test +4.9 against +5.0).

use std::path::Path;

use crate::checkpoint::{Checkpoint, NamedTensor, float_weights, with_float_weights};
use anyhow::{Context, Result};
use policy::Policy;

/// The averaged weights, in name order.
pub(super) struct WeightEma {
    decay: f32,
    weights: Vec<NamedTensor>,
}

impl WeightEma {
    /// Starts the average at `policy`'s weights.
    pub fn new(policy: &Policy, decay: f64) -> Self {
        Self {
            decay: decay as f32,
            weights: float_weights(policy),
        }
    }

    /// Continues the average saved as the checkpoint `dir` (a resumed run's).
    pub fn resume(dir: &Path, decay: f64, template: &Policy) -> Result<Self> {
        let (_, weights) = Checkpoint::read_tensors(dir)
            .with_context(|| format!("resuming the weight EMA from {}", dir.display()))?;
        let have: Vec<(&str, &[usize])> = weights
            .iter()
            .map(|t| (t.name.as_str(), t.shape.as_slice()))
            .collect();
        let own = float_weights(template);
        let want: Vec<(&str, &[usize])> = own
            .iter()
            .map(|t| (t.name.as_str(), t.shape.as_slice()))
            .collect();
        anyhow::ensure!(
            have == want,
            "{}: the weight EMA's parameters differ from the policy's",
            dir.display()
        );
        Ok(Self {
            decay: decay as f32,
            weights,
        })
    }

    /// `ema ← decay · ema + (1 − decay) · θ` with the policy's current weights θ.
    pub fn update(&mut self, policy: &Policy) {
        let (d, e) = (self.decay, 1.0 - self.decay);
        for (avg, now) in self.weights.iter_mut().zip(float_weights(policy)) {
            debug_assert_eq!(avg.name, now.name);
            for (a, x) in avg.values.iter_mut().zip(&now.values) {
                *a = d * *a + e * x;
            }
        }
    }

    /// `template` (the online policy) with the averaged weights.
    pub fn policy(&self, template: &Policy) -> Result<Policy> {
        Ok(with_float_weights(
            template.clone(),
            &self.weights,
            Path::new("<weight EMA>"),
        )?)
    }

    /// Saves the averaged policy as a checkpoint without optimiser state (`latest` untouched).
    pub fn save(
        &self,
        dir: &Path,
        template: &Policy,
        run: &crate::checkpoint::RunState,
    ) -> Result<()> {
        Checkpoint::save_detached(dir, &self.policy(template)?, run)
            .with_context(|| format!("saving the weight EMA to {}", dir.display()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;
    use policy::PolicyConfig;

    fn tiny() -> PolicyConfig {
        PolicyConfig {
            d_model: 16,
            n_heads: 2,
            n_layers: 1,
            d_ff: 32,
            visual_tokens: 2,
            image_size: 16,
            encoder_channels: vec![4, 4],
            vocab_size: 12,
            max_instruction_len: 4,
            max_seq_len: 32,
            ..PolicyConfig::default()
        }
    }

    #[test]
    fn ema_follows_the_hand_computed_recursion() {
        let device = Device::flex();
        let (a, b) = (
            Policy::new(&tiny(), &device).unwrap(),
            Policy::new(&tiny(), &device).unwrap(),
        );
        let mut ema = WeightEma::new(&a, 0.75);
        ema.update(&b);
        ema.update(&b);
        // a · 0.75² + b · (1 − 0.75²) after two updates towards b.
        let got = float_weights(&ema.policy(&a).unwrap());
        let (wa, wb) = (float_weights(&a), float_weights(&b));
        let mut differ = false;
        for ((g, x), y) in got.iter().zip(&wa).zip(&wb) {
            for ((g, x), y) in g.values.iter().zip(&x.values).zip(&y.values) {
                let want = 0.5625 * x + 0.4375 * y;
                assert!((g - want).abs() < 1e-6, "{}: {g} vs {want}", x);
                differ |= x != y;
            }
        }
        assert!(differ, "the two policies must differ");
        // Saved and resumed, the average goes on unchanged.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ema");
        ema.save(&path, &a, &crate::checkpoint::RunState::default())
            .unwrap();
        let mut again = WeightEma::resume(&path, 0.75, &a).unwrap();
        again.update(&a);
        ema.update(&a);
        let (x, y) = (
            float_weights(&ema.policy(&a).unwrap()),
            float_weights(&again.policy(&a).unwrap()),
        );
        for (x, y) in x.iter().zip(&y) {
            assert_eq!(x.values, y.values, "{}", x.name);
        }
    }
}
