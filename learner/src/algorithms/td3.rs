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
//! the shared `[learner]` ones. The gradients come from passes written out (`backprop`) into
//! buffers made once, as DDPG's; a test pins whole updates to autograd's. The actor loss
//! reported is that of the latest actor step (as Stable-Baselines3 logs it): nothing runs on
//! the other steps to report it.

pub mod config;
pub mod pack;

use super::twin_critics::{TwinCritics, TwinPasses};
use super::{Algorithm, Checkpointed, standard_normal};
use crate::adam::Adam;
use crate::algorithms::ddpg::td_target;
use crate::backprop::{ActorStepPasses, Pass};
use crate::figures::UpdateFigures;
use crate::networks::{ActorNet, CriticNet, Mlp};
use crate::q_max::QMax;
use crate::replay::Batch;
use anyhow::Result;
use cocrit_protocol::ActorLayout;
use cocrit_protocol::config::LearnerSection;
use config::Td3Config;
use tch::{Device, Kind, Tensor};

/// The buffers of an update's passes (see `backprop`), for batches of one size.
struct Passes {
    /// mu'(s').
    target_actor: Pass,
    twins: TwinPasses,
    /// mu(s) and Q1(s, mu(s)) of the actor step.
    actor_step: ActorStepPasses,
}

impl Passes {
    fn new(rows: usize, actor: &ActorNet, critic: &CriticNet) -> Self {
        Self {
            target_actor: Pass::new(rows, actor.mlp.sizes(), actor.device()),
            twins: TwinPasses::new(rows, &critic.mlp),
            actor_step: ActorStepPasses::new(rows, &actor.mlp, &critic.mlp),
        }
    }
}

/// The actor, its target and optimizer, and the twin critics.
pub struct Td3 {
    pub actor: ActorNet,
    pub actor_target: ActorNet,
    pub twins: TwinCritics,
    actor_opt: Adam,
    gamma: f64,
    tau: f64,
    settings: Td3Config,
    /// Critic steps so far: the actor and the targets move when it is a multiple of the delay.
    pub critic_steps: u64,
    /// L_mu of the latest actor step (before the first: of the initial actor, read once).
    actor_loss: Option<Tensor>,
    /// Made for the first batch size seen, and again when it changes.
    passes: Option<Passes>,
}

impl Td3 {
    pub fn new(device: Device, layout: ActorLayout, config: &LearnerSection, settings: &Td3Config) -> Self {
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
            actor_loss: None,
            passes: None,
        }
    }

    /// The passes' buffers for batches of `rows`.
    fn ensure_passes(&mut self, rows: usize) {
        if self.passes.as_ref().is_none_or(|p| p.actor_step.rows() != rows) {
            self.passes = Some(Passes::new(rows, &self.actor, &self.twins.critics[0]));
        }
    }

    /// The smoothed target action a' for `next_obs`, with `noise` ~ N(0, 1) of its shape.
    pub fn smoothed_target_action(&self, next_obs: &Tensor, noise: &Tensor) -> Tensor {
        tch::no_grad(|| self.smoothed(&self.actor_target.forward(next_obs), noise))
    }

    /// a' = clip(mu'(s') + clip(sigma noise, -c, c), -1, 1).
    fn smoothed(&self, mu_target: &Tensor, noise: &Tensor) -> Tensor {
        let c = self.settings.noise_clip;
        let smoothing = (noise * self.settings.policy_noise).clamp(-c, c);
        (mu_target + smoothing).clamp(-1.0, 1.0)
    }

    /// The TD targets of a batch with the smoothing noise `noise` (no gradient).
    pub fn targets(&mut self, batch: &Batch, noise: &Tensor) -> Tensor {
        self.ensure_passes(batch.size());
        tch::no_grad(|| self.targets_through(self.passes.as_ref().expect("made above"), batch, noise))
    }

    fn targets_through(&self, passes: &Passes, batch: &Batch, noise: &Tensor) -> Tensor {
        let mu_target = passes.target_actor.forward(&self.actor_target.mlp, ActorNet::ACTIVATIONS, &batch.next_obs);
        let next_action = self.smoothed(mu_target, noise);
        td_target(&batch.reward, &batch.terminated, &self.twins.target_min_through(&passes.twins, &batch.next_obs, &next_action), self.gamma)
    }

    /// One step of both critics on `batch`; returns the first critic's loss and mean Q.
    fn critic_step(&mut self, batch: &Batch, rng: &mut dyn rand::RngCore) -> (Tensor, Tensor) {
        let noise = standard_normal(rng, batch.size() as i64, batch.action.size()[1], batch.action.device());
        let passes = self.passes.as_ref().expect("made before the update");
        let y = self.targets_through(passes, batch, &noise);
        self.critic_steps += 1;
        self.twins.step_through(&passes.twins, batch, &y)
    }

    /// L_mu = -mean Q1(s, mu(s)) through the critic as it stands (no gradient).
    fn actor_loss(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| -self.twins.critics[0].forward(obs, &self.actor.forward(obs)).mean(Kind::Float))
    }
}

impl Algorithm for Td3 {
    /// A critic step per batch; on the delayed steps an actor step on the last batch and the
    /// soft updates of all three targets.
    fn update(&mut self, critic_batches: &[Batch], _q_max: &QMax, rng: &mut dyn rand::RngCore) -> UpdateFigures {
        let batch = critic_batches.last().expect("at least one batch per update");
        self.ensure_passes(batch.size());
        tch::no_grad(|| {
            let mut delayed_step_due = false;
            let mut last = None;
            for batch in critic_batches {
                last = Some(self.critic_step(batch, rng));
                delayed_step_due |= self.critic_steps.is_multiple_of(self.settings.policy_delay);
            }
            let (critic_loss, mean_q) = last.expect("at least one batch per update");
            if delayed_step_due {
                let passes = self.passes.as_ref().expect("made above");
                passes.actor_step.forward_actor(&self.actor.mlp, &batch.obs);
                self.actor_loss = Some(passes.actor_step.actor_gradients(&self.actor.mlp, &self.twins.critics[0].mlp, &batch.obs));
                self.actor_opt.step(&mut self.actor.mlp.flat);
                self.actor_target.mlp.soft_update_from(&self.actor.mlp, self.tau);
                self.twins.soft_update(self.tau);
            }
            let actor_loss = match &self.actor_loss {
                Some(loss) => loss.shallow_clone(),
                None => self.actor_loss.insert(self.actor_loss(&batch.obs)).shallow_clone(),
            };
            UpdateFigures { critic_loss, actor_loss, mean_q, target_clipped_share: None, rates: None, warmup_share: batch.warmup_share() }
        })
    }

    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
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

    fn td3(seed: i64, settings: &Td3Config) -> Td3 {
        tch::manual_seed(seed);
        Td3::new(Device::Cpu, ActorLayout::new(4, 32, 2), &LearnerSection::default(), settings)
    }

    #[test]
    fn targets_take_the_twin_minimum_at_the_smoothed_clipped_target_action() {
        let _generator = crate::test_generator::hold();
        let mut t = td3(1, &Td3Config::default());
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
            let mut t = td3(5, &Td3Config { policy_delay: delay, ..Default::default() });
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
    fn updates_follow_the_autograd_update_closely_over_several_steps() {
        let _generator = crate::test_generator::hold();
        let buf = random_buffer(512, 4, 2, 8);
        let batches: Vec<Batch> = (0..4).map(|k| buf.gather(&(k * 128..k * 128 + 128).collect::<Vec<_>>(), Device::Cpu)).collect();
        let mut ours = td3(9, &Td3Config::default());
        let mut theirs = td3(10, &Td3Config::default());
        for (mine, other) in ours.networks().into_iter().zip(theirs.networks_mut()) {
            tch::no_grad(|| other.1.flat.copy_from(&mine.1.flat));
        }
        let (mut our_rng, mut their_rng) = (ChaCha8Rng::seed_from_u64(11), ChaCha8Rng::seed_from_u64(11));
        for batch in batches.iter().chain(&batches) {
            let figures = ours.update(std::slice::from_ref(batch), &QMax::default(), &mut our_rng);
            // The same update by autograd, with the same smoothing noise.
            let noise = standard_normal(&mut their_rng, 128, 2, Device::Cpu);
            let y = tch::no_grad(|| {
                let next_action = theirs.smoothed_target_action(&batch.next_obs, &noise);
                td_target(&batch.reward, &batch.terminated, &theirs.twins.target_min(&batch.next_obs, &next_action), theirs.gamma)
            });
            let (critic_loss, mean_q) = theirs.twins.step(batch, &y);
            theirs.critic_steps += 1;
            assert!((figures.critic_loss.double_value(&[]) - critic_loss.double_value(&[])).abs() <= 1e-4 * critic_loss.double_value(&[]).abs(), "critic loss");
            assert!((figures.mean_q.double_value(&[]) - mean_q.double_value(&[])).abs() <= 1e-4 * mean_q.double_value(&[]).abs().max(1.0), "mean Q");
            if theirs.critic_steps.is_multiple_of(theirs.settings.policy_delay) {
                let loss = -theirs.twins.critics[0].forward(&batch.obs, &theirs.actor.forward(&batch.obs)).mean(Kind::Float);
                assert!((figures.actor_loss.double_value(&[]) - loss.double_value(&[])).abs() <= 1e-4 * loss.double_value(&[]).abs(), "actor loss");
                crate::algorithms::descend(&mut theirs.actor.mlp, &mut theirs.actor_opt, &loss);
                tch::no_grad(|| theirs.actor_target.mlp.soft_update_from(&theirs.actor.mlp, theirs.tau));
                theirs.twins.soft_update(theirs.tau);
            }
        }
        // Adam's first steps are about lr sign(g): a gradient at rounding level may flip an
        // element, so the networks are compared by their mean difference.
        for ((name, a), (_, b)) in ours.networks().into_iter().zip(theirs.networks()) {
            let moved = (a.flat.values() - b.flat.values()).abs().mean(Kind::Float).double_value(&[]);
            assert!(moved < 2e-6, "{name}: mean difference {moved}");
        }
        assert_eq!(ours.actor_opt.step, 4);
    }

    #[test]
    fn the_actor_loss_reported_between_actor_steps_is_the_latest_steps() {
        let _generator = crate::test_generator::hold();
        let buf = random_buffer(256, 4, 2, 12);
        let batch = buf.gather(&(0..128).collect::<Vec<_>>(), Device::Cpu);
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let mut t = td3(14, &Td3Config { policy_delay: 3, ..Default::default() });
        let mut losses = Vec::new();
        for _ in 0..6 {
            losses.push(t.update(std::slice::from_ref(&batch), &QMax::default(), &mut rng).actor_loss.double_value(&[]));
            if losses.len() == 1 {
                assert_eq!(losses[0], t.actor_loss(&batch.obs).double_value(&[]), "before any actor step: the actor's loss through the critic");
            }
        }
        // Updates 1 and 2: the initial actor's loss; 3 to 5: step 3's; 6: its own.
        assert_eq!(losses[1], losses[0]);
        assert_ne!(losses[2], losses[0]);
        assert_eq!((losses[3], losses[4]), (losses[2], losses[2]));
        assert_ne!(losses[5], losses[2]);
    }

    #[test]
    fn the_critics_fit_a_constant_reward_bandit_and_the_actor_climbs_the_critic() {
        let _generator = crate::test_generator::hold();
        // Single-step episodes, r = 1 - |a - 0.5|^2: Q approaches r, mu(s) approaches 0.5.
        tch::manual_seed(6);
        let config = LearnerSection { actor_lr: 3e-3, critic_lr: 1e-3, ..Default::default() };
        let mut t = Td3::new(Device::Cpu, ActorLayout::new(4, 32, 2), &config, &Td3Config::default());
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
