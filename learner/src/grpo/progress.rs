//! Turn-level progress credit: an optional, dense complement to GRPO's trajectory advantage.
//!
//! GRPO gives every token of trajectory `i` the same advantage `A_i`. A failed VLN-CE episode
//! is mostly turns spent against walls or walking away from the goal, and its outcome alone
//! cannot tell those turns from the good ones of the same trajectory. With
//! `progress_weight` β > 0, turn `k` of trajectory `i` also gets a credit for the geodesic
//! progress it led to:
//!
//! ```text
//! p_ik = d_ik − d_i,k+1                geodesic metres gained by turn k (d_iK: the final one)
//! G_ik = Σ_{j ≥ k} γ^(j−k) · p_ij      discounted progress-to-go
//! C_ik = (G_ik − μ) / (σ + 1e-6)       μ, σ pooled over every turn of the group
//! A_ik = A_i + β · C_ik                the advantage of each of turn k's action tokens
//! ```
//!
//! The pooled normalisation is that of DeepSeekMath's process-supervised GRPO (§4.1.3), the
//! step reward is the distance-to-goal reduction of VLN-CE's RL baselines. Two differences
//! from DeepSeekMath: the sum is discounted, so credit stays near the turns that earned it
//! (γ = 0 credits each turn for its own progress only, γ = 1 telescopes to `d_ik − d_iK`),
//! and it is normalised after summing, so a turn's credit does not grow with the number of
//! turns after it. σ is the unbiased std and [`AdvantageNorm::MeanOnly`] drops it, as for
//! the trajectory advantage; fewer than two turns in a group, or all-equal progress, give no
//! credit. A distance the actor could not compute (negative or non-finite) gives 0 progress
//! to both turns beside it. The trajectory advantage (and so the logged one) is unchanged.

use super::{AdvantageNorm, Normalise, group_stats};

/// Geodesic progress of each turn: `d_k − d_{k+1}`, with `final_distance` after the last
/// turn; 0 where either distance is unknown (negative or non-finite).
pub fn turn_progress(distances: &[f64], final_distance: f64) -> Vec<f64> {
    let known = |d: f64| d.is_finite() && d >= 0.0;
    (0..distances.len())
        .map(|k| {
            let (a, b) = (
                distances[k],
                distances.get(k + 1).copied().unwrap_or(final_distance),
            );
            if known(a) && known(b) { a - b } else { 0.0 }
        })
        .collect()
}

/// Discounted progress-to-go `G_k = Σ_{j ≥ k} γ^(j−k) · p_j`.
pub fn progress_to_go(progress: &[f64], gamma: f64) -> Vec<f64> {
    let mut out = vec![0.0; progress.len()];
    let mut acc = 0.0;
    for k in (0..progress.len()).rev() {
        acc = progress[k] + gamma * acc;
        out[k] = acc;
    }
    out
}

/// The credits `C_ik` of one group's turns, normalised over all of them pooled.
pub fn group_turn_credits(to_go: &[Vec<f64>], norm: AdvantageNorm) -> Vec<Vec<f64>> {
    let pooled: Vec<f64> = to_go.iter().flatten().copied().collect();
    if pooled.len() < 2 {
        return to_go.iter().map(|g| vec![0.0; g.len()]).collect();
    }
    let s = group_stats(&pooled);
    to_go
        .iter()
        .map(|g| g.iter().map(|&v| norm.apply(v, s)).collect())
        .collect()
}

/// Per-turn advantages of one group: `A_i + β · C_ik` for every turn of every trajectory,
/// from each trajectory's [`turn_progress`]. With `weight` β = 0 this is `A_i` on every turn,
/// bit for bit.
pub fn turn_advantages(
    trajectory_advantages: &[f64],
    progress: &[Vec<f64>],
    weight: f64,
    gamma: f64,
    norm: AdvantageNorm,
) -> Vec<Vec<f64>> {
    debug_assert_eq!(trajectory_advantages.len(), progress.len());
    if weight == 0.0 {
        return trajectory_advantages
            .iter()
            .zip(progress)
            .map(|(&a, p)| vec![a; p.len()])
            .collect();
    }
    let to_go: Vec<Vec<f64>> = progress.iter().map(|p| progress_to_go(p, gamma)).collect();
    group_turn_credits(&to_go, norm)
        .into_iter()
        .zip(trajectory_advantages)
        .map(|(c, &a)| c.into_iter().map(|c| a + weight * c).collect())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f64], b: &[f64]) {
        assert_eq!(a.len(), b.len(), "{a:?} vs {b:?}");
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-4, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn progress_is_the_distance_gained_by_each_turn() {
        close(&turn_progress(&[10.0, 8.0, 8.5], 6.0), &[2.0, -0.5, 2.5]);
        // An unknown distance zeroes both turns beside it.
        close(
            &turn_progress(&[10.0, -1.0, 8.5, 7.0], f64::INFINITY),
            &[0.0, 0.0, 1.5, 0.0],
        );
        assert!(turn_progress(&[], 3.0).is_empty());
    }

    #[test]
    fn progress_to_go_discounts_later_turns() {
        close(&progress_to_go(&[2.0, -0.5, 2.5], 0.5), &[2.375, 0.75, 2.5]);
        close(&progress_to_go(&[2.0, -0.5, 2.5], 0.0), &[2.0, -0.5, 2.5]);
        // γ = 1 telescopes to d_k − d_final.
        let p = turn_progress(&[10.0, 8.0, 8.5], 6.0);
        close(&progress_to_go(&p, 1.0), &[4.0, 2.0, 2.5]);
    }

    #[test]
    fn credits_are_normalised_over_the_pooled_turns() {
        // Pooled [1, 2, 3, 6]: mean 3, unbiased std sqrt(14 / 3) = 2.160247.
        let c = group_turn_credits(&[vec![1.0, 2.0], vec![3.0, 6.0]], AdvantageNorm::MeanStd);
        close(&c[0], &[-0.925820, -0.462910]);
        close(&c[1], &[0.0, 1.388730]);
        let c = group_turn_credits(&[vec![1.0, 2.0], vec![3.0, 6.0]], AdvantageNorm::MeanOnly);
        close(&c[0], &[-2.0, -1.0]);
        close(&c[1], &[0.0, 3.0]);
        // One turn in the whole group, or all-equal progress: no credit.
        assert_eq!(
            group_turn_credits(&[vec![4.0], vec![]], AdvantageNorm::MeanStd),
            [vec![0.0], vec![]]
        );
        let c = group_turn_credits(&[vec![1.5, 1.5], vec![1.5]], AdvantageNorm::MeanStd);
        assert!(c.iter().flatten().all(|&v| v == 0.0), "{c:?}");
    }

    #[test]
    fn turn_advantages_add_the_weighted_credit_to_the_trajectory_advantage() {
        let trajs = [
            turn_progress(&[5.0, 4.0], 2.0),
            turn_progress(&[5.0, 5.0], 5.0),
        ];
        // β = 0: the trajectory advantage on every turn, bit for bit.
        let a = turn_advantages(&[0.7, -0.7], &trajs, 0.0, 0.7, AdvantageNorm::MeanStd);
        assert_eq!(a, [vec![0.7, 0.7], vec![-0.7, -0.7]]);
        // γ = 0: progress [1, 2] and [0, 0], pooled mean 0.75, std sqrt(2.75 / 3) = 0.957427.
        let a = turn_advantages(&[0.7, -0.7], &trajs, 0.5, 0.0, AdvantageNorm::MeanStd);
        let c = |v: f64| (v - 0.75) / 0.957427;
        close(&a[0], &[0.7 + 0.5 * c(1.0), 0.7 + 0.5 * c(2.0)]);
        close(&a[1], &[-0.7 + 0.5 * c(0.0), -0.7 + 0.5 * c(0.0)]);
    }
}
