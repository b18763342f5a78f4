//! The Gaussian actor and the value network of the on-policy methods (A2C, PPO), trained as
//! one: one loss, one backward pass, the gradient's global norm clipped over both networks
//! (as SB3 clips its actor-critic policy's), then an Adam step on each. Adam works element by
//! element, so two optimizers at one learning rate are one optimizer over both networks.
//! The actors receive both: the broadcast is the actor's buffer (layers, then log std), then
//! the value network's, the protocol's layout for a Gaussian head.

use super::Checkpointed;
use crate::adam::Adam;
use crate::flat::FlatParameters;
use crate::networks::{ActorNet, Mlp, ValueNet};
use cocrit_protocol::config::LearnerSection;
use cocrit_protocol::{ActorLayout, PolicyHead};
use tch::{Device, Kind, Tensor};

/// What one on-policy update did, as 0-dim tensors (read once per log period).
#[derive(Debug)]
pub struct OnPolicyFigures {
    /// The policy-gradient loss of the last gradient step.
    pub policy_loss: Tensor,
    /// mean (R_t - V(s_t))^2 of the last gradient step.
    pub value_loss: Tensor,
    /// The policy's entropy after the update's last step.
    pub entropy: Tensor,
    /// The gradient's global norm before the clip, at the last step.
    pub grad_norm: Tensor,
    /// PPO: mean (r - 1) - log r over the last epoch's minibatches (SB3's estimate of the
    /// KL divergence from the acting policy) and the share of ratios outside the clip.
    pub approx_kl: Option<Tensor>,
    pub clip_fraction: Option<Tensor>,
    /// Gradient steps the update took (PPO: epochs x minibatches; A2C: one).
    pub gradient_steps: u64,
}

/// The two networks, their optimizers and the gradient clip.
pub struct ActorValue {
    pub actor: ActorNet,
    pub value: ValueNet,
    actor_opt: Adam,
    value_opt: Adam,
    max_grad_norm: f64,
    /// The broadcast, assembled from both buffers.
    broadcast: Vec<f32>,
}

impl ActorValue {
    /// Fresh networks of `layout`'s sizes (a Gaussian head) under `learner.init`.
    pub fn new(device: Device, layout: ActorLayout, learner: &LearnerSection, learning_rate: f64, initial_log_std: f64, max_grad_norm: f64) -> Self {
        assert_eq!(layout.head, PolicyHead::Gaussian, "the on-policy methods run a Gaussian policy");
        let actor = ActorNet::with_initial_log_std(device, layout, learner.init, initial_log_std);
        let value = ValueNet::new(device, layout.obs_dim, layout.hidden, learner.init);
        Self { actor_opt: Adam::new(&actor.mlp.flat, learning_rate), value_opt: Adam::new(&value.mlp.flat, learning_rate), actor, value, max_grad_norm, broadcast: Vec::with_capacity(layout.param_count()) }
    }

    /// log pi(actions | obs) ([rows, 1]) and the log std, with gradients.
    pub fn log_prob(&self, obs: &Tensor, actions: &Tensor) -> (Tensor, Tensor) {
        let (mean, log_std) = self.actor.mean_and_log_std(obs);
        (super::gaussian::log_prob(&mean, &log_std, actions), log_std)
    }

    /// One step down `loss` for both networks, the gradient's global norm first clipped to
    /// `max_grad_norm` (torch's `clip_grad_norm_`: scaled by max / (norm + 1e-6) where that is
    /// below 1). Returns the norm before the clip.
    pub fn descend(&mut self, loss: &Tensor) -> Tensor {
        FlatParameters::compute_gradients_jointly(loss, &mut [&mut self.actor.mlp.flat, &mut self.value.mlp.flat]);
        let (actor_grads, value_grads) = (self.actor.mlp.flat.gradients().shallow_clone(), self.value.mlp.flat.gradients().shallow_clone());
        let norm = (actor_grads.square().sum(Kind::Float) + value_grads.square().sum(Kind::Float)).sqrt();
        if self.max_grad_norm.is_finite() {
            let scale = ((&norm + 1e-6).reciprocal() * self.max_grad_norm).clamp_max(1.0);
            tch::no_grad(|| {
                let _ = actor_grads.shallow_clone().g_mul_(&scale);
                let _ = value_grads.shallow_clone().g_mul_(&scale);
            });
        }
        self.actor_opt.step(&mut self.actor.mlp.flat);
        self.value_opt.step(&mut self.value.mlp.flat);
        norm
    }

    /// The actors' parameters: the actor's buffer, then the value network's.
    pub fn broadcast_values(&mut self) -> &[f32] {
        self.broadcast.clear();
        self.broadcast.extend_from_slice(self.actor.mlp.flat.host_values());
        self.broadcast.extend_from_slice(self.value.mlp.flat.host_values());
        &self.broadcast
    }

}

/// Both networks and both optimizers; no scalars.
impl Checkpointed for ActorValue {
    fn networks(&self) -> Vec<(&'static str, &Mlp)> {
        vec![("actor", &self.actor.mlp), ("value", &self.value.mlp)]
    }

    fn networks_mut(&mut self) -> Vec<(&'static str, &mut Mlp)> {
        vec![("actor", &mut self.actor.mlp), ("value", &mut self.value.mlp)]
    }

    fn optimizers(&self) -> Vec<(&'static str, &Adam)> {
        vec![("actor", &self.actor_opt), ("value", &self.value_opt)]
    }

    fn optimizers_mut(&mut self) -> Vec<(&'static str, &mut Adam)> {
        vec![("actor", &mut self.actor_opt), ("value", &mut self.value_opt)]
    }

    fn scalars(&self) -> Vec<(&'static str, f64)> {
        Vec::new()
    }

    fn set_scalar(&mut self, name: &str, _value: f64) -> anyhow::Result<()> {
        anyhow::bail!("the on-policy methods have no state named '{name}'; they have none")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nets(max_grad_norm: f64) -> ActorValue {
        tch::manual_seed(8);
        ActorValue::new(Device::Cpu, ActorLayout::new(3, 16, 2).with_head(PolicyHead::Gaussian), &LearnerSection::default(), 1e-3, -0.5, max_grad_norm)
    }

    #[test]
    fn one_backward_pass_fills_both_gradient_buffers_as_separate_passes_would() {
        let _generator = crate::test_generator::hold();
        let mut joint = nets(f64::INFINITY);
        let obs = Tensor::randn([8, 3], (Kind::Float, Device::Cpu));
        let actions = Tensor::randn([8, 2], (Kind::Float, Device::Cpu));
        let loss = |n: &ActorValue| n.log_prob(&obs, &actions).0.mean(Kind::Float) + n.value.forward(&obs).square().mean(Kind::Float);
        FlatParameters::compute_gradients_jointly(&loss(&joint), &mut [&mut joint.actor.mlp.flat, &mut joint.value.mlp.flat]);
        let (a, v) = (joint.actor.mlp.flat.gradients().copy(), joint.value.mlp.flat.gradients().copy());
        joint.actor.mlp.flat.compute_gradients(&loss(&joint));
        joint.value.mlp.flat.compute_gradients(&loss(&joint));
        assert!(a.allclose(joint.actor.mlp.flat.gradients(), 1e-6, 1e-7, false) && v.allclose(joint.value.mlp.flat.gradients(), 1e-6, 1e-7, false));
        let log_std_grad = a.narrow(0, a.size()[0] - 2, 2);
        assert!(log_std_grad.abs().sum(Kind::Float).double_value(&[]) > 0.0, "the log std learns");
    }

    #[test]
    fn the_global_norm_is_clipped_over_both_networks() {
        let _generator = crate::test_generator::hold();
        let obs = Tensor::randn([8, 3], (Kind::Float, Device::Cpu));
        let loss = |n: &ActorValue| (n.actor.forward(&obs).sum(Kind::Float) + n.value.forward(&obs).sum(Kind::Float)) * 100.0;
        let mut clipped = nets(0.5);
        let norm = clipped.descend(&loss(&clipped)).double_value(&[]);
        assert!(norm > 0.5, "a large gradient: {norm}");
        let after = (clipped.actor.mlp.flat.gradients().square().sum(Kind::Float) + clipped.value.mlp.flat.gradients().square().sum(Kind::Float)).sqrt().double_value(&[]);
        assert!((after - 0.5 * norm / (norm + 1e-6)).abs() < 1e-5, "scaled to the limit: {after}");
        let mut free = nets(f64::INFINITY);
        let norm_free = free.descend(&loss(&free)).double_value(&[]);
        let after_free = free.actor.mlp.flat.gradients().square().sum(Kind::Float).double_value(&[]) + free.value.mlp.flat.gradients().square().sum(Kind::Float).double_value(&[]);
        assert!((after_free.sqrt() - norm_free).abs() < 1e-3 * norm_free, "no clip: the gradient as it was");
        // A gradient under the limit passes unscaled.
        let mut small = nets(1e9);
        let n = small.descend(&loss(&small)).double_value(&[]);
        let kept = (small.actor.mlp.flat.gradients().square().sum(Kind::Float) + small.value.mlp.flat.gradients().square().sum(Kind::Float)).sqrt().double_value(&[]);
        assert!((kept - n).abs() < 1e-3 * n);
    }

    #[test]
    fn the_broadcast_is_the_actor_then_the_value_network_in_the_protocols_layout() {
        let _generator = crate::test_generator::hold();
        let mut n = nets(0.5);
        let layout = n.actor.layout;
        let (actor, value) = (n.actor.flatten(), Vec::<f32>::try_from(n.value.mlp.flat.values()).unwrap());
        let sent = n.broadcast_values().to_vec();
        assert_eq!(sent.len(), layout.param_count());
        assert_eq!(&sent[..actor.len()], actor.as_slice());
        assert_eq!(&sent[actor.len()..], value.as_slice());
        assert_eq!(&sent[layout.policy_param_count()..layout.policy_param_count() + 2], &[-0.5, -0.5], "the log std after the policy's layers");
    }
}
