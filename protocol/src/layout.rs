//! The actor network's layout: the contract that lets the learner flatten its tch actor into
//! one `[f32]` vector and the actors rebuild the same function from it.
//!
//! Network (the paper, Section V): Linear(obs, h) ReLU, Linear(h, h) Tanh, Linear(h, act) Tanh.
//! Flat order: for each layer, its weight matrix row-major as `[out][in]` (tch's own layout),
//! then its bias `[out]`.

use crate::namespace::fnv1a64;

/// Activation after a layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Relu,
    Tanh,
}

/// The actor MLP's sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ActorLayout {
    pub obs_dim: usize,
    pub hidden: usize,
    pub act_dim: usize,
}

impl ActorLayout {
    pub const ACTIVATIONS: [Activation; 3] = [Activation::Relu, Activation::Tanh, Activation::Tanh];

    /// `(inputs, outputs, activation)` of each layer, in order.
    pub fn layers(&self) -> [(usize, usize, Activation); 3] {
        let [a1, a2, a3] = Self::ACTIVATIONS;
        [(self.obs_dim, self.hidden, a1), (self.hidden, self.hidden, a2), (self.hidden, self.act_dim, a3)]
    }

    /// Length of the flat parameter vector.
    pub fn param_count(&self) -> usize {
        self.layers().iter().map(|(i, o, _)| i * o + o).sum()
    }

    /// A hash of sizes, activations and parameter order, carried in every weights header.
    pub fn layout_hash(&self) -> u64 {
        let text = format!(
            "actor-mlp/v1/relu,tanh,tanh/{}x{}x{}x{}/weight-row-major-out-in,bias",
            self.obs_dim, self.hidden, self.hidden, self.act_dim
        );
        fnv1a64(text.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn param_count_of_the_papers_network() {
        let l = ActorLayout { obs_dim: 5, hidden: 256, act_dim: 1 };
        assert_eq!(l.param_count(), 5 * 256 + 256 + 256 * 256 + 256 + 256 + 1);
    }

    #[test]
    fn hash_changes_with_any_size() {
        let l = ActorLayout { obs_dim: 5, hidden: 256, act_dim: 1 };
        assert_ne!(l.layout_hash(), ActorLayout { obs_dim: 6, ..l }.layout_hash());
        assert_ne!(l.layout_hash(), ActorLayout { hidden: 64, ..l }.layout_hash());
        assert_ne!(l.layout_hash(), ActorLayout { act_dim: 2, ..l }.layout_hash());
        assert_eq!(l.layout_hash(), ActorLayout { obs_dim: 5, hidden: 256, act_dim: 1 }.layout_hash());
    }
}
