//! Exploration noise eta_t added to mu(s) during training: Gaussian (default) or
//! Ornstein-Uhlenbeck, the two options of `../shared/PAPER.md`.

use cocrit_protocol::config::{ActorSection, NoiseKind};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// Per-dimension exploration noise with the state an OU process needs.
#[derive(Debug, Clone)]
pub struct Noise {
    kind: NoiseKind,
    sigma: f32,
    theta: f32,
    state: Vec<f32>,
}

impl Noise {
    pub fn new(config: &ActorSection, act_dim: usize) -> Self {
        let sigma = match config.noise {
            NoiseKind::Gaussian => config.noise_sigma,
            NoiseKind::Ou => config.ou_sigma,
        } as f32;
        Self { kind: config.noise, sigma, theta: config.ou_theta as f32, state: vec![0.0; act_dim] }
    }

    /// Starts a new episode (the OU process returns to 0).
    pub fn reset(&mut self) {
        self.state.fill(0.0);
    }

    /// Adds noise to `action` in place and clips it to [-1, 1].
    pub fn perturb<R: Rng>(&mut self, action: &mut [f32], rng: &mut R) {
        for (a, x) in action.iter_mut().zip(self.state.iter_mut()) {
            let n: f32 = StandardNormal.sample(rng);
            let eta = match self.kind {
                NoiseKind::Gaussian => self.sigma * n,
                NoiseKind::Ou => {
                    // x_{t+1} = x_t + theta (0 - x_t) + sigma N(0, 1)   (unit time step)
                    *x += -self.theta * *x + self.sigma * n;
                    *x
                }
            };
            *a = (*a + eta).clamp(-1.0, 1.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn sample(kind: NoiseKind, n: usize) -> Vec<f32> {
        let config = ActorSection { noise: kind, ..Default::default() };
        let mut noise = Noise::new(&config, 1);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        (0..n)
            .map(|_| {
                let mut a = [0.0];
                noise.perturb(&mut a, &mut rng);
                a[0]
            })
            .collect()
    }

    #[test]
    fn gaussian_has_the_configured_spread_and_no_memory() {
        let xs = sample(NoiseKind::Gaussian, 20_000);
        let mean = xs.iter().sum::<f32>() / xs.len() as f32;
        let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / xs.len() as f32).sqrt();
        assert!(mean.abs() < 0.005, "{mean}");
        assert!((std - 0.1).abs() < 0.005, "{std}");
        let lag1: f32 = xs.windows(2).map(|w| w[0] * w[1]).sum::<f32>() / xs.len() as f32;
        assert!(lag1.abs() < 0.001, "{lag1}");
    }

    #[test]
    fn ou_is_correlated_with_stationary_spread() {
        // Stationary std of x += -theta x + sigma n is sigma / sqrt(1 - (1 - theta)^2) = 0.3787,
        // beyond the clip, so look at the lag-1 correlation: 1 - theta = 0.85.
        let config = ActorSection { noise: NoiseKind::Ou, ..Default::default() };
        let mut noise = Noise::new(&config, 1);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut xs = Vec::new();
        for _ in 0..50_000 {
            let mut a = [0.0];
            noise.perturb(&mut a, &mut rng);
            xs.push(noise.state[0]);
        }
        let var = xs.iter().map(|x| x * x).sum::<f32>() / xs.len() as f32;
        let cov = xs.windows(2).map(|w| w[0] * w[1]).sum::<f32>() / xs.len() as f32;
        assert!((cov / var - 0.85).abs() < 0.02, "{}", cov / var);
        assert!((var.sqrt() - 0.3787).abs() < 0.03, "{}", var.sqrt());
    }

    #[test]
    fn perturbed_actions_stay_in_bounds() {
        let config = ActorSection { noise_sigma: 5.0, ..Default::default() };
        let mut noise = Noise::new(&config, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..1000 {
            let mut a = [0.9, -0.9, 0.0];
            noise.perturb(&mut a, &mut rng);
            assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
        }
    }
}
