//! DDPG (Lillicrap et al.; Algorithm 1 of the paper): one critic and one actor step per call.
//!
//!   y      = r + gamma (1 - terminated) Q'(s', mu'(s'))          (no gradient)
//!   L_Q    = mean (y - Q(s, a))^2
//!   L_mu   = -mean Q(s, mu(s))
//!   theta' <- tau theta + (1 - tau) theta'                        (both targets)
//!
//! Time-limit truncation is not termination: those rows carry terminated = 0 and bootstrap.

use crate::networks::{ActorNet, CriticNet};
use crate::replay::Batch;
use anyhow::{Context, Result};
use cocrit_protocol::config::LearnerSection;
use cocrit_protocol::ActorLayout;
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};

/// Figures of one update.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    pub critic_loss: f64,
    pub actor_loss: f64,
    /// Mean Q(s, a) over the batch.
    pub mean_q: f64,
}

/// The TD target y = r + gamma (1 - terminated) q_next.
pub fn td_target(reward: &Tensor, terminated: &Tensor, q_next: &Tensor, gamma: f64) -> Tensor {
    reward + (1.0 - terminated) * q_next * gamma
}

/// Mean squared TD error.
pub fn critic_loss(q: &Tensor, target: &Tensor) -> Tensor {
    (q - target).square().mean(Kind::Float)
}

/// Online and target networks with their optimizers.
pub struct Ddpg {
    pub actor: ActorNet,
    pub actor_target: ActorNet,
    pub critic: CriticNet,
    pub critic_target: CriticNet,
    actor_opt: nn::Optimizer,
    critic_opt: nn::Optimizer,
    gamma: f64,
    tau: f64,
}

impl Ddpg {
    pub fn new(device: Device, layout: ActorLayout, config: &LearnerSection) -> Result<Self> {
        let actor = ActorNet::new(device, layout);
        let critic = CriticNet::new(device, layout.obs_dim, layout.act_dim, layout.hidden);
        let actor_opt = nn::Adam::default().build(&actor.mlp.vs, config.actor_lr).context("actor optimizer")?;
        let critic_opt = nn::Adam::default().build(&critic.mlp.vs, config.critic_lr).context("critic optimizer")?;
        Ok(Self {
            actor_target: actor.duplicate(),
            critic_target: critic.duplicate(),
            actor,
            critic,
            actor_opt,
            critic_opt,
            gamma: config.gamma,
            tau: config.tau,
        })
    }

    /// The TD targets of a batch with the target networks.
    pub fn targets(&self, batch: &Batch) -> Tensor {
        tch::no_grad(|| {
            let next_action = self.actor_target.forward(&batch.next_obs);
            let q_next = self.critic_target.forward(&batch.next_obs, &next_action);
            td_target(&batch.reward, &batch.terminated, &q_next, self.gamma)
        })
    }

    /// One critic step, one actor step, then both soft target updates.
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        let y = self.targets(batch);
        let q = self.critic.forward(&batch.obs, &batch.action);
        let loss_q = critic_loss(&q, &y);
        self.critic_opt.backward_step(&loss_q);

        let loss_mu = -self.critic.forward(&batch.obs, &self.actor.forward(&batch.obs)).mean(Kind::Float);
        self.actor_opt.backward_step(&loss_mu);

        self.actor_target.mlp.soft_update_from(&self.actor.mlp, self.tau);
        self.critic_target.mlp.soft_update_from(&self.critic.mlp, self.tau);
        UpdateStats { critic_loss: loss_q.double_value(&[]), actor_loss: loss_mu.double_value(&[]), mean_q: q.mean(Kind::Float).double_value(&[]) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::ReplayBuffer;
    use cocrit_protocol::messages::TransitionRow;

    #[test]
    fn td_target_closed_form_bootstraps_through_truncation() {
        let r = Tensor::from_slice(&[1.0f32, 2.0, -1.0]).view([3, 1]);
        let done = Tensor::from_slice(&[0.0f32, 1.0, 0.0]).view([3, 1]);
        let q_next = Tensor::from_slice(&[10.0f32, 10.0, 4.0]).view([3, 1]);
        let y = Vec::<f32>::try_from(td_target(&r, &done, &q_next, 0.9).flatten(0, -1)).unwrap();
        let expected = [1.0 + 0.9 * 10.0, 2.0, -1.0 + 0.9 * 4.0];
        for (a, b) in y.iter().zip(expected) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn critic_loss_is_the_mean_squared_error() {
        let q = Tensor::from_slice(&[1.0f32, 2.0, 3.0]).view([3, 1]);
        let y = Tensor::from_slice(&[0.0f32, 4.0, 3.0]).view([3, 1]);
        assert!((critic_loss(&q, &y).double_value(&[]) - 5.0 / 3.0).abs() < 1e-6);
    }

    #[test]
    fn targets_use_the_target_networks_and_updates_move_them_by_tau() {
        tch::manual_seed(1);
        let layout = ActorLayout { obs_dim: 3, hidden: 16, act_dim: 2 };
        let config = LearnerSection::default();
        let mut ddpg = Ddpg::new(Device::Cpu, layout, &config).unwrap();
        let mut buf = ReplayBuffer::new(64, 3, 2);
        let mut row = Vec::new();
        for k in 0..64 {
            row.clear();
            let x = k as f32 / 64.0;
            TransitionRow { obs: &[x, -x, 0.5], action: &[x, 0.1], reward: x, next_obs: &[x, x, 0.0], terminated: k % 5 == 0 }.append_to(&mut row);
            buf.push_row(&row);
        }
        let batch = buf.gather(&(0..64).collect::<Vec<_>>());
        let y = ddpg.targets(&batch);
        let q_next = ddpg.critic_target.forward(&batch.next_obs, &ddpg.actor_target.forward(&batch.next_obs));
        let manual = td_target(&batch.reward, &batch.terminated, &q_next, config.gamma);
        assert!(f64::try_from((&y - &manual).abs().max()).unwrap() < 1e-6);

        let before_target = ddpg.actor_target.flatten();
        ddpg.update(&batch);
        let online = ddpg.actor.flatten();
        let after_target = ddpg.actor_target.flatten();
        for ((t0, t1), o) in before_target.iter().zip(&after_target).zip(&online) {
            assert!((t1 - (config.tau as f32 * o + (1.0 - config.tau as f32) * t0)).abs() < 1e-6);
        }
    }

    #[test]
    fn critic_fits_a_constant_reward_bandit() {
        // Single-step episodes with r = 1: Q(s, a) must approach 1.
        tch::manual_seed(2);
        let layout = ActorLayout { obs_dim: 2, hidden: 32, act_dim: 1 };
        let config = LearnerSection { critic_lr: 1e-3, ..Default::default() };
        let mut ddpg = Ddpg::new(Device::Cpu, layout, &config).unwrap();
        let mut buf = ReplayBuffer::new(256, 2, 1);
        let mut row = Vec::new();
        for k in 0..256 {
            row.clear();
            let x = (k as f32 / 128.0) - 1.0;
            TransitionRow { obs: &[x, 1.0], action: &[-x], reward: 1.0, next_obs: &[0.0, 0.0], terminated: true }.append_to(&mut row);
            buf.push_row(&row);
        }
        let batch = buf.gather(&(0..256).collect::<Vec<_>>());
        let mut stats = UpdateStats::default();
        for _ in 0..300 {
            stats = ddpg.update(&batch);
        }
        assert!(stats.critic_loss < 1e-3, "{stats:?}");
        assert!((stats.mean_q - 1.0).abs() < 0.05, "{stats:?}");
    }
}
