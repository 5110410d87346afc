//! Data-parallel gradients inside the learner: a batch is cut into a fixed number of shards,
//! each shard's loss is back-propagated on its own thread through its own autodiff graph (a
//! fork of the policy: the same parameter ids on fresh leaves), and the gradients are summed in
//! shard order.
//!
//! Why: burn-flex runs an op on one core except for large matmuls, so a whole-batch step keeps
//! about 1.3 of 2 cores busy (BENCHMARKS.md, "Learner"); shards on their own threads keep every
//! core busy. burn's autodiff serialises graphs that share nodes under one lock, hence the fork.
//!
//! Each shard's loss must be scaled by its share of the batch so the sum is the whole batch's
//! gradient (see [`crate::grpo::policy_loss`]). The result depends on the shard count (float
//! summation order, per-shard padding) but never on the machine's cores: every shard is its own
//! thread however many cores there are, so a config gives the same run on any machine.

use std::ops::Range;

use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::tensor::Tensor;

use crate::error::Result;
use policy::Policy;

/// Cuts `weights.len()` items into at most `shards` contiguous ranges of near-equal item
/// counts, in order, such that every range holds some weight (items of weight 0 carry no loss
/// and join a neighbour). Returns no range when the total weight is 0.
pub fn shard_ranges(weights: &[usize], shards: usize) -> Vec<Range<usize>> {
    let n = weights.len();
    let k = shards.clamp(1, n.max(1));
    let mut out: Vec<Range<usize>> = Vec::with_capacity(k);
    // Where the next range starts: past the last range, or at a weightless head it absorbs.
    let mut start = 0;
    for i in 0..k {
        let end = (i + 1) * n / k;
        if weights[i * n / k..end].iter().any(|&w| w > 0) {
            out.push(start..end);
            start = end;
        } else if let Some(last) = out.last_mut() {
            last.end = end;
            start = end;
        }
    }
    out
}

/// Runs `loss` on every part (one per shard, in order) and returns the summed gradients of the
/// returned loss tensors with the parts' side results in order.
///
/// One part runs on the caller's thread through `policy` itself, exactly as an unsharded step;
/// several run on scoped threads, each through its own fork of `policy`.
pub fn sharded_gradients<T, R, F>(
    policy: &Policy,
    parts: Vec<T>,
    loss: F,
) -> Result<(GradientsParams, Vec<R>)>
where
    T: Send,
    R: Send,
    F: Fn(&Policy, T) -> Result<(Tensor<1>, R)> + Sync,
{
    if parts.len() <= 1 {
        let Some(part) = parts.into_iter().next() else {
            return Ok((GradientsParams::new(), Vec::new()));
        };
        let (l, r) = loss(policy, part)?;
        return Ok((GradientsParams::from_grads(l.backward(), policy), vec![r]));
    }
    let device = policy.device();
    let results: Vec<Result<(GradientsParams, R)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = parts
            .into_iter()
            .map(|part| {
                let shard = policy.clone().fork(&device);
                let loss = &loss;
                scope.spawn(move || -> Result<(GradientsParams, R)> {
                    let (l, r) = loss(&shard, part)?;
                    Ok((GradientsParams::from_grads(l.backward(), &shard), r))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            })
            .collect()
    });
    let mut acc = GradientsAccumulator::<Policy>::new();
    let mut side = Vec::with_capacity(results.len());
    for r in results {
        let (g, s) = r?;
        acc.accumulate(policy, g);
        side.push(s);
    }
    Ok((acc.grads(), side))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::{ModuleVisitor, Param};
    use burn::tensor::Device;

    use policy::actions::END_OF_TURN;
    use policy::{PolicyConfig, Sequence};

    #[test]
    fn ranges_are_contiguous_near_equal_and_skip_weightless_items() {
        assert_eq!(shard_ranges(&[1; 8], 2), vec![0..4, 4..8]);
        assert_eq!(shard_ranges(&[1; 7], 3), vec![0..2, 2..4, 4..7]);
        // More shards than items: one item each.
        assert_eq!(shard_ranges(&[1; 2], 4), vec![0..1, 1..2]);
        assert_eq!(shard_ranges(&[1; 5], 1), vec![0..5]);
        // A weightless middle range joins the previous one, a weightless head the next one.
        assert_eq!(shard_ranges(&[1, 1, 0, 0, 1, 1], 3), vec![0..4, 4..6]);
        assert_eq!(shard_ranges(&[0, 0, 1, 1], 2), vec![0..4]);
        assert_eq!(shard_ranges(&[0, 0, 0], 2), Vec::<Range<usize>>::new());
        assert_eq!(shard_ranges(&[], 2), Vec::<Range<usize>>::new());
    }

    struct Flat<'a> {
        grads: &'a GradientsParams,
        out: Vec<f32>,
    }

    impl ModuleVisitor for Flat<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(param.id) {
                self.out
                    .extend(g.into_data().try_into_vec_as::<f32>().expect("f32"));
            }
        }
    }

    fn flat(policy: &Policy, grads: &GradientsParams) -> Vec<f32> {
        let mut v = Flat {
            grads,
            out: Vec::new(),
        };
        policy.visit(&mut v);
        v.out
    }

    #[test]
    fn shards_sum_to_the_whole_batch_gradient() {
        let config = PolicyConfig::tiny_for_tests();
        let policy = Policy::new(&config, &Device::flex().autodiff()).expect("policy");
        let frames: Vec<Vec<u8>> = (0..10)
            .map(|i| {
                (0..config.frame_bytes())
                    .map(|p| (p * 7 + i * 31) as u8)
                    .collect()
            })
            .collect();
        // Five episodes of two turns, of different lengths (so shards pad differently).
        let seqs: Vec<(Sequence, Vec<&[u8]>)> = (0..5)
            .map(|e| {
                let instruction: Vec<u32> = (1..4 + e as u32).collect();
                let turns = vec![vec![1, END_OF_TURN], vec![(e % 3) as u32; 1 + e % 2]];
                let seq = Sequence::multi_turn(&instruction, &[0, 1], &turns);
                (seq, vec![&frames[2 * e][..], &frames[2 * e + 1][..]])
            })
            .collect();
        let total: f32 = seqs
            .iter()
            .map(|(s, _)| {
                s.items
                    .iter()
                    .filter(|i| matches!(i, policy::SeqItem::Action(_)))
                    .count() as f32
            })
            .sum();
        let weights = vec![1; seqs.len()];
        let run = |shards: usize| {
            let parts: Vec<_> = shard_ranges(&weights, shards)
                .into_iter()
                .map(|r| {
                    let mut batch = Vec::new();
                    let mut fr: Vec<&[u8]> = Vec::new();
                    for (s, f) in &seqs[r] {
                        let mut s = s.clone();
                        s.shift_frames(fr.len());
                        fr.extend(f.iter().copied());
                        batch.push(s);
                    }
                    (batch, fr)
                })
                .collect();
            let (grads, values) = sharded_gradients(&policy, parts, |p, (batch, fr)| {
                let out = p.forward_sequence(&batch, &fr)?;
                let loss = out.target_log_probs(1.0).sum().neg().div_scalar(total);
                let value = loss.clone().into_scalar::<f32>();
                Ok((loss, value))
            })
            .expect("gradients");
            (flat(&policy, &grads), values.iter().sum::<f32>())
        };
        let (whole, loss1) = run(1);
        assert!(whole.iter().any(|g| g.abs() > 1e-4), "a real gradient");
        for shards in [2, 3, 5] {
            let (g, loss) = run(shards);
            assert_eq!(g.len(), whole.len(), "{shards} shards: every parameter");
            let max = whole
                .iter()
                .zip(&g)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(max < 1e-5, "{shards} shards: max |Δgrad| {max}");
            assert!(
                (loss - loss1).abs() < 1e-5,
                "{shards} shards: loss {loss} vs {loss1}"
            );
        }
        // The same shard count twice gives bit-identical gradients (threads finish in any order).
        assert_eq!(run(3).0, run(3).0);
    }
}
