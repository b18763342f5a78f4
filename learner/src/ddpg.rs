//! DDPG (Lillicrap et al.; Algorithm 1 of the paper) and the paper's variants of it, one
//! update per call: `critic_steps_per_update` critic steps, one actor step, soft updates.
//!
//!   y      = r + gamma (1 - terminated) Q'(s', mu'(s'))          (no gradient)
//!   y      = min(y, Q_max)                                        (DDPG-OS, DDPG-COS; eq. 27)
//!   L_Q    = mean (y - Q(s, a))^2                                 (DDPG, DDPG-OS)
//!   L_Q    = mean rate (y - Q(s, a))^2                            (DDPG-C, DDPG-COS; eq. 24)
//!            (rate per row, or per action dimension: see `compatible`)
//!   L_mu   = -mean Q(s, mu(s))
//!   theta' <- tau theta + (1 - tau) theta'                        (both targets)
//!
//! Time-limit truncation is not termination: those rows carry terminated = 0 and bootstrap.

use crate::adam::Adam;
use crate::compatible::{self, Weighting};
use crate::figures::UpdateFigures;
use crate::networks::{ActorNet, CriticNet};
use crate::q_max::QMax;
use crate::replay::{Batch, ReplayBuffer};
use anyhow::Result;
use cocrit_protocol::config::LearnerSection;
use cocrit_protocol::{ActorLayout, Algo};
use tch::{Device, Kind, Tensor};

/// The TD target y = r + gamma (1 - terminated) q_next.
pub fn td_target(reward: &Tensor, terminated: &Tensor, q_next: &Tensor, gamma: f64) -> Tensor {
    reward + (1.0 - terminated) * q_next * gamma
}

/// Mean squared TD error.
pub fn critic_loss(q: &Tensor, target: &Tensor) -> Tensor {
    (q - target).square().mean(Kind::Float)
}

/// A batch's TD targets with what the target pass also gives.
pub struct Targets {
    pub y: Tensor,
    /// Share of the targets clipped to Q_max (None where the variant or the bound does not clip).
    pub clipped_share: Option<Tensor>,
    /// mu'(s) on the batch's states, for the energies (compatible critic only: the target actor
    /// runs once over s and s').
    mu_target: Option<Tensor>,
}

/// A critic loss with what it was made of.
struct CriticLoss {
    loss: Tensor,
    q: Tensor,
    targets: Targets,
    rates: Option<compatible::RateFigures>,
}

/// Online and target networks with their optimizers, and the variant's switches.
pub struct Ddpg {
    pub actor: ActorNet,
    pub actor_target: ActorNet,
    pub critic: CriticNet,
    pub critic_target: CriticNet,
    pub actor_opt: Adam,
    pub critic_opt: Adam,
    gamma: f64,
    tau: f64,
    algo: Algo,
    weighting: Weighting,
    /// The compatible critic's baseline: NaN until first computed, and while the buffer holds
    /// no row it weighs (then every rate is 1).
    pub baseline: f64,
}

impl Ddpg {
    pub fn new(device: Device, layout: ActorLayout, config: &LearnerSection, algo: Algo) -> Result<Self> {
        let actor = ActorNet::new(device, layout, config.init);
        let critic = CriticNet::new(device, layout.obs_dim, layout.act_dim, layout.hidden, config.init);
        let actor_opt = Adam::new(&actor.mlp.flat, config.actor_lr);
        let critic_opt = Adam::new(&critic.mlp.flat, config.critic_lr);
        Ok(Self {
            actor_target: actor.duplicate(),
            critic_target: critic.duplicate(),
            actor,
            critic,
            actor_opt,
            critic_opt,
            gamma: config.gamma,
            tau: config.tau,
            algo,
            weighting: Weighting::of(config),
            baseline: f64::NAN,
        })
    }

    pub fn algo(&self) -> Algo {
        self.algo
    }

    pub fn device(&self) -> Device {
        self.actor.device()
    }

    /// Recomputes the compatible critic's baseline over the whole buffer (no-op for the
    /// variants without it). Returns the time it took.
    pub fn recompute_baseline(&mut self, replay: &ReplayBuffer) -> std::time::Duration {
        let t0 = std::time::Instant::now();
        if self.algo.compatible_critic() {
            self.baseline = compatible::baseline(replay, &self.actor, &self.actor_target, &self.weighting);
        }
        t0.elapsed()
    }

    /// The TD targets of a batch with the target networks, clipped to Q_max where the variant
    /// says so, and the share clipped.
    pub fn targets(&self, batch: &Batch, q_max: &QMax) -> Targets {
        let b = batch.size() as i64;
        let (y, mu_target) = tch::no_grad(|| {
            // The compatible critic's energies need mu'(s) too: one pass over s and s'.
            let (next_action, mu_target) = if self.algo.compatible_critic() {
                let both = self.actor_target.forward(&batch.states);
                (both.narrow(0, b, b), Some(both.narrow(0, 0, b)))
            } else {
                (self.actor_target.forward(&batch.next_obs), None)
            };
            let q_next = self.critic_target.forward(&batch.next_obs, &next_action);
            (td_target(&batch.reward, &batch.terminated, &q_next, self.gamma), mu_target)
        });
        let (y, clipped_share) = if self.algo.clips_to_q_max() { q_max.clip(&y) } else { (y, None) };
        Targets { y, clipped_share, mu_target }
    }

    /// The critic loss of a batch; `mu` = mu(s) on its states (compatible critic only; read
    /// without gradient).
    fn critic_loss(&self, batch: &Batch, q_max: &QMax, mu: Option<&Tensor>) -> CriticLoss {
        let targets = self.targets(batch, q_max);
        let q = self.critic.forward(&batch.obs, &batch.action);
        let (Some(mu), Some(mu_target)) = (mu, &targets.mu_target) else {
            return CriticLoss { loss: critic_loss(&q, &targets.y), q, targets, rates: None };
        };
        let rates = compatible::batch_rates(batch, &mu.detach(), mu_target, self.baseline, &self.weighting);
        let loss = compatible::weighted_critic_loss(&q, &targets.y, &rates.rates);
        CriticLoss { loss, q, targets, rates: rates.figures }
    }

    /// The critic loss of a batch as the variant defines it (tests and tools).
    pub fn critic_loss_of(&self, batch: &Batch, q_max: &QMax) -> f64 {
        let mu = tch::no_grad(|| self.actor.forward(&batch.obs));
        self.critic_loss(batch, q_max, Some(&mu)).loss.double_value(&[])
    }

    /// One critic step per batch in `critic_batches`, one actor step on the last of them,
    /// then both soft target updates. The figures stay on tensors.
    pub fn update(&mut self, critic_batches: &[Batch], q_max: &QMax) -> UpdateFigures {
        let (last, earlier) = critic_batches.split_last().expect("at least one batch per update");
        for batch in earlier {
            let mu = self.algo.compatible_critic().then(|| tch::no_grad(|| self.actor.forward(&batch.obs)));
            let c = self.critic_loss(batch, q_max, mu.as_ref());
            self.critic_opt.backward_step(&mut self.critic.mlp.flat, &c.loss);
        }
        // mu(s) of the actor step, with its graph: the critic step does not change the actor,
        // so the energies read the same actions (without gradient).
        let mu = self.actor.forward(&last.obs);
        let c = self.critic_loss(last, q_max, Some(&mu));
        self.critic_opt.backward_step(&mut self.critic.mlp.flat, &c.loss);
        // Through the updated critic; only the actor's parameter gradients are computed.
        let actor_loss = -self.critic.forward(&last.obs, &mu).mean(Kind::Float);
        self.actor_opt.backward_step(&mut self.actor.mlp.flat, &actor_loss);

        self.actor_target.mlp.soft_update_from(&self.actor.mlp, self.tau);
        self.critic_target.mlp.soft_update_from(&self.critic.mlp, self.tau);
        UpdateFigures {
            mean_q: tch::no_grad(|| c.q.mean(Kind::Float)),
            critic_loss: c.loss,
            actor_loss,
            target_clipped_share: c.targets.clipped_share,
            rates: c.rates,
            warmup_share: last.warmup_share(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::{FigureLog, PeriodFigures};
    use cocrit_protocol::messages::TransitionRow;

    /// The figures of one update as a log period reads them.
    fn read(figures: UpdateFigures) -> PeriodFigures {
        let mut log = FigureLog::new(Device::Cpu);
        log.record(&figures);
        log.read()
    }

    fn random_buffer(n: usize, obs_dim: usize, act_dim: usize, seed: i64) -> ReplayBuffer {
        tch::manual_seed(seed);
        let width = 2 * obs_dim + act_dim + 1;
        let data = Vec::<f32>::try_from(Tensor::rand([n as i64, width as i64], (Kind::Float, Device::Cpu)).flatten(0, -1)).unwrap();
        let mut buf = ReplayBuffer::new(n, obs_dim, act_dim);
        let mut row = Vec::new();
        for (i, x) in data.chunks_exact(width).enumerate() {
            row.clear();
            let action: Vec<f32> = x[obs_dim..obs_dim + act_dim].iter().map(|v| 2.0 * v - 1.0).collect();
            TransitionRow { obs: &x[..obs_dim], action: &action, reward: 10.0 * x[obs_dim + act_dim], next_obs: &x[obs_dim + act_dim + 1..], terminated: i % 7 == 0, from_warmup: i % 3 == 0 }
                .append_to(&mut row);
            buf.push_row(&row);
        }
        buf
    }

    #[test]
    fn with_lambda_zero_the_compatible_loss_is_ddpgs() {
        use cocrit_protocol::EnergyReduction;
        let layout = ActorLayout { obs_dim: 4, hidden: 32, act_dim: 2 };
        let buf = random_buffer(500, 4, 2, 11);
        let batch = buf.gather(&(0..128).collect::<Vec<_>>(), Device::Cpu);
        let q_max = QMax::default();
        tch::manual_seed(12);
        let plain = Ddpg::new(Device::Cpu, layout, &LearnerSection::default(), Algo::Ddpg).unwrap();
        let ddpg_loss = plain.critic_loss_of(&batch, &q_max);
        for energy_reduction in [EnergyReduction::Mean, EnergyReduction::Sum, EnergyReduction::Elementwise] {
            for warmup_rows_in_baseline in [true, false] {
                let compat_with = |compat_lambda: f64| {
                    let config = LearnerSection { compat_lambda, energy_reduction, warmup_rows_in_baseline, ..Default::default() };
                    tch::manual_seed(12);
                    let mut compat = Ddpg::new(Device::Cpu, layout, &config, Algo::DdpgC).unwrap();
                    compat.recompute_baseline(&buf);
                    assert!(compat.baseline > 2.0, "random actions are far from mu: {}", compat.baseline);
                    compat.critic_loss_of(&batch, &q_max)
                };
                let case = format!("{energy_reduction:?}, warm-up rows in the baseline: {warmup_rows_in_baseline}");
                let zero = compat_with(0.0);
                assert!((zero - ddpg_loss).abs() <= 1e-6 * ddpg_loss.abs(), "{case}: {zero} vs {ddpg_loss}");
                // With lambda 0.7 the rates differ from 1, and so does the loss.
                assert!((compat_with(0.7) - ddpg_loss).abs() > 1e-4 * ddpg_loss.abs(), "{case}");
            }
        }
    }

    #[test]
    fn os_variants_clip_targets_to_q_max_and_plain_ones_do_not() {
        let layout = ActorLayout { obs_dim: 4, hidden: 32, act_dim: 2 };
        let config = LearnerSection::default();
        let buf = random_buffer(256, 4, 2, 13);
        let batch = buf.gather(&(0..256).collect::<Vec<_>>(), Device::Cpu);
        let mut q_max = QMax::default();
        q_max.observe(&cocrit_protocol::EpisodeSummary { max_discounted_return: 3.0, ..Default::default() });
        for algo in Algo::ALL {
            let mut ddpg = Ddpg::new(Device::Cpu, layout, &config, algo).unwrap();
            ddpg.recompute_baseline(&buf);
            let targets = ddpg.targets(&batch, &q_max);
            let top = targets.y.max().double_value(&[]);
            let share = targets.clipped_share.map(|s| s.double_value(&[]));
            if algo.clips_to_q_max() {
                assert!(top <= 3.0 + 1e-6, "{algo}: {top}");
                assert!(share.unwrap() > 0.3, "rewards up to 10 exceed 3 often: {share:?}");
            } else {
                assert!(top > 3.0 && share.is_none(), "{algo}");
            }
            let figures = read(ddpg.update(std::slice::from_ref(&batch), &q_max));
            assert_eq!(figures.rates.is_some(), algo.compatible_critic(), "{algo}");
            assert!(figures.critic_loss.is_finite() && figures.actor_loss.is_finite());
            assert_eq!(figures.target_clipped_share, share.unwrap_or(0.0), "{algo}: the update's figure is the target pass's");
            assert!((figures.warmup_share - 86.0 / 256.0).abs() < 1e-12, "every third row of 256: {}", figures.warmup_share);
        }
    }

    #[test]
    fn more_critic_steps_per_update_move_the_critic_further() {
        let layout = ActorLayout { obs_dim: 4, hidden: 32, act_dim: 2 };
        let config = LearnerSection::default();
        let buf = random_buffer(256, 4, 2, 14);
        let batches: Vec<Batch> = (0..5).map(|k| buf.gather(&(k * 50..k * 50 + 50).collect::<Vec<_>>(), Device::Cpu)).collect();
        let distance = |steps: usize| {
            tch::manual_seed(15);
            let mut ddpg = Ddpg::new(Device::Cpu, layout, &config, Algo::Ddpg).unwrap();
            let before = ddpg.critic.mlp.parameters().iter().map(Tensor::copy).collect::<Vec<_>>();
            ddpg.update(&batches[..steps], &QMax::default());
            before.iter().zip(ddpg.critic.mlp.parameters()).map(|(b, a)| (a - b).square().sum(Kind::Double).double_value(&[])).sum::<f64>()
        };
        assert!(distance(5) > 2.0 * distance(1));
    }

    #[test]
    fn the_actor_step_computes_no_critic_parameter_gradient_and_moves_only_the_actor() {
        tch::manual_seed(16);
        let layout = ActorLayout { obs_dim: 4, hidden: 32, act_dim: 2 };
        let buf = random_buffer(128, 4, 2, 17);
        let batch = buf.gather(&(0..128).collect::<Vec<_>>(), Device::Cpu);
        for algo in Algo::ALL {
            let mut ddpg = Ddpg::new(Device::Cpu, layout, &LearnerSection::default(), algo).unwrap();
            ddpg.recompute_baseline(&buf);
            let critic_gradients_before = ddpg.critic.mlp.flat.gradients().copy();
            let mu = ddpg.actor.forward(&batch.obs);
            let actor_loss = -ddpg.critic.forward(&batch.obs, &mu).mean(Kind::Float);
            let critic_before = ddpg.critic.mlp.flat.values().copy();
            ddpg.actor_opt.backward_step(&mut ddpg.actor.mlp.flat, &actor_loss);
            for p in ddpg.critic.mlp.parameters().iter().chain(ddpg.critic_target.mlp.parameters()) {
                assert!(!p.grad().defined(), "{algo}: a critic parameter has a gradient");
            }
            assert!(ddpg.critic.mlp.flat.gradients().equal(&critic_gradients_before), "{algo}: the critic's gradient buffer moved");
            assert!(ddpg.critic.mlp.flat.values().equal(&critic_before), "{algo}: the critic moved");
            assert!(ddpg.actor.mlp.flat.gradients().abs().sum(Kind::Float).double_value(&[]) > 0.0, "{algo}: the actor got its gradient");
            // A whole update leaves no gradient in any parameter's own field either.
            ddpg.update(std::slice::from_ref(&batch), &QMax::default());
            for net in [&ddpg.actor.mlp, &ddpg.critic.mlp, &ddpg.actor_target.mlp, &ddpg.critic_target.mlp] {
                assert!(net.parameters().iter().all(|p| !p.grad().defined()), "{algo}");
            }
        }
    }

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
        let mut ddpg = Ddpg::new(Device::Cpu, layout, &config, Algo::Ddpg).unwrap();
        let mut buf = ReplayBuffer::new(64, 3, 2);
        let mut row = Vec::new();
        for k in 0..64 {
            row.clear();
            let x = k as f32 / 64.0;
            TransitionRow { obs: &[x, -x, 0.5], action: &[x, 0.1], reward: x, next_obs: &[x, x, 0.0], terminated: k % 5 == 0, from_warmup: false }.append_to(&mut row);
            buf.push_row(&row);
        }
        let batch = buf.gather(&(0..64).collect::<Vec<_>>(), Device::Cpu);
        let y = ddpg.targets(&batch, &QMax::default()).y;
        let q_next = ddpg.critic_target.forward(&batch.next_obs, &ddpg.actor_target.forward(&batch.next_obs));
        let manual = td_target(&batch.reward, &batch.terminated, &q_next, config.gamma);
        assert!(f64::try_from((&y - &manual).abs().max()).unwrap() < 1e-6);

        let before_target = ddpg.actor_target.flatten();
        ddpg.update(std::slice::from_ref(&batch), &QMax::default());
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
        let mut ddpg = Ddpg::new(Device::Cpu, layout, &config, Algo::Ddpg).unwrap();
        let mut buf = ReplayBuffer::new(256, 2, 1);
        let mut row = Vec::new();
        for k in 0..256 {
            row.clear();
            let x = (k as f32 / 128.0) - 1.0;
            TransitionRow { obs: &[x, 1.0], action: &[-x], reward: 1.0, next_obs: &[0.0, 0.0], terminated: true, from_warmup: false }.append_to(&mut row);
            buf.push_row(&row);
        }
        let batch = buf.gather(&(0..256).collect::<Vec<_>>(), Device::Cpu);
        let mut log = FigureLog::new(Device::Cpu);
        for _ in 0..300 {
            log.record(&ddpg.update(std::slice::from_ref(&batch), &QMax::default()));
        }
        let last = read(ddpg.update(std::slice::from_ref(&batch), &QMax::default()));
        assert!(last.critic_loss < 1e-3, "{last:?}");
        assert!((last.mean_q - 1.0).abs() < 0.05, "{last:?}");
        assert_eq!(log.read().updates, 300);
    }
}
