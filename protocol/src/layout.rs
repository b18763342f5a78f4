//! The actor network's layout: the contract that lets the learner flatten its tch actor into
//! one `[f32]` vector and the actors rebuild the same function from it.
//!
//! Network (the paper, Section V): Linear(obs, h) ReLU, Linear(h, h) Tanh, then the head:
//! - deterministic (DDPG and its variants, TD3): Linear(h, act) Tanh, the action;
//! - squashed Gaussian (SAC): Linear(h, 2 act), no activation: the mean u and the log standard
//!   deviation of a Gaussian over pre-squash actions; the action is tanh(u + std * eps) when
//!   exploring and tanh(u) when evaluated;
//! - Gaussian with a state-independent log standard deviation (A2C, PPO): Linear(h, act), no
//!   activation: the mean u of a Gaussian over actions, whose log std is a parameter of its own
//!   (one per action dimension); the env receives the sample clipped to [-1, 1] when exploring
//!   and clip(u) when evaluated. These actors also estimate state values, so the value network
//!   travels with the policy: Linear(obs, h) ReLU, Linear(h, h) Tanh, Linear(h, 1).
//!
//! Flat order: for each layer, its weight matrix row-major as `[out][in]` (tch's own layout),
//! then its bias `[out]`; a Gaussian policy's layers are followed by its log std `[act]` and
//! the value network's layers.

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
    /// The mean of a Gaussian whose log standard deviation does not depend on the state, with
    /// a value network beside it.
    Gaussian,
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

    /// Units of the policy's last layer: the action, the squashed Gaussian's mean and log std,
    /// or the Gaussian's mean.
    pub fn outputs(&self) -> usize {
        match self.head {
            PolicyHead::Deterministic | PolicyHead::Gaussian => self.act_dim,
            PolicyHead::SquashedGaussian => 2 * self.act_dim,
        }
    }

    /// `(inputs, outputs, activation)` of each of the policy's layers, in order.
    pub fn layers(&self) -> [(usize, usize, Activation); 3] {
        let last = match self.head {
            PolicyHead::Deterministic => Activation::Tanh,
            PolicyHead::SquashedGaussian | PolicyHead::Gaussian => Activation::Identity,
        };
        [(self.obs_dim, self.hidden, Activation::Relu), (self.hidden, self.hidden, Activation::Tanh), (self.hidden, self.outputs(), last)]
    }

    /// The value network's layers, where the actors run one (a Gaussian policy's).
    pub fn value_layers(&self) -> Option<[(usize, usize, Activation); 3]> {
        (self.head == PolicyHead::Gaussian).then_some([(self.obs_dim, self.hidden, Activation::Relu), (self.hidden, self.hidden, Activation::Tanh), (self.hidden, 1, Activation::Identity)])
    }

    /// Parameters of the policy's layers: where a Gaussian policy's log std begins.
    pub fn policy_param_count(&self) -> usize {
        dense_params(&self.layers())
    }

    /// Entries of the state-independent log std (a Gaussian policy's), 0 otherwise.
    pub fn log_std_len(&self) -> usize {
        if self.head == PolicyHead::Gaussian { self.act_dim } else { 0 }
    }

    /// Length of the flat parameter vector: the policy, then its log std and value network
    /// where it has them.
    pub fn param_count(&self) -> usize {
        self.policy_param_count() + self.log_std_len() + self.value_layers().map_or(0, |l| dense_params(&l))
    }

    /// A hash of sizes, activations and parameter order, carried in every weights header.
    pub fn layout_hash(&self) -> u64 {
        let text = match self.head {
            PolicyHead::Deterministic => format!("actor-mlp/v1/relu,tanh,tanh/{}x{}x{}x{}/weight-row-major-out-in,bias", self.obs_dim, self.hidden, self.hidden, self.act_dim),
            PolicyHead::SquashedGaussian => {
                format!("actor-mlp/v1/relu,tanh,identity/{}x{}x{}x{}/squashed-gaussian-mean-then-log-std/weight-row-major-out-in,bias", self.obs_dim, self.hidden, self.hidden, self.outputs())
            }
            PolicyHead::Gaussian => format!(
                "actor-mlp/v1/relu,tanh,identity/{}x{}x{}x{}/gaussian-mean,log-std[{}],value-mlp-relu,tanh,identity-{}x{}x{}x1/weight-row-major-out-in,bias",
                self.obs_dim, self.hidden, self.hidden, self.act_dim, self.act_dim, self.obs_dim, self.hidden, self.hidden
            ),
        };
        fnv1a64(text.as_bytes())
    }
}

/// Weights and biases of dense layers of `(inputs, outputs, _)`.
fn dense_params(layers: &[(usize, usize, Activation)]) -> usize {
    layers.iter().map(|(i, o, _)| i * o + o).sum()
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
        assert_eq!(gaussian.value_layers(), None);
    }

    #[test]
    fn a_gaussian_policy_carries_its_log_std_and_value_network() {
        let l = ActorLayout::new(5, 256, 2).with_head(PolicyHead::Gaussian);
        let policy = 5 * 256 + 256 + 256 * 256 + 256 + 256 * 2 + 2;
        let value = 5 * 256 + 256 + 256 * 256 + 256 + 256 + 1;
        assert_eq!(l.policy_param_count(), policy);
        assert_eq!(l.log_std_len(), 2);
        assert_eq!(l.param_count(), policy + 2 + value);
        assert_eq!(l.layers()[2], (256, 2, Activation::Identity), "the mean, no squashing");
        assert_eq!(l.value_layers().unwrap()[2], (256, 1, Activation::Identity));
        assert_eq!(ActorLayout::new(5, 256, 2).log_std_len(), 0);
    }

    #[test]
    fn hash_changes_with_any_size() {
        let l = ActorLayout::new(5, 256, 1);
        assert_ne!(l.layout_hash(), ActorLayout { obs_dim: 6, ..l }.layout_hash());
        assert_ne!(l.layout_hash(), ActorLayout { hidden: 64, ..l }.layout_hash());
        assert_ne!(l.layout_hash(), ActorLayout { act_dim: 2, ..l }.layout_hash());
        assert_ne!(l.layout_hash(), l.with_head(PolicyHead::SquashedGaussian).layout_hash());
        assert_ne!(l.layout_hash(), l.with_head(PolicyHead::Gaussian).layout_hash());
        assert_ne!(l.with_head(PolicyHead::SquashedGaussian).layout_hash(), l.with_head(PolicyHead::Gaussian).layout_hash());
        assert_eq!(l.layout_hash(), ActorLayout::new(5, 256, 1).layout_hash());
    }
}
