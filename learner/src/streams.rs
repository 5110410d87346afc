//! The learner's random streams. Every draw that decides what the learner trains on comes from
//! a stream of its own, derived from the run seed, a purpose and an index (the IL step or the
//! RL iteration), so that no two purposes ever share a stream, and a resumed run draws exactly
//! what the uninterrupted run drew (nothing depends on how many draws came before).

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

/// What a stream is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Purpose {
    /// The demonstrations of an IL step's batch.
    IlBatch,
    /// An RL batch's prompts and rollout seeds.
    RlBatch,
    /// The shuffle of an RL iteration's trajectories into mini-batches.
    RlShuffle,
    /// The training episodes a DAgger round rolls out.
    DaggerRound,
    /// The labelled episodes of a DAgger step's batch.
    DaggerBatch,
}

impl Purpose {
    /// A distinct constant per purpose (never reuse a retired one: that would repeat a stream).
    const fn tag(self) -> u64 {
        match self {
            Purpose::IlBatch => 0x696c_5f62_6174_6368,   // "il_batch"
            Purpose::RlBatch => 0x726c_5f62_6174_6368,   // "rl_batch"
            Purpose::RlShuffle => 0x726c_5f73_6875_6666, // "rl_shuff"
            Purpose::DaggerRound => 0x6461_675f_726f_756e, // "dag_roun"
            Purpose::DaggerBatch => 0x6461_675f_6261_7463, // "dag_batc"
        }
    }
}

/// SplitMix64's finaliser: a bijection of u64 that scatters nearby inputs.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The stream of `purpose` at `index` (an IL step, an RL iteration) of the run seeded `seed`.
pub fn stream(seed: u64, purpose: Purpose, index: u64) -> Pcg64Mcg {
    let hi = mix(mix(seed) ^ purpose.tag());
    let lo = mix(hi ^ mix(index));
    let state = (u128::from(hi) << 64) | u128::from(lo);
    Pcg64Mcg::from_seed(state.to_le_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn draws(mut r: Pcg64Mcg) -> Vec<u64> {
        (0..8).map(|_| r.random()).collect()
    }

    #[test]
    fn streams_are_reproducible_and_distinct_per_purpose_seed_and_index() {
        let base = draws(stream(0, Purpose::RlBatch, 1));
        assert_eq!(base, draws(stream(0, Purpose::RlBatch, 1)));
        let others = [
            stream(0, Purpose::RlShuffle, 1),
            stream(0, Purpose::IlBatch, 1),
            stream(1, Purpose::RlBatch, 1),
            stream(0, Purpose::RlBatch, 2),
            stream(0, Purpose::RlBatch, 0),
        ];
        for o in others {
            let o = draws(o);
            assert!(
                o.iter().all(|v| !base.contains(v)),
                "a stream shares draws with another: {base:?} {o:?}"
            );
        }
    }

    #[test]
    fn the_batch_and_shuffle_streams_of_an_iteration_differ() {
        // They once were seeded by the same expression, so shuffles followed the prompts.
        for seed in 0..4 {
            for it in 1..50 {
                assert_ne!(
                    draws(stream(seed, Purpose::RlBatch, it)),
                    draws(stream(seed, Purpose::RlShuffle, it))
                );
            }
        }
    }
}
