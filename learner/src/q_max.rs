//! Q_max, the overestimation solution's bound (eq. 25-27): the largest discounted
//! return-to-go of every completed episode, +infinity until the first episode ends. TD
//! targets are clipped to it: y = min(r + gamma (1 - terminated) Q'(s', mu'(s')), Q_max).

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
    /// Takes an episode's max_t R_t into account (ignores non-finite values).
    pub fn observe(&mut self, max_discounted_return: f64) {
        if !max_discounted_return.is_finite() {
            return;
        }
        self.value = if self.value.is_infinite() { max_discounted_return } else { self.value.max(max_discounted_return) };
    }

    /// The bound: +infinity before any episode ended.
    pub fn value(&self) -> f64 {
        self.value
    }

    /// Targets clipped to the bound, and the share of them that were above it.
    pub fn clip(&self, targets: &Tensor) -> (Tensor, f64) {
        if self.value.is_infinite() {
            return (targets.shallow_clone(), 0.0);
        }
        let share = targets.gt(self.value).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
        (targets.clamp_max(self.value), share)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// max over t of sum_{i >= t} gamma^(i-t) r_i, by brute force.
    fn brute_max_rtg(rewards: &[f64], gamma: f64) -> f64 {
        (0..rewards.len())
            .map(|t| rewards[t..].iter().enumerate().map(|(k, r)| gamma.powi(k as i32) * r).sum::<f64>())
            .fold(f64::NEG_INFINITY, f64::max)
    }

    #[test]
    fn equals_the_brute_force_maximum_over_hand_made_episodes() {
        let gamma = 0.95;
        // A terminated episode (negative rewards then a bonus), a truncated one, a short one.
        let episodes: [&[f64]; 3] = [&[-1.0, -1.0, 10.0], &[0.5; 50], &[2.0, -3.0]];
        let mut q = QMax::default();
        assert_eq!(q.value(), f64::INFINITY, "no bound before any episode ends");
        let mut expected = f64::NEG_INFINITY;
        for rewards in episodes {
            let mut acc = cocrit_actors::returns::EpisodeRewards::default();
            for &r in rewards {
                acc.push(r as f32);
            }
            let max_rtg = acc.max_return_to_go(gamma);
            assert!((max_rtg - brute_max_rtg(rewards, gamma)).abs() < 1e-9);
            q.observe(max_rtg);
            expected = expected.max(brute_max_rtg(rewards, gamma));
            assert!((q.value() - expected).abs() < 1e-9);
        }
        assert!((q.value() - 10.0).abs() < 1e-9);
    }

    #[test]
    fn clipped_targets_never_exceed_it() {
        let mut q = QMax::default();
        let y = Tensor::from_slice(&[1.0f32, 5.0, 12.0, -4.0]).view([4, 1]);
        let (unclipped, share) = q.clip(&y);
        assert_eq!(share, 0.0);
        assert_eq!(Vec::<f32>::try_from(unclipped.flatten(0, -1)).unwrap(), vec![1.0, 5.0, 12.0, -4.0]);
        q.observe(4.5);
        q.observe(f64::NAN);
        q.observe(3.0);
        let (clipped, share) = q.clip(&y);
        assert_eq!(Vec::<f32>::try_from(clipped.flatten(0, -1)).unwrap(), vec![1.0, 4.5, 4.5, -4.0]);
        assert_eq!(share, 0.5);
    }
}
