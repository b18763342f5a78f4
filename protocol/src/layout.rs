//! The actor network's layout: the contract that lets the learner flatten its tch actor into
//! one `[f32]` vector and the actors rebuild the same function from it.
//!
//! Network (the paper, Section V): Linear(obs, h) ReLU, Linear(h, h) Tanh, then the head:
//! - deterministic (DDPG and its variants, TD3): Linear(h, act) Tanh, the action;
//! - squashed Gaussian (SAC): Linear(h, 2 act), no activation: the mean u and the log standard
//!   deviation of a Gaussian over pre-squash actions; the action is tanh(u + std * eps) when
//!   exploring and tanh(u) when evaluated.
//!
//! Flat order: for each layer, its weight matrix row-major as `[out][in]` (tch's own layout),
//! then its bias `[out]`.

use crate::namespace::fnv1a64;

/// Activation after a layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Relu,
    Tanh,
    Identity,
}

/// What the actor network's last layer gives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PolicyHead {
    /// The action, through a tanh.
    #[default]
    Deterministic,
    /// Mean and log standard deviation of a Gaussian squashed by tanh.
    SquashedGaussian,
}

/// The actor MLP's sizes and head.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ActorLayout {
    pub obs_dim: usize,
    pub hidden: usize,
    pub act_dim: usize,
    pub head: PolicyHead,
}

impl ActorLayout {
    /// A deterministic policy's layout.
    pub const fn new(obs_dim: usize, hidden: usize, act_dim: usize) -> Self {
        Self { obs_dim, hidden, act_dim, head: PolicyHead::Deterministic }
    }

    /// The same sizes with `head`.
    pub const fn with_head(self, head: PolicyHead) -> Self {
        Self { head, ..self }
    }

    /// Units of the last layer: the action, or the Gaussian's mean and log std.
    pub fn outputs(&self) -> usize {
        match self.head {
            PolicyHead::Deterministic => self.act_dim,
            PolicyHead::SquashedGaussian => 2 * self.act_dim,
        }
    }

    /// `(inputs, outputs, activation)` of each layer, in order.
    pub fn layers(&self) -> [(usize, usize, Activation); 3] {
        let last = match self.head {
            PolicyHead::Deterministic => Activation::Tanh,
            PolicyHead::SquashedGaussian => Activation::Identity,
        };
        [(self.obs_dim, self.hidden, Activation::Relu), (self.hidden, self.hidden, Activation::Tanh), (self.hidden, self.outputs(), last)]
    }

    /// Length of the flat parameter vector.
    pub fn param_count(&self) -> usize {
        self.layers().iter().map(|(i, o, _)| i * o + o).sum()
    }

    /// A hash of sizes, activations and parameter order, carried in every weights header.
    pub fn layout_hash(&self) -> u64 {
        let text = match self.head {
            PolicyHead::Deterministic => format!("actor-mlp/v1/relu,tanh,tanh/{}x{}x{}x{}/weight-row-major-out-in,bias", self.obs_dim, self.hidden, self.hidden, self.act_dim),
            PolicyHead::SquashedGaussian => {
                format!("actor-mlp/v1/relu,tanh,identity/{}x{}x{}x{}/squashed-gaussian-mean-then-log-std/weight-row-major-out-in,bias", self.obs_dim, self.hidden, self.hidden, self.outputs())
            }
        };
        fnv1a64(text.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn param_count_of_the_papers_network() {
        let l = ActorLayout::new(5, 256, 1);
        assert_eq!(l.param_count(), 5 * 256 + 256 + 256 * 256 + 256 + 256 + 1);
        let gaussian = l.with_head(PolicyHead::SquashedGaussian);
        assert_eq!(gaussian.param_count(), l.param_count() + 256 + 1, "a second output per action dimension");
        assert_eq!(gaussian.layers()[2], (256, 2, Activation::Identity));
    }

    #[test]
    fn hash_changes_with_any_size() {
        let l = ActorLayout::new(5, 256, 1);
        assert_ne!(l.layout_hash(), ActorLayout { obs_dim: 6, ..l }.layout_hash());
        assert_ne!(l.layout_hash(), ActorLayout { hidden: 64, ..l }.layout_hash());
        assert_ne!(l.layout_hash(), ActorLayout { act_dim: 2, ..l }.layout_hash());
        assert_ne!(l.layout_hash(), l.with_head(PolicyHead::SquashedGaussian).layout_hash());
        assert_eq!(l.layout_hash(), ActorLayout::new(5, 256, 1).layout_hash());
    }
}
