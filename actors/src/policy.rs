//! The actor network's forward pass in plain Rust, from the flat weight vector the learner
//! broadcasts (layout in `cocrit_protocol::layout`). A test in the learner pins it to the
//! tch forward pass.

use cocrit_protocol::layout::{Activation, ActorLayout};
use cocrit_protocol::messages::{MessageError, WeightsHeader};

/// A deterministic policy mu(s) with its weights and the version they came with.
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
        }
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

    /// mu(obs), written into `action` (each component in [-1, 1] by the final tanh).
    pub fn act(&mut self, obs: &[f32], action: &mut [f32]) {
        let [l1, l2, l3] = self.layout.layers();
        let (p1, rest) = self.params.split_at(l1.0 * l1.1 + l1.1);
        let (p2, p3) = rest.split_at(l2.0 * l2.1 + l2.1);
        dense(p1, obs, &mut self.hidden_a, l1.2);
        dense(p2, &self.hidden_a, &mut self.hidden_b, l2.2);
        dense(p3, &self.hidden_b, action, l3.2);
    }
}

/// out = act(W x + b) with `params` = [W (out x in, row-major), b (out)].
fn dense(params: &[f32], input: &[f32], out: &mut [f32], activation: Activation) {
    let n_in = input.len();
    let (weights, bias) = params.split_at(n_in * out.len());
    for ((o, row), b) in out.iter_mut().zip(weights.chunks_exact(n_in)).zip(bias) {
        let z = dot(row, input) + b;
        *o = match activation {
            Activation::Relu => z.max(0.0),
            Activation::Tanh => z.tanh(),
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

    #[test]
    fn closed_form_on_a_tiny_network() {
        // obs 2, hidden 2, act 1, hand-set weights.
        let layout = ActorLayout { obs_dim: 2, hidden: 2, act_dim: 1 };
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
    fn load_rejects_foreign_layouts() {
        let layout = ActorLayout { obs_dim: 3, hidden: 4, act_dim: 2 };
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
