//! Episode bookkeeping: the undiscounted return and the maximum discounted return-to-go
//! R_t = sum_{i>=t} gamma^(i-t) r_i over the episode's steps (what Q_max is made of), and how
//! many steps before a cut a return-to-go still stands for the value of its state.

/// Largest weight gamma^h the rewards beyond a cut h steps ahead may have for a return-to-go
/// to count as the value of its state (the overestimation probe's horizon).
pub const MISSING_TAIL_WEIGHT: f64 = 0.01;

/// The fewest steps h before a cut with gamma^h < [`MISSING_TAIL_WEIGHT`]: 90 for gamma
/// 0.95. None when no horizon is long enough (gamma = 1, or so close to 1 that h passes a
/// million steps).
pub fn full_horizon(gamma: f64) -> Option<usize> {
    let mut weight = 1.0;
    for h in 1..=1_000_000 {
        weight *= gamma;
        if weight < MISSING_TAIL_WEIGHT {
            return Some(h);
        }
    }
    None
}

/// Collects one episode's rewards.
#[derive(Debug, Clone, Default)]
pub struct EpisodeRewards {
    rewards: Vec<f32>,
}

impl EpisodeRewards {
    pub fn push(&mut self, reward: f32) {
        self.rewards.push(reward);
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Sum of rewards.
    pub fn total(&self) -> f64 {
        self.rewards.iter().map(|&r| f64::from(r)).sum()
    }

    /// Discounted returns-to-go of every step, computed backwards in f64.
    pub fn returns_to_go(&self, gamma: f64) -> Vec<f64> {
        let mut out = vec![0.0; self.rewards.len()];
        let mut acc = 0.0;
        for (o, &r) in out.iter_mut().zip(&self.rewards).rev() {
            acc = f64::from(r) + gamma * acc;
            *o = acc;
        }
        out
    }

    /// max_t R_t (negative infinity for an empty episode).
    pub fn max_return_to_go(&self, gamma: f64) -> f64 {
        self.returns_to_go(gamma).into_iter().fold(f64::NEG_INFINITY, f64::max)
    }

    pub fn clear(&mut self) {
        self.rewards.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn returns_to_go_closed_form() {
        let mut e = EpisodeRewards::default();
        for r in [1.0, -2.0, 3.0] {
            e.push(r);
        }
        let g = 0.5;
        let rtg = e.returns_to_go(g);
        assert_eq!(rtg, vec![1.0 + g * (-2.0 + g * 3.0), -2.0 + g * 3.0, 3.0]);
        assert_eq!(e.max_return_to_go(g), 3.0);
        assert_eq!(e.total(), 2.0);
    }

    #[test]
    fn full_horizon_is_the_first_h_with_gamma_to_the_h_below_one_percent() {
        assert_eq!(full_horizon(0.95), Some(90));
        assert!(0.95f64.powi(89) >= MISSING_TAIL_WEIGHT && 0.95f64.powi(90) < MISSING_TAIL_WEIGHT);
        assert_eq!(full_horizon(0.99), Some(459));
        assert_eq!(full_horizon(0.0), Some(1));
        assert_eq!(full_horizon(1.0), None);
    }

    #[test]
    fn constant_reward_approaches_geometric_sum() {
        let mut e = EpisodeRewards::default();
        for _ in 0..1000 {
            e.push(1.0);
        }
        assert!((e.max_return_to_go(0.95) - (1.0 - 0.95f64.powi(1000)) / 0.05).abs() < 1e-9);
        assert_eq!(EpisodeRewards::default().max_return_to_go(0.9), f64::NEG_INFINITY);
    }
}
