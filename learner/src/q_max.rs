//! Q_max, the overestimation solution's bound (eq. 25-27): the largest discounted
//! return-to-go of every completed episode a learned policy acted, +infinity until the first
//! such episode ends. TD targets are clipped to it: y = min(r + gamma (1 - terminated)
//! Q'(s', mu'(s')), Q_max).
//!
//! An episode with any step from the warm-up (uniform random actions before the actor had
//! learner weights) does not count: the bound is meant to be one a policy reaches, and random
//! episodes' returns are not (on half_cheetah they are negative, so they would clip every
//! target of the first learned steps below zero until a learned episode ended).

use cocrit_protocol::EpisodeSummary;
use tch::{Kind, Tensor};

/// The running Q_max of a run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QMax {
    value: f64,
}

impl Default for QMax {
    fn default() -> Self {
        Self { value: f64::INFINITY }
    }
}

impl QMax {
    /// Takes a finished episode's max_t R_t into account, unless the episode has steps from the
    /// warm-up or the figure is not finite.
    pub fn observe(&mut self, episode: &EpisodeSummary) {
        let max_discounted_return = episode.max_discounted_return;
        if episode.from_warmup != 0 || !max_discounted_return.is_finite() {
            return;
        }
        self.value = if self.value.is_infinite() { max_discounted_return } else { self.value.max(max_discounted_return) };
    }

    /// The bound: +infinity before any episode of a learned policy ended.
    pub fn value(&self) -> f64 {
        self.value
    }

    /// Targets clipped to the bound, and the share of them that were above it as a 0-dim
    /// tensor (None while there is no bound).
    pub fn clip(&self, targets: &Tensor) -> (Tensor, Option<Tensor>) {
        if self.value.is_infinite() {
            return (targets.shallow_clone(), None);
        }
        let share = targets.gt(self.value).sum(Kind::Float) / targets.numel() as f64;
        (targets.clamp_max(self.value), Some(share))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_actors::returns::EpisodeRewards;

    /// max over t of sum_{i >= t} gamma^(i-t) r_i, by brute force.
    fn brute_max_rtg(rewards: &[f64], gamma: f64) -> f64 {
        (0..rewards.len())
            .map(|t| rewards[t..].iter().enumerate().map(|(k, r)| gamma.powi(k as i32) * r).sum::<f64>())
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The summary an actor sends for an episode of `rewards`.
    fn episode(rewards: &[f64], from_warmup: bool, gamma: f64) -> EpisodeSummary {
        let mut acc = EpisodeRewards::default();
        for &r in rewards {
            acc.push(r as f32);
        }
        EpisodeSummary { max_discounted_return: acc.max_return_to_go(gamma), from_warmup: u8::from(from_warmup), length: rewards.len() as u32, ..Default::default() }
    }

    #[test]
    fn equals_the_brute_force_maximum_over_hand_made_learned_episodes() {
        let gamma = 0.95;
        // A terminated episode (negative rewards then a bonus), a truncated one, a short one.
        let episodes: [&[f64]; 3] = [&[-1.0, -1.0, 10.0], &[0.5; 50], &[2.0, -3.0]];
        let mut q = QMax::default();
        assert_eq!(q.value(), f64::INFINITY, "no bound before any episode ends");
        let mut expected = f64::NEG_INFINITY;
        for rewards in episodes {
            let summary = episode(rewards, false, gamma);
            assert!((summary.max_discounted_return - brute_max_rtg(rewards, gamma)).abs() < 1e-9);
            q.observe(&summary);
            expected = expected.max(brute_max_rtg(rewards, gamma));
            assert!((q.value() - expected).abs() < 1e-9);
        }
        assert!((q.value() - 10.0).abs() < 1e-9);
    }

    #[test]
    fn warmup_episodes_never_set_it_and_the_first_learned_episode_does() {
        let gamma = 0.95;
        let mut q = QMax::default();
        // Random episodes, one that did well by chance and one as bad as half_cheetah's, and
        // the episode in which the first weights arrived (partly random): none counts.
        for rewards in [&[5.0, 5.0][..], &[-0.5; 1000][..]] {
            q.observe(&episode(rewards, true, gamma));
            assert_eq!(q.value(), f64::INFINITY);
        }
        q.observe(&episode(&[20.0; 3], true, gamma));
        assert_eq!(q.value(), f64::INFINITY, "an episode with any warm-up step does not count");
        // The first learned episode sets the bound, below what the random episodes reached.
        q.observe(&episode(&[1.0, 1.0], false, gamma));
        assert!((q.value() - (1.0 + gamma)).abs() < 1e-9);
        q.observe(&episode(&[20.0; 3], true, gamma));
        assert!((q.value() - (1.0 + gamma)).abs() < 1e-9, "nor later");
        q.observe(&episode(&[3.0], false, gamma));
        assert!((q.value() - 3.0).abs() < 1e-9);
        q.observe(&EpisodeSummary { max_discounted_return: f64::NAN, ..Default::default() });
        assert!((q.value() - 3.0).abs() < 1e-9, "non-finite figures are ignored");
    }

    #[test]
    fn clipped_targets_never_exceed_it() {
        let mut q = QMax::default();
        let y = Tensor::from_slice(&[1.0f32, 5.0, 12.0, -4.0]).view([4, 1]);
        let (unclipped, share) = q.clip(&y);
        assert!(share.is_none());
        assert_eq!(Vec::<f32>::try_from(unclipped.flatten(0, -1)).unwrap(), vec![1.0, 5.0, 12.0, -4.0]);
        for value in [4.5, 3.0] {
            q.observe(&EpisodeSummary { max_discounted_return: value, ..Default::default() });
        }
        let (clipped, share) = q.clip(&y);
        assert_eq!(Vec::<f32>::try_from(clipped.flatten(0, -1)).unwrap(), vec![1.0, 4.5, 4.5, -4.0]);
        assert_eq!(share.unwrap().double_value(&[]), 0.5);
    }
}
