//! Advantage actor-critic (Mnih et al. 2016), synchronous: one gradient step per iteration over
//! every actor's segment (see `rollout`):
//!
//!   L_pi = -mean A_t log pi(a_t|s_t)          (A_t as estimated, no gradient through it)
//!   L_V  = mean (R_t - V(s_t))^2
//!   L    = L_pi - c_H H(pi) + c_V L_V
//!
//! with the gradient's global norm clipped and Adam (settings in `[a2c]`: the paper's entropy
//! beta 1e-3, SB3's defaults otherwise; SB3's A2C steps with RMSprop where this one uses Adam).

pub mod config;

use super::actor_value::{ActorValue, OnPolicyFigures};
use super::rollout::Rollout;
use super::OnPolicy;
use cocrit_protocol::config::LearnerSection;
use config::A2cConfig;
use cocrit_protocol::ActorLayout;
use tch::{Device, Kind, Tensor};

pub struct A2c {
    pub nets: ActorValue,
    settings: A2cConfig,
}

impl A2c {
    pub fn new(device: Device, layout: ActorLayout, learner: &LearnerSection, settings: &A2cConfig) -> Self {
        Self { nets: ActorValue::new(device, layout, learner, settings.learning_rate, settings.initial_log_std, settings.max_grad_norm), settings: settings.clone() }
    }

    /// (total, policy, value, entropy) losses over the whole rollout.
    pub fn losses(&self, rollout: &Rollout) -> (Tensor, Tensor, Tensor, Tensor) {
        let mut advantages = rollout.advantages.shallow_clone();
        if self.settings.normalize_advantages && rollout.len > 1 {
            advantages = (&advantages - advantages.mean(Kind::Float)) / (advantages.std(true) + 1e-8);
        }
        let (log_probs, log_std) = self.nets.log_prob(&rollout.obs, &rollout.actions);
        let policy = -(advantages * log_probs).mean(Kind::Float);
        let value = super::mse(&self.nets.value.forward(&rollout.obs), &rollout.returns);
        let entropy = super::gaussian::entropy(&log_std);
        let total = &policy - &entropy * self.settings.entropy_coef + &value * self.settings.value_coef;
        (total, policy, value, entropy)
    }

    /// One clipped Adam step on both networks.
    pub fn update(&mut self, rollout: &Rollout) -> OnPolicyFigures {
        let (total, policy, value, _) = self.losses(rollout);
        let grad_norm = self.nets.descend(&total);
        let entropy = tch::no_grad(|| super::gaussian::entropy(self.nets.actor.mlp.log_std().expect("a Gaussian actor")));
        OnPolicyFigures { policy_loss: policy.detach(), value_loss: value.detach(), entropy, grad_norm: grad_norm.detach(), approx_kl: None, clip_fraction: None, gradient_steps: 1 }
    }
}

impl OnPolicy for A2c {
    fn update(&mut self, rollout: &Rollout, _rng: &mut dyn rand::RngCore) -> OnPolicyFigures {
        A2c::update(self, rollout)
    }

    fn nets(&self) -> &ActorValue {
        &self.nets
    }

    fn nets_mut(&mut self) -> &mut ActorValue {
        &mut self.nets
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::Checkpointed;
    use cocrit_protocol::messages::SegmentStep;
    use cocrit_protocol::PolicyHead;

    #[test]
    fn the_loss_against_its_closed_form_and_one_step_per_update() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(14);
        let layout = ActorLayout::new(2, 16, 1).with_head(PolicyHead::Gaussian);
        let settings = A2cConfig { entropy_coef: 0.1, value_coef: 0.25, ..Default::default() };
        let mut a2c = A2c::new(Device::Cpu, layout, &LearnerSection::default(), &settings);
        // Two terminal steps: A = r - V_old.
        let (obs, actions) = ([0.5f32, -1.0, 2.0, 0.0], [0.3f32, -0.7]);
        let (rewards, values) = ([2.0f32, -1.0], [0.5f32, 0.25]);
        let mut payload = Vec::new();
        for t in 0..2 {
            SegmentStep { obs: &obs[2 * t..2 * t + 2], action: &actions[t..t + 1], reward: rewards[t], terminated: true, truncated: false, log_prob: 0.0, value: values[t], next_value: 0.0 }.append_to(&mut payload);
        }
        let r = Rollout::new([payload.as_slice()], 2, 1, 0.95, 0.95, Device::Cpu);
        let (total, policy, value, entropy) = a2c.losses(&r);
        let x = Tensor::from_slice(&obs).view([2, 2]);
        let (log_pi, v) = tch::no_grad(|| (a2c.nets.log_prob(&x, &Tensor::from_slice(&actions).view([2, 1])).0, a2c.nets.value.forward(&x)));
        let (log_pi, v) = (Vec::<f32>::try_from(log_pi.flatten(0, -1)).unwrap(), Vec::<f32>::try_from(v.flatten(0, -1)).unwrap());
        let adv = [rewards[0] - values[0], rewards[1] - values[1]];
        let expected_policy = -(adv[0] * log_pi[0] + adv[1] * log_pi[1]) / 2.0;
        let expected_value = ((rewards[0] - v[0]).powi(2) + (rewards[1] - v[1]).powi(2)) / 2.0;
        assert!((policy.double_value(&[]) - f64::from(expected_policy)).abs() < 1e-5);
        assert!((value.double_value(&[]) - f64::from(expected_value)).abs() < 1e-5, "the value's target is the return r, not V_old");
        let expected_total = policy.double_value(&[]) - 0.1 * entropy.double_value(&[]) + 0.25 * value.double_value(&[]);
        assert!((total.double_value(&[]) - expected_total).abs() < 1e-6);
        let figures = a2c.update(&r);
        assert_eq!(a2c.nets.optimizers().iter().map(|(_, o)| o.step).collect::<Vec<_>>(), [1, 1]);
        assert!(figures.approx_kl.is_none() && figures.clip_fraction.is_none());
        // A positive advantage raises the action's log-probability.
        let after = tch::no_grad(|| a2c.nets.log_prob(&x, &Tensor::from_slice(&actions).view([2, 1])).0).double_value(&[0, 0]);
        assert!(after > f64::from(log_pi[0]), "{} -> {after}", log_pi[0]);
    }
}
