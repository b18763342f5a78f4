//! TD3 (Fujimoto, van Hoof and Meger 2018, "Addressing Function Approximation Error in
//! Actor-Critic Methods", Algorithm 1), one update per call:
//!
//!   a'     = clip(mu'(s') + clip(N(0, sigma), -c, c), -1, 1)        target policy smoothing
//!   y      = r + gamma (1 - terminated) min(Q1'(s', a'), Q2'(s', a'))  clipped double Q
//!   L_Qi   = mean (y - Qi(s, a))^2                                     each critic, every step
//!   every d critic steps:
//!     L_mu   = -mean Q1(s, mu(s))
//!     theta' <- tau theta + (1 - tau) theta'                           all three targets
//!
//! sigma, c and d are `[td3]`'s (0.2, 0.5, 2); network, batch, gamma, tau and learning rates
//! the shared `[learner]` ones. Gradients by autograd.

use super::twin_critics::TwinCritics;
use super::{Algorithm, Checkpointed, descend, standard_normal};
use crate::adam::Adam;
use crate::algorithms::ddpg::td_target;
use crate::figures::UpdateFigures;
use crate::networks::{ActorNet, CriticNet, Mlp};
use crate::q_max::QMax;
use crate::replay::Batch;
use anyhow::Result;
use cocrit_protocol::ActorLayout;
use cocrit_protocol::config::{LearnerSection, Td3Section};
use tch::{Device, Kind, Tensor};

/// The actor, its target and optimizer, and the twin critics.
pub struct Td3 {
    pub actor: ActorNet,
    pub actor_target: ActorNet,
    pub twins: TwinCritics,
    actor_opt: Adam,
    gamma: f64,
    tau: f64,
    settings: Td3Section,
    /// Critic steps so far: the actor and the targets move when it is a multiple of the delay.
    pub critic_steps: u64,
}

impl Td3 {
    pub fn new(device: Device, layout: ActorLayout, config: &LearnerSection, settings: &Td3Section) -> Self {
        let actor = ActorNet::new(device, layout, config.init);
        Self {
            actor_target: actor.duplicate(),
            actor_opt: Adam::new(&actor.mlp.flat, config.actor_lr),
            actor,
            twins: TwinCritics::new(device, layout, config),
            gamma: config.gamma,
            tau: config.tau,
            settings: settings.clone(),
            critic_steps: 0,
        }
    }

    /// The smoothed target action a' for `next_obs`, with `noise` ~ N(0, 1) of its shape.
    pub fn smoothed_target_action(&self, next_obs: &Tensor, noise: &Tensor) -> Tensor {
        let c = self.settings.noise_clip;
        let smoothing = (noise * self.settings.policy_noise).clamp(-c, c);
        (self.actor_target.forward(next_obs) + smoothing).clamp(-1.0, 1.0)
    }

    /// The TD targets of a batch with the smoothing noise `noise` (no gradient).
    pub fn targets(&self, batch: &Batch, noise: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let next_action = self.smoothed_target_action(&batch.next_obs, noise);
            td_target(&batch.reward, &batch.terminated, &self.twins.target_min(&batch.next_obs, &next_action), self.gamma)
        })
    }

    /// One step of both critics on `batch`; returns the first critic's loss and mean Q.
    fn critic_step(&mut self, batch: &Batch, rng: &mut dyn rand::RngCore) -> (Tensor, Tensor) {
        let noise = standard_normal(rng, batch.size() as i64, batch.action.size()[1], batch.action.device());
        let y = self.targets(batch, &noise);
        self.critic_steps += 1;
        self.twins.step(batch, &y)
    }

    /// L_mu = -mean Q1(s, mu(s)) through the critic as it stands.
    fn actor_loss(&self, obs: &Tensor) -> Tensor {
        -self.twins.critics[0].forward(obs, &self.actor.forward(obs)).mean(Kind::Float)
    }
}

impl Algorithm for Td3 {
    /// A critic step per batch; on the delayed steps an actor step on the last batch and the
    /// soft updates of all three targets. The actor loss is reported on every update (without
    /// a step where none is due).
    fn update(&mut self, critic_batches: &[Batch], _q_max: &QMax, rng: &mut dyn rand::RngCore) -> UpdateFigures {
        let mut delayed_step_due = false;
        let mut last = None;
        for batch in critic_batches {
            last = Some(self.critic_step(batch, rng));
            delayed_step_due |= self.critic_steps.is_multiple_of(self.settings.policy_delay);
        }
        let (critic_loss, mean_q) = last.expect("at least one batch per update");
        let batch = critic_batches.last().expect("at least one batch per update");
        let actor_loss = if delayed_step_due {
            let loss = self.actor_loss(&batch.obs);
            descend(&mut self.actor.mlp, &mut self.actor_opt, &loss);
            tch::no_grad(|| self.actor_target.mlp.soft_update_from(&self.actor.mlp, self.tau));
            self.twins.soft_update(self.tau);
            loss.detach()
        } else {
            tch::no_grad(|| self.actor_loss(&batch.obs))
        };
        UpdateFigures { critic_loss, actor_loss, mean_q, target_clipped_share: None, rates: None, warmup_share: batch.warmup_share() }
    }

    fn policy(&self) -> &ActorNet {
        &self.actor
    }

    fn policy_mut(&mut self) -> &mut ActorNet {
        &mut self.actor
    }

    fn critic(&self) -> &CriticNet {
        &self.twins.critics[0]
    }

}

impl Checkpointed for Td3 {
    fn networks(&self) -> Vec<(&'static str, &Mlp)> {
        [("actor", &self.actor.mlp), ("actor_target", &self.actor_target.mlp)].into_iter().chain(self.twins.networks()).collect()
    }

    fn networks_mut(&mut self) -> Vec<(&'static str, &mut Mlp)> {
        [("actor", &mut self.actor.mlp), ("actor_target", &mut self.actor_target.mlp)].into_iter().chain(self.twins.networks_mut()).collect()
    }

    fn optimizers(&self) -> Vec<(&'static str, &Adam)> {
        [("actor", &self.actor_opt)].into_iter().chain(self.twins.optimizers()).collect()
    }

    fn optimizers_mut(&mut self) -> Vec<(&'static str, &mut Adam)> {
        [("actor", &mut self.actor_opt)].into_iter().chain(self.twins.optimizers_mut()).collect()
    }

    fn scalars(&self) -> Vec<(&'static str, f64)> {
        vec![("critic_steps", self.critic_steps as f64)]
    }

    fn set_scalar(&mut self, name: &str, value: f64) -> Result<()> {
        anyhow::ensure!(name == "critic_steps", "td3 has no state named '{name}'; it has: critic_steps");
        anyhow::ensure!(value >= 0.0 && value.fract() == 0.0 && value < 2f64.powi(53), "td3's critic_steps must be a whole number >= 0, not {value}");
        self.critic_steps = value as u64;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::testing::random_buffer;
    use crate::replay::ReplayBuffer;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn td3(seed: i64, settings: &Td3Section) -> Td3 {
        tch::manual_seed(seed);
        Td3::new(Device::Cpu, ActorLayout::new(4, 32, 2), &LearnerSection::default(), settings)
    }

    #[test]
    fn targets_take_the_twin_minimum_at_the_smoothed_clipped_target_action() {
        let _generator = crate::test_generator::hold();
        let t = td3(1, &Td3Section::default());
        let buf = random_buffer(64, 4, 2, 2);
        let batch = buf.gather(&(0..64).collect::<Vec<_>>(), Device::Cpu);
        // Noise of 3 standard deviations: 0.6 before the clip at 0.5.
        let noise = Tensor::full([64, 2], 3.0, (Kind::Float, Device::Cpu)) * Tensor::from_slice(&[1.0f32, -1.0]).view([1, 2]);
        let a = t.smoothed_target_action(&batch.next_obs, &noise);
        let mu = t.actor_target.forward(&batch.next_obs);
        let expected = (mu + Tensor::from_slice(&[0.5f32, -0.5]).view([1, 2])).clamp(-1.0, 1.0);
        assert!((&a - &expected).abs().max().double_value(&[]) < 1e-6, "the smoothing noise is clipped to +-0.5");
        assert!(a.abs().max().double_value(&[]) <= 1.0);
        let y = t.targets(&batch, &noise);
        let [q1, q2] = &t.twins.targets;
        let (q1, q2) = (q1.forward(&batch.next_obs, &a), q2.forward(&batch.next_obs, &a));
        assert!(q1.ne_tensor(&q2).any().int64_value(&[]) == 1, "two independent critics");
        let q = Vec::<f32>::try_from(q1.flatten(0, -1)).unwrap().into_iter().zip(Vec::<f32>::try_from(q2.flatten(0, -1)).unwrap()).map(|(a, b)| a.min(b));
        let (r, d) = (Vec::<f32>::try_from(batch.reward.flatten(0, -1)).unwrap(), Vec::<f32>::try_from(batch.terminated.flatten(0, -1)).unwrap());
        for (i, (q, y)) in q.zip(Vec::<f32>::try_from(y.flatten(0, -1)).unwrap()).enumerate() {
            let expected = r[i] + 0.95 * (1.0 - d[i]) * q;
            assert!((y - expected).abs() < 1e-5, "row {i}: {y} vs {expected}");
        }
    }

    #[test]
    fn the_actor_and_the_targets_move_every_policy_delay_critic_steps() {
        let _generator = crate::test_generator::hold();
        let buf = random_buffer(256, 4, 2, 3);
        let batch = buf.gather(&(0..128).collect::<Vec<_>>(), Device::Cpu);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for delay in [1u64, 2, 3] {
            let mut t = td3(5, &Td3Section { policy_delay: delay, ..Default::default() });
            let mut actor_moves = 0;
            let mut target_moves = 0;
            for _ in 0..6 {
                let (actor, target, critic) = (t.actor.flatten(), t.twins.targets[1].mlp.flat.values().copy(), t.twins.critics[1].mlp.flat.values().copy());
                let figures = t.update(std::slice::from_ref(&batch), &QMax::default(), &mut rng);
                assert!(figures.actor_loss.double_value(&[]).is_finite());
                actor_moves += usize::from(t.actor.flatten() != actor);
                target_moves += usize::from(!t.twins.targets[1].mlp.flat.values().equal(&target));
                assert!(!t.twins.critics[1].mlp.flat.values().equal(&critic), "both critics step every update");
            }
            assert_eq!((actor_moves, target_moves), (6 / delay as usize, 6 / delay as usize), "delay {delay}");
            assert_eq!(t.critic_steps, 6);
            assert_eq!(t.actor_opt.step, 6 / delay);
        }
    }

    #[test]
    fn the_critics_fit_a_constant_reward_bandit_and_the_actor_climbs_the_critic() {
        let _generator = crate::test_generator::hold();
        // Single-step episodes, r = 1 - |a - 0.5|^2: Q approaches r, mu(s) approaches 0.5.
        tch::manual_seed(6);
        let config = LearnerSection { actor_lr: 3e-3, critic_lr: 1e-3, ..Default::default() };
        let mut t = Td3::new(Device::Cpu, ActorLayout::new(4, 32, 2), &config, &Td3Section::default());
        let mut buf = ReplayBuffer::new(512, 4, 2);
        let mut row = Vec::new();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..512 {
            row.clear();
            let (obs, action): ([f32; 4], [f32; 2]) = (std::array::from_fn(|_| rng.random_range(-1.0..1.0)), std::array::from_fn(|_| rng.random_range(-1.0..1.0)));
            let reward = 1.0 - (action[0] - 0.5).powi(2) - (action[1] - 0.5).powi(2);
            cocrit_protocol::messages::TransitionRow { obs: &obs, action: &action, reward, next_obs: &obs, terminated: true, from_warmup: false, steps: 1 }.append_to(&mut row);
            buf.push_row(&row);
        }
        let mut batch = Batch::new(128, 4, 2, Device::Cpu);
        for _ in 0..2000 {
            buf.sample_into(&mut batch, &mut rng);
            t.update(std::slice::from_ref(&batch), &QMax::default(), &mut rng);
        }
        let mu = t.actor.forward(&batch.obs);
        let reward = -(&mu - 0.5).square().sum_dim_intlist(1, true, Kind::Float) + 1.0;
        let achieved = reward.mean(Kind::Float).double_value(&[]);
        assert!(achieved > 0.95, "the actor should act near the best action 0.5 (reward 1; the initial actor's ~0.5): {achieved}");
        let q = t.twins.critics[0].forward(&batch.obs, &mu);
        let error = (q - reward).abs().mean(Kind::Float).double_value(&[]);
        assert!(error < 0.1, "Q(s, mu(s)) should be its reward: mean error {error}");
    }
}
