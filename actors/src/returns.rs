//! Episode bookkeeping: the undiscounted return and the maximum discounted return-to-go
//! R_t = sum_{i>=t} gamma^(i-t) r_i over the episode's steps (what Q_max is made of).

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
    fn constant_reward_approaches_geometric_sum() {
        let mut e = EpisodeRewards::default();
        for _ in 0..1000 {
            e.push(1.0);
        }
        assert!((e.max_return_to_go(0.95) - (1.0 - 0.95f64.powi(1000)) / 0.05).abs() < 1e-9);
        assert_eq!(EpisodeRewards::default().max_return_to_go(0.9), f64::NEG_INFINITY);
    }
}
