//! The actor network's forward pass in plain Rust, from the flat weight vector the learner
//! broadcasts (layout in `cocrit_protocol::layout`): the deterministic policy's action, a
//! squashed Gaussian's mean action and samples, or a Gaussian's (state-independent log std)
//! mean action, samples with their log-density, and its value network's estimates. Tests in
//! the learner pin every head to the tch forward pass.

use cocrit_protocol::layout::{Activation, ActorLayout, PolicyHead};
use cocrit_protocol::messages::{MessageError, WeightsHeader};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// A policy (deterministic mu(s), or a squashed Gaussian) with its weights and the version
/// they came with.
#[derive(Debug, Clone)]
pub struct Policy {
    layout: ActorLayout,
    params: Vec<f32>,
    /// Learner update count of the loaded weights.
    pub version: u64,
    /// Learner epoch of the loaded weights.
    pub epoch: u32,
    hidden_a: Vec<f32>,
    hidden_b: Vec<f32>,
    /// The last layer's outputs (a squashed Gaussian's mean, then its log std).
    head_out: Vec<f32>,
    /// The clamp of a squashed Gaussian's log std (`[acting]`'s, from `[sac]`).
    log_std_range: (f32, f32),
}

impl Policy {
    /// A policy of `layout` with all parameters zero (version 0), to be loaded.
    pub fn new(layout: ActorLayout) -> Self {
        Self {
            layout,
            params: vec![0.0; layout.param_count()],
            version: 0,
            epoch: 0,
            hidden_a: vec![0.0; layout.hidden],
            hidden_b: vec![0.0; layout.hidden],
            head_out: vec![0.0; layout.outputs()],
            log_std_range: (-20.0, 2.0),
        }
    }

    /// The clamp of a squashed Gaussian's log standard deviation (default [-20, 2]).
    pub fn with_log_std_range(mut self, min: f64, max: f64) -> Self {
        self.log_std_range = (min as f32, max as f32);
        self
    }

    pub fn layout(&self) -> ActorLayout {
        self.layout
    }

    /// Loads weights after checking their header against this policy's layout.
    pub fn load(&mut self, header: &WeightsHeader, params: &[f32]) -> Result<(), MessageError> {
        header.validate(params, self.layout.layout_hash(), self.layout.param_count())?;
        self.params.copy_from_slice(params);
        self.version = header.version;
        self.epoch = header.learner_epoch;
        Ok(())
    }

    /// Loads raw parameters (tests and tools); panics if the length is wrong.
    pub fn load_params(&mut self, params: &[f32]) {
        self.params.copy_from_slice(params);
    }

    /// The policy's action without exploration, written into `action` (each component in
    /// [-1, 1] by the final tanh): mu(obs), or a squashed Gaussian's tanh(mean).
    pub fn act(&mut self, obs: &[f32], action: &mut [f32]) {
        self.forward(obs);
        for (a, u) in action.iter_mut().zip(&self.head_out) {
            *a = match self.layout.head {
                PolicyHead::Deterministic => *u,
                PolicyHead::SquashedGaussian => u.tanh(),
                PolicyHead::Gaussian => u.clamp(-1.0, 1.0),
            };
        }
    }

    /// A Gaussian policy's exploring action: `action` = mean + std eps, eps ~ N(0, I), not
    /// clipped (the env's input is its clip to [-1, 1]); returns the sample's log-density
    /// sum_i (-eps_i^2 / 2 - log std_i - ln(2 pi) / 2).
    pub fn sample_gaussian<R: Rng>(&mut self, obs: &[f32], action: &mut [f32], rng: &mut R) -> f32 {
        assert_eq!(self.layout.head, PolicyHead::Gaussian, "only a Gaussian policy has a state-independent log std");
        self.forward(obs);
        let start = self.layout.policy_param_count();
        let log_std = &self.params[start..start + self.layout.act_dim];
        let mut log_prob = 0.0f32;
        for ((a, u), s) in action.iter_mut().zip(&self.head_out).zip(log_std) {
            let eps: f32 = StandardNormal.sample(rng);
            *a = u + s.exp() * eps;
            log_prob += -0.5 * eps * eps - s - HALF_LN_2PI;
        }
        log_prob
    }

    /// V(obs) by the value network that comes with a Gaussian policy.
    pub fn value(&mut self, obs: &[f32]) -> f32 {
        let layers = self.layout.value_layers().expect("only a Gaussian policy comes with a value network");
        let start = self.layout.policy_param_count() + self.layout.log_std_len();
        let (p1, rest) = self.params[start..].split_at(layers[0].0 * layers[0].1 + layers[0].1);
        let (p2, p3) = rest.split_at(layers[1].0 * layers[1].1 + layers[1].1);
        let mut out = [0.0f32];
        dense(p1, obs, &mut self.hidden_a, layers[0].2);
        dense(p2, &self.hidden_a, &mut self.hidden_b, layers[1].2);
        dense(p3, &self.hidden_b, &mut out, layers[2].2);
        out[0]
    }

    /// An exploring action: a squashed Gaussian's sample tanh(mean + std eps), eps ~ N(0, I),
    /// with log std clamped; a deterministic policy's mu(obs) (its noise is added elsewhere).
    pub fn sample<R: Rng>(&mut self, obs: &[f32], action: &mut [f32], rng: &mut R) {
        if self.layout.head == PolicyHead::Deterministic {
            return self.act(obs, action);
        }
        self.forward(obs);
        let (mean, log_std) = self.head_out.split_at(self.layout.act_dim);
        let (lo, hi) = self.log_std_range;
        for ((a, u), s) in action.iter_mut().zip(mean).zip(log_std) {
            let eps: f32 = StandardNormal.sample(rng);
            *a = (u + s.clamp(lo, hi).exp() * eps).tanh();
        }
    }

    /// The policy's last layer's outputs on `obs`, into `head_out`.
    fn forward(&mut self, obs: &[f32]) {
        let [l1, l2, l3] = self.layout.layers();
        let (p1, rest) = self.params[..self.layout.policy_param_count()].split_at(l1.0 * l1.1 + l1.1);
        let (p2, p3) = rest.split_at(l2.0 * l2.1 + l2.1);
        dense(p1, obs, &mut self.hidden_a, l1.2);
        dense(p2, &self.hidden_a, &mut self.hidden_b, l2.2);
        dense(p3, &self.hidden_b, &mut self.head_out, l3.2);
    }
}

/// ln(2 pi) / 2, the Gaussian log-density's constant per dimension.
const HALF_LN_2PI: f32 = 0.918_938_5;

/// out = act(W x + b) with `params` = [W (out x in, row-major), b (out)].
fn dense(params: &[f32], input: &[f32], out: &mut [f32], activation: Activation) {
    let n_in = input.len();
    let (weights, bias) = params.split_at(n_in * out.len());
    for ((o, row), b) in out.iter_mut().zip(weights.chunks_exact(n_in)).zip(bias) {
        let z = dot(row, input) + b;
        *o = match activation {
            Activation::Relu => z.max(0.0),
            Activation::Tanh => z.tanh(),
            Activation::Identity => z,
        };
    }
}

/// Dot product with eight independent accumulators, so the compiler can vectorize it.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, ra) = (a.chunks_exact(8), a.chunks_exact(8).remainder());
    let rb = b.chunks_exact(8).remainder();
    for (x, y) in ca.zip(b.chunks_exact(8)) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn closed_form_on_a_tiny_network() {
        // obs 2, hidden 2, act 1, hand-set weights.
        let layout = ActorLayout::new(2, 2, 1);
        let mut p = Policy::new(layout);
        #[rustfmt::skip]
        let params = [
            1.0, -1.0,  0.5, 0.5,   0.0, -10.0,  // W1 rows, b1
            1.0, 0.0,   0.0, 2.0,   0.1, 0.0,    // W2 rows, b2
            1.0, -1.0,  0.2,                     // W3 row, b3
        ];
        p.load_params(&params);
        let obs = [0.3, 0.1];
        let h1 = [(0.3f32 - 0.1).max(0.0), (0.15f32 + 0.05 - 10.0).max(0.0)];
        let h2 = [(h1[0] + 0.1).tanh(), (2.0 * h1[1]).tanh()];
        let expected = (h2[0] - h2[1] + 0.2).tanh();
        let mut out = [0.0];
        p.act(&obs, &mut out);
        assert!((out[0] - expected).abs() < 1e-6, "{} vs {expected}", out[0]);
    }

    #[test]
    fn a_squashed_gaussian_acts_with_its_mean_and_samples_around_it() {
        // obs 1, hidden 1, act 1: h1 = relu(x), h2 = tanh(h1), mean = 2 h2, log std = -1.
        let layout = ActorLayout::new(1, 1, 1).with_head(PolicyHead::SquashedGaussian);
        let mut p = Policy::new(layout);
        p.load_params(&[1.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, -1.0]);
        let mean = 2.0 * 0.5f32.tanh();
        let mut out = [0.0];
        p.act(&[0.5], &mut out);
        assert!((out[0] - mean.tanh()).abs() < 1e-6, "evaluation takes tanh(mean): {}", out[0]);
        // Samples: atanh of the action is N(mean, e^-1).
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 20_000;
        let pre: Vec<f64> = (0..n)
            .map(|_| {
                p.sample(&[0.5], &mut out, &mut rng);
                assert!(out[0].abs() < 1.0);
                f64::from(out[0]).atanh()
            })
            .collect();
        let m = pre.iter().sum::<f64>() / n as f64;
        let sd = (pre.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n as f64).sqrt();
        let expected_sd = (-1.0f64).exp();
        assert!((m - f64::from(mean)).abs() < 5.0 * expected_sd / (n as f64).sqrt(), "mean {m} vs {mean}");
        assert!((sd - expected_sd).abs() < 0.01, "std {sd} vs {expected_sd}");
        // The log std is clamped to the range: 5 acts as the upper bound -3, -30 as the lower -1.
        let spread = |log_std: f32, range: (f64, f64), rng: &mut rand_chacha::ChaCha8Rng| {
            let mut p = Policy::new(layout).with_log_std_range(range.0, range.1);
            p.load_params(&[1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, log_std]);
            let mut out = [0.0];
            let mean_square = (0..4000).map(|_| { p.sample(&[0.5], &mut out, rng); f64::from(out[0]).atanh().powi(2) }).sum::<f64>() / 4000.0;
            mean_square.sqrt()
        };
        let (upper, lower) = (spread(5.0, (-20.0, -3.0), &mut rng), spread(-30.0, (-1.0, 2.0), &mut rng));
        assert!((upper / (-3f64).exp() - 1.0).abs() < 0.05 && (lower / (-1f64).exp() - 1.0).abs() < 0.05, "{upper} {lower}");
    }

    #[test]
    fn a_gaussian_acts_with_its_clipped_mean_samples_around_it_and_values_states() {
        // obs 1, hidden 1, act 2: h1 = relu(x), h2 = tanh(h1), mean = (3 h2, -h2), log std
        // (-1, 0.5); value: relu(2x), tanh(.), 4 (.) - 1.
        let layout = ActorLayout::new(1, 1, 2).with_head(PolicyHead::Gaussian);
        let mut p = Policy::new(layout);
        #[rustfmt::skip]
        let params = [1.0, 0.0,  1.0, 0.0,  3.0, -1.0, 0.0, 0.0,   -1.0, 0.5,   2.0, 0.0,  1.0, 0.0,  4.0, -1.0];
        assert_eq!(params.len(), layout.param_count());
        p.load_params(&params);
        let h2 = 0.5f32.tanh();
        let mean = [3.0 * h2, -h2];
        let mut out = [0.0; 2];
        p.act(&[0.5], &mut out);
        assert_eq!(out, [mean[0].min(1.0), mean[1]], "evaluation takes the mean, clipped to [-1, 1]");
        assert!((p.value(&[0.5]) - (4.0 * 1.0f32.tanh() - 1.0)).abs() < 1e-6);
        assert!((p.value(&[-0.5]) + 1.0).abs() < 1e-6, "relu cuts a negative input");
        // Samples: N(mean, diag(e^-1, e^0.5)^2), unclipped, each with its log-density.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let std = [(-1.0f32).exp(), 0.5f32.exp()];
        let n = 20_000;
        let (mut sums, mut squares, mut beyond) = ([0.0f64; 2], [0.0f64; 2], 0);
        for _ in 0..n {
            let log_prob = p.sample_gaussian(&[0.5], &mut out, &mut rng);
            let density: f32 = (0..2).map(|i| -0.5 * ((out[i] - mean[i]) / std[i]).powi(2) - std[i].ln() - 0.5 * (2.0 * std::f32::consts::PI).ln()).sum();
            assert!((log_prob - density).abs() < 1e-4, "{log_prob} vs {density}");
            beyond += out.iter().filter(|a| a.abs() > 1.0).count();
            for i in 0..2 {
                sums[i] += f64::from(out[i] - mean[i]);
                squares[i] += f64::from(out[i] - mean[i]).powi(2);
            }
        }
        for i in 0..2 {
            let (m, sd) = (sums[i] / n as f64, (squares[i] / n as f64).sqrt());
            assert!(m.abs() < 5.0 * f64::from(std[i]) / (n as f64).sqrt(), "dimension {i}: mean offset {m}");
            assert!((sd / f64::from(std[i]) - 1.0).abs() < 0.02, "dimension {i}: std {sd} vs {}", std[i]);
        }
        assert!(beyond > 0, "samples are not clipped");
    }

    #[test]
    fn load_rejects_foreign_layouts() {
        let layout = ActorLayout::new(3, 4, 2);
        let mut p = Policy::new(layout);
        let params = vec![0.5; layout.param_count()];
        let good = WeightsHeader { version: 9, layout_hash: layout.layout_hash(), learner_epoch: 2, param_count: params.len() as u32, ..Default::default() };
        p.load(&good, &params).unwrap();
        assert_eq!((p.version, p.epoch), (9, 2));
        let foreign = WeightsHeader { layout_hash: 1, ..good };
        assert!(p.load(&foreign, &params).is_err());
        assert!(p.load(&good, &params[1..]).is_err());
        assert_eq!(p.version, 9);
    }

    #[test]
    fn dot_handles_remainders() {
        let a: Vec<f32> = (0..19).map(|i| i as f32).collect();
        let b: Vec<f32> = (0..19).map(|i| 1.0 - i as f32 * 0.1).collect();
        let naive: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - naive).abs() < 1e-4);
    }
}
