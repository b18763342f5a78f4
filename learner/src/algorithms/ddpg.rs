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
//! The gradients come from passes written out (`backprop`) into buffers made once, without
//! autograd; a test pins a whole update to autograd's.

pub mod config;
pub mod pack;

use super::{Algorithm, Checkpointed};
use crate::adam::Adam;
use crate::backprop::{ActorStepPasses, Pass, Wanted};
use crate::compatible::{self, Weighting};
use crate::figures::UpdateFigures;
use crate::networks::{ActorNet, CriticNet, Mlp};
use crate::q_max::QMax;
use crate::replay::{Batch, ReplayBuffer};
use anyhow::Result;
use cocrit_protocol::config::LearnerSection;
use config::DdpgConfig;
use cocrit_protocol::{ActorLayout, Algo};
use tch::{Device, Kind, Tensor};

/// The TD target y = r + gamma (1 - terminated) q_next.
pub fn td_target(reward: &Tensor, terminated: &Tensor, q_next: &Tensor, gamma: f64) -> Tensor {
    reward + (1.0 - terminated) * q_next * gamma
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

/// What a critic step's gradient pass leaves besides the gradients.
struct CriticStep {
    loss: Tensor,
    mean_q: Tensor,
    clipped_share: Option<Tensor>,
    rates: Option<compatible::RateFigures>,
}

/// The buffers of an update's passes (see `backprop`), for batches of one size.
struct Passes {
    /// mu'(s'), or mu'([s; s']) for the compatible critic.
    target_actor: Pass,
    target_critic: Pass,
    critic: Pass,
    /// mu(s) (also the energies' actions) and Q(s, mu(s)) of the actor step.
    actor_step: ActorStepPasses,
}

impl Passes {
    fn new(rows: usize, actor: &ActorNet, critic: &CriticNet, target_actor_rows: usize) -> Self {
        let device = actor.device();
        let (a, c) = (actor.mlp.sizes(), critic.mlp.sizes());
        Self {
            target_actor: Pass::new(target_actor_rows, a, device),
            target_critic: Pass::new(rows, c, device),
            critic: Pass::new(rows, c, device),
            actor_step: ActorStepPasses::new(rows, &actor.mlp, &critic.mlp),
        }
    }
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
    /// Made for the first batch size seen, and again when it changes.
    passes: Option<Passes>,
}

impl Ddpg {
    pub fn new(device: Device, layout: ActorLayout, config: &LearnerSection, settings: &DdpgConfig, algo: Algo) -> Result<Self> {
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
            weighting: Weighting::of(settings),
            baseline: f64::NAN,
            passes: None,
        })
    }

    pub fn algo(&self) -> Algo {
        self.algo
    }

    /// Recomputes the compatible critic's baseline over the whole buffer (no-op for the
    /// variants without it).
    pub fn recompute_baseline(&mut self, replay: &ReplayBuffer) {
        if self.algo.compatible_critic() {
            self.baseline = compatible::baseline(replay, &self.actor, &self.actor_target, &self.weighting);
        }
    }

    /// The passes' buffers for batches of `rows`.
    fn ensure_passes(&mut self, rows: usize) {
        if self.passes.as_ref().is_none_or(|p| p.critic.rows() != rows) {
            // The compatible critic's energies need mu'(s) too: one target-actor pass over s and s'.
            let target_actor_rows = if self.algo.compatible_critic() { 2 * rows } else { rows };
            self.passes = Some(Passes::new(rows, &self.actor, &self.critic, target_actor_rows));
        }
    }

    /// The TD targets of a batch with the target networks, clipped to Q_max where the variant
    /// says so, and the share clipped.
    fn targets(&self, passes: &Passes, batch: &Batch, q_max: &QMax) -> Targets {
        let b = batch.size() as i64;
        let (next_action, mu_target) = if self.algo.compatible_critic() {
            let both = passes.target_actor.forward(&self.actor_target.mlp, ActorNet::ACTIVATIONS, &batch.states);
            (both.narrow(0, b, b), Some(both.narrow(0, 0, b)))
        } else {
            (passes.target_actor.forward(&self.actor_target.mlp, ActorNet::ACTIVATIONS, &batch.next_obs).shallow_clone(), None)
        };
        let x = passes.target_critic.assemble_input(&[&batch.next_obs, &next_action]);
        let q_next = passes.target_critic.forward(&self.critic_target.mlp, CriticNet::ACTIVATIONS, x);
        let y = td_target(&batch.reward, &batch.terminated, q_next, self.gamma);
        let (y, clipped_share) = if self.algo.clips_to_q_max() { q_max.clip(&y) } else { (y, None) };
        Targets { y, clipped_share, mu_target }
    }

    /// The critic loss of a batch, with its parameter gradients written into the critic's
    /// gradient buffer; `mu` = mu(s) on its states (compatible critic only).
    fn critic_gradients(&self, passes: &Passes, batch: &Batch, q_max: &QMax, mu: Option<&Tensor>) -> CriticStep {
        let targets = self.targets(passes, batch, q_max);
        let x = passes.critic.assemble_input(&[&batch.obs, &batch.action]);
        let q = passes.critic.forward(&self.critic.mlp, CriticNet::ACTIVATIONS, x);
        let error = q - &targets.y;
        // dL/dQ = 2 (Q - y) / B, each row weighed by its rate where the critic is compatible.
        let mut q_grad = &error * (2.0 / batch.size() as f64);
        let (loss, rates) = match (mu, &targets.mu_target) {
            (Some(mu), Some(mu_target)) => {
                let rates = compatible::batch_rates(batch, mu, mu_target, self.baseline, &self.weighting);
                q_grad *= compatible::row_weights(&rates.rates);
                (compatible::weighted_critic_loss(q, &targets.y, &rates.rates), rates.figures)
            }
            _ => (error.square().mean(Kind::Float), None),
        };
        passes.critic.backward(&self.critic.mlp, CriticNet::ACTIVATIONS, x, &q_grad, Wanted::ParameterGradients);
        CriticStep { loss, mean_q: q.mean(Kind::Float), clipped_share: targets.clipped_share, rates }
    }

    /// The TD targets of a batch (tests and tools).
    pub fn targets_of(&mut self, batch: &Batch, q_max: &QMax) -> Targets {
        self.ensure_passes(batch.size());
        tch::no_grad(|| self.targets(self.passes.as_ref().expect("made above"), batch, q_max))
    }

    /// The critic loss of a batch as the variant defines it (tests and tools; the critic's
    /// gradient buffer is overwritten, its parameters are not).
    pub fn critic_loss_of(&mut self, batch: &Batch, q_max: &QMax) -> f64 {
        self.ensure_passes(batch.size());
        let passes = self.passes.as_ref().expect("made above");
        tch::no_grad(|| {
            let mu = self.algo.compatible_critic().then(|| passes.actor_step.forward_actor(&self.actor.mlp, &batch.obs).shallow_clone());
            self.critic_gradients(passes, batch, q_max, mu.as_ref()).loss.double_value(&[])
        })
    }

    /// One critic step per batch in `critic_batches` (all of one size), one actor step on the
    /// last of them, then both soft target updates. The figures stay on tensors.
    pub fn update(&mut self, critic_batches: &[Batch], q_max: &QMax) -> UpdateFigures {
        let (last, earlier) = critic_batches.split_last().expect("at least one batch per update");
        self.ensure_passes(last.size());
        let compatible = self.algo.compatible_critic();
        tch::no_grad(|| {
            let passes = self.passes.as_ref().expect("made above");
            for batch in earlier {
                let mu = compatible.then(|| passes.actor_step.forward_actor(&self.actor.mlp, &batch.obs).shallow_clone());
                self.critic_gradients(passes, batch, q_max, mu.as_ref());
                self.critic_opt.step(&mut self.critic.mlp.flat);
            }
            // mu(s) of the actor step: the critic step does not change the actor, so the
            // energies read the same actions.
            let mu = passes.actor_step.forward_actor(&self.actor.mlp, &last.obs).shallow_clone();
            let critic_step = self.critic_gradients(passes, last, q_max, compatible.then_some(&mu));
            self.critic_opt.step(&mut self.critic.mlp.flat);
            // Through the updated critic.
            let actor_loss = passes.actor_step.actor_gradients(&self.actor.mlp, &self.critic.mlp, &last.obs);
            self.actor_opt.step(&mut self.actor.mlp.flat);

            self.actor_target.mlp.soft_update_from(&self.actor.mlp, self.tau);
            self.critic_target.mlp.soft_update_from(&self.critic.mlp, self.tau);
            UpdateFigures {
                mean_q: critic_step.mean_q,
                critic_loss: critic_step.loss,
                actor_loss,
                target_clipped_share: critic_step.clipped_share,
                rates: critic_step.rates,
                warmup_share: last.warmup_share(),
            }
        })
    }
}

impl Algorithm for Ddpg {
    /// DDPG draws nothing at update time: its exploration is the actors'.
    fn update(&mut self, critic_batches: &[Batch], q_max: &QMax, _rng: &mut dyn rand::RngCore) -> UpdateFigures {
        Ddpg::update(self, critic_batches, q_max)
    }

    fn refresh(&mut self, replay: &ReplayBuffer) -> Option<bool> {
        self.algo.compatible_critic().then(|| {
            self.recompute_baseline(replay);
            // Without a row to weigh (warm-up rows left out, no other rows yet) there is no
            // baseline: look again once new rows are in rather than f steps later.
            self.baseline.is_nan()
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
        &self.critic
    }

}

impl Checkpointed for Ddpg {
    fn networks(&self) -> Vec<(&'static str, &Mlp)> {
        vec![("actor", &self.actor.mlp), ("critic", &self.critic.mlp), ("actor_target", &self.actor_target.mlp), ("critic_target", &self.critic_target.mlp)]
    }

    fn networks_mut(&mut self) -> Vec<(&'static str, &mut Mlp)> {
        vec![("actor", &mut self.actor.mlp), ("critic", &mut self.critic.mlp), ("actor_target", &mut self.actor_target.mlp), ("critic_target", &mut self.critic_target.mlp)]
    }

    fn optimizers(&self) -> Vec<(&'static str, &Adam)> {
        vec![("actor", &self.actor_opt), ("critic", &self.critic_opt)]
    }

    fn optimizers_mut(&mut self) -> Vec<(&'static str, &mut Adam)> {
        vec![("actor", &mut self.actor_opt), ("critic", &mut self.critic_opt)]
    }

    fn scalars(&self) -> Vec<(&'static str, f64)> {
        vec![("baseline", self.baseline)]
    }

    fn set_scalar(&mut self, name: &str, value: f64) -> Result<()> {
        anyhow::ensure!(name == "baseline", "{} has no state named '{name}'; it has: baseline", self.algo);
        self.baseline = value;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::{FigureLog, PeriodFigures};
    use crate::algorithms::testing::random_buffer;
    use cocrit_protocol::messages::TransitionRow;

    /// The figures of one update as a log period reads them.
    fn read(figures: UpdateFigures) -> PeriodFigures {
        let mut log = FigureLog::new(Device::Cpu);
        log.record(&figures);
        log.read()
    }

    #[test]
    fn with_lambda_zero_the_compatible_loss_is_ddpgs() {
        let _generator = crate::test_generator::hold();
        use super::config::EnergyReduction;
        let layout = ActorLayout::new(4, 32, 2);
        let buf = random_buffer(500, 4, 2, 11);
        let batch = buf.gather(&(0..128).collect::<Vec<_>>(), Device::Cpu);
        let q_max = QMax::default();
        tch::manual_seed(12);
        let mut plain = Ddpg::new(Device::Cpu, layout, &LearnerSection::default(), &DdpgConfig::default(), Algo::Ddpg).unwrap();
        let ddpg_loss = plain.critic_loss_of(&batch, &q_max);
        for energy_reduction in [EnergyReduction::Mean, EnergyReduction::Sum, EnergyReduction::Elementwise] {
            for warmup_rows_in_baseline in [true, false] {
                let compat_with = |compat_lambda: f64| {
                    let settings = DdpgConfig { compat_lambda, energy_reduction, warmup_rows_in_baseline, ..Default::default() };
                    tch::manual_seed(12);
                    let mut compat = Ddpg::new(Device::Cpu, layout, &LearnerSection::default(), &settings, Algo::DdpgC).unwrap();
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
        let _generator = crate::test_generator::hold();
        let layout = ActorLayout::new(4, 32, 2);
        let config = LearnerSection::default();
        let buf = random_buffer(256, 4, 2, 13);
        let batch = buf.gather(&(0..256).collect::<Vec<_>>(), Device::Cpu);
        let mut q_max = QMax::default();
        q_max.observe(&cocrit_protocol::EpisodeSummary { max_discounted_return: 3.0, ..Default::default() });
        for algo in Algo::DDPG_FAMILY {
            let mut ddpg = Ddpg::new(Device::Cpu, layout, &config, &DdpgConfig::default(), algo).unwrap();
            ddpg.recompute_baseline(&buf);
            let targets = ddpg.targets_of(&batch, &q_max);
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
        let _generator = crate::test_generator::hold();
        let layout = ActorLayout::new(4, 32, 2);
        let config = LearnerSection::default();
        let buf = random_buffer(256, 4, 2, 14);
        let batches: Vec<Batch> = (0..5).map(|k| buf.gather(&(k * 50..k * 50 + 50).collect::<Vec<_>>(), Device::Cpu)).collect();
        let distance = |steps: usize| {
            tch::manual_seed(15);
            let mut ddpg = Ddpg::new(Device::Cpu, layout, &config, &DdpgConfig::default(), Algo::Ddpg).unwrap();
            let before = ddpg.critic.mlp.parameters().iter().map(Tensor::copy).collect::<Vec<_>>();
            ddpg.update(&batches[..steps], &QMax::default());
            before.iter().zip(ddpg.critic.mlp.parameters()).map(|(b, a)| (a - b).square().sum(Kind::Double).double_value(&[])).sum::<f64>()
        };
        assert!(distance(5) > 2.0 * distance(1));
    }

    #[test]
    fn the_actor_step_computes_no_critic_parameter_gradient_and_moves_only_the_actor() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(16);
        let layout = ActorLayout::new(4, 32, 2);
        let buf = random_buffer(128, 4, 2, 17);
        let batch = buf.gather(&(0..128).collect::<Vec<_>>(), Device::Cpu);
        for algo in Algo::DDPG_FAMILY {
            let mut ddpg = Ddpg::new(Device::Cpu, layout, &LearnerSection::default(), &DdpgConfig::default(), algo).unwrap();
            ddpg.recompute_baseline(&buf);
            ddpg.ensure_passes(128);
            let critic_gradients_before = ddpg.critic.mlp.flat.gradients().copy();
            let critic_before = ddpg.critic.mlp.flat.values().copy();
            tch::no_grad(|| {
                let passes = ddpg.passes.as_ref().unwrap();
                passes.actor_step.forward_actor(&ddpg.actor.mlp, &batch.obs);
                let _ = passes.actor_step.actor_gradients(&ddpg.actor.mlp, &ddpg.critic.mlp, &batch.obs);
            });
            ddpg.actor_opt.step(&mut ddpg.actor.mlp.flat);
            assert!(ddpg.critic.mlp.flat.gradients().equal(&critic_gradients_before), "{algo}: the critic's gradient buffer moved");
            assert!(ddpg.critic.mlp.flat.values().equal(&critic_before), "{algo}: the critic moved");
            assert!(ddpg.actor.mlp.flat.gradients().abs().sum(Kind::Float).double_value(&[]) > 0.0, "{algo}: the actor got its gradient");
            // A whole update leaves no gradient in any parameter's own (autograd) field.
            ddpg.update(std::slice::from_ref(&batch), &QMax::default());
            for net in [&ddpg.actor.mlp, &ddpg.critic.mlp, &ddpg.actor_target.mlp, &ddpg.critic_target.mlp] {
                assert!(net.parameters().iter().all(|p| !p.grad().defined()), "{algo}");
            }
        }
    }

    /// The critic and actor losses of a batch as autograd sees them (the update before the
    /// written-out passes): the reference for the passes' gradients.
    fn autograd_losses(d: &Ddpg, batch: &Batch, q_max: &QMax) -> (Tensor, Tensor) {
        let b = batch.size() as i64;
        let (y, mu_target) = tch::no_grad(|| {
            let (next_action, mu_target) = if d.algo.compatible_critic() {
                let both = d.actor_target.forward(&batch.states);
                (both.narrow(0, b, b), Some(both.narrow(0, 0, b)))
            } else {
                (d.actor_target.forward(&batch.next_obs), None)
            };
            let q_next = d.critic_target.forward(&batch.next_obs, &next_action);
            (td_target(&batch.reward, &batch.terminated, &q_next, d.gamma), mu_target)
        });
        let y = if d.algo.clips_to_q_max() { q_max.clip(&y).0 } else { y };
        let mu = d.actor.forward(&batch.obs);
        let q = d.critic.forward(&batch.obs, &batch.action);
        let critic_loss = match mu_target {
            Some(mu_target) => {
                let rates = compatible::batch_rates(batch, &mu.detach(), &mu_target, d.baseline, &d.weighting).rates;
                (rates * (&q - &y).square()).mean(Kind::Float)
            }
            None => (&q - &y).square().mean(Kind::Float),
        };
        (critic_loss, -d.critic.forward(&batch.obs, &mu).mean(Kind::Float))
    }

    #[test]
    fn the_written_out_gradients_equal_autograds_for_every_variant_and_energy() {
        let _generator = crate::test_generator::hold();
        use super::config::EnergyReduction;
        let layout = ActorLayout::new(5, 32, 3);
        let buf = random_buffer(400, 5, 3, 18);
        let batch = buf.gather(&(100..228).collect::<Vec<_>>(), Device::Cpu);
        let mut q_max = QMax::default();
        q_max.observe(&cocrit_protocol::EpisodeSummary { max_discounted_return: 4.0, ..Default::default() });
        let close = |ours: &Tensor, theirs: &Tensor, what: &str| {
            let scale = theirs.abs().max().double_value(&[]);
            let diff = (ours - theirs).abs().max().double_value(&[]);
            assert!(scale > 0.0 && diff <= 1e-5 * scale, "{what}: {diff} against a scale of {scale}");
        };
        for algo in Algo::DDPG_FAMILY {
            for energy_reduction in [EnergyReduction::Mean, EnergyReduction::Sum, EnergyReduction::Elementwise] {
                let case = format!("{algo}, {energy_reduction:?}");
                tch::manual_seed(19);
                let settings = DdpgConfig { energy_reduction, ..Default::default() };
                let mut ddpg = Ddpg::new(Device::Cpu, layout, &LearnerSection::default(), &settings, algo).unwrap();
                ddpg.recompute_baseline(&buf);
                ddpg.ensure_passes(128);
                let (critic_loss, actor_loss) = autograd_losses(&ddpg, &batch, &q_max);
                let (critic_grad, actor_grad) = {
                    let reference = |net: &mut Mlp, loss: &Tensor| {
                        net.flat.compute_gradients(loss);
                        net.flat.gradients().copy()
                    };
                    (reference(&mut ddpg.critic.mlp, &critic_loss), reference(&mut ddpg.actor.mlp, &actor_loss))
                };
                let passes = ddpg.passes.as_ref().unwrap();
                let (step, ours_actor_loss) = tch::no_grad(|| {
                    let mu = passes.actor_step.forward_actor(&ddpg.actor.mlp, &batch.obs).shallow_clone();
                    let step = ddpg.critic_gradients(passes, &batch, &q_max, algo.compatible_critic().then_some(&mu));
                    (step, passes.actor_step.actor_gradients(&ddpg.actor.mlp, &ddpg.critic.mlp, &batch.obs))
                });
                assert!((step.loss.double_value(&[]) - critic_loss.double_value(&[])).abs() <= 1e-5 * critic_loss.double_value(&[]).abs(), "{case}: critic loss");
                assert!((ours_actor_loss.double_value(&[]) - actor_loss.double_value(&[])).abs() <= 1e-5 * actor_loss.double_value(&[]).abs(), "{case}: actor loss");
                close(ddpg.critic.mlp.flat.gradients(), &critic_grad, &format!("{case}: critic gradients"));
                close(ddpg.actor.mlp.flat.gradients(), &actor_grad, &format!("{case}: actor gradients"));
            }
        }
    }

    #[test]
    fn updates_follow_the_autograd_update_closely_over_several_steps() {
        let _generator = crate::test_generator::hold();
        let layout = ActorLayout::new(4, 32, 2);
        let buf = random_buffer(512, 4, 2, 20);
        let batches: Vec<Batch> = (0..4).map(|k| buf.gather(&(k * 128..k * 128 + 128).collect::<Vec<_>>(), Device::Cpu)).collect();
        for algo in Algo::DDPG_FAMILY {
            tch::manual_seed(22);
            let mut ours = Ddpg::new(Device::Cpu, layout, &LearnerSection::default(), &DdpgConfig::default(), algo).unwrap();
            let mut theirs = Ddpg::new(Device::Cpu, layout, &LearnerSection::default(), &DdpgConfig::default(), algo).unwrap();
            // The same start, copied (tch's generator is shared with the tests running beside
            // this one, so seeding it twice need not give the same draws twice).
            for (mine, other) in ours.networks().into_iter().zip(theirs.networks_mut()) {
                tch::no_grad(|| other.1.flat.copy_from(&mine.1.flat));
            }
            ours.recompute_baseline(&buf);
            theirs.baseline = ours.baseline;
            for batch in &batches {
                ours.update(std::slice::from_ref(batch), &QMax::default());
                let (critic_loss, _) = autograd_losses(&theirs, batch, &QMax::default());
                theirs.critic.mlp.flat.compute_gradients(&critic_loss);
                theirs.critic_opt.step(&mut theirs.critic.mlp.flat);
                let (_, actor_loss) = autograd_losses(&theirs, batch, &QMax::default());
                theirs.actor.mlp.flat.compute_gradients(&actor_loss);
                theirs.actor_opt.step(&mut theirs.actor.mlp.flat);
                theirs.actor_target.mlp.soft_update_from(&theirs.actor.mlp, theirs.tau);
                theirs.critic_target.mlp.soft_update_from(&theirs.critic.mlp, theirs.tau);
            }
            // Adam's first steps are about lr sign(g): a gradient at rounding level may flip an
            // element, so the networks are compared by their mean difference.
            for (name, a, b) in [("actor", &ours.actor.mlp, &theirs.actor.mlp), ("critic", &ours.critic.mlp, &theirs.critic.mlp), ("critic target", &ours.critic_target.mlp, &theirs.critic_target.mlp)] {
                let moved = (a.flat.values() - b.flat.values()).abs().mean(Kind::Float).double_value(&[]);
                assert!(moved < 2e-6, "{algo} {name}: mean difference {moved}");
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
    fn targets_use_the_target_networks_and_updates_move_them_by_tau() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(1);
        let layout = ActorLayout::new(3, 16, 2);
        let config = LearnerSection::default();
        let mut ddpg = Ddpg::new(Device::Cpu, layout, &config, &DdpgConfig::default(), Algo::Ddpg).unwrap();
        let mut buf = ReplayBuffer::new(64, 3, 2);
        let mut row = Vec::new();
        for k in 0..64 {
            row.clear();
            let x = k as f32 / 64.0;
            TransitionRow { obs: &[x, -x, 0.5], action: &[x, 0.1], reward: x, next_obs: &[x, x, 0.0], terminated: k % 5 == 0, from_warmup: false, steps: 1 }.append_to(&mut row);
            buf.push_row(&row);
        }
        let batch = buf.gather(&(0..64).collect::<Vec<_>>(), Device::Cpu);
        let y = ddpg.targets_of(&batch, &QMax::default()).y;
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
        let _generator = crate::test_generator::hold();
        // Single-step episodes with r = 1: Q(s, a) must approach 1.
        tch::manual_seed(2);
        let layout = ActorLayout::new(2, 32, 1);
        let config = LearnerSection { critic_lr: 1e-3, ..Default::default() };
        let mut ddpg = Ddpg::new(Device::Cpu, layout, &config, &DdpgConfig::default(), Algo::Ddpg).unwrap();
        let mut buf = ReplayBuffer::new(256, 2, 1);
        let mut row = Vec::new();
        for k in 0..256 {
            row.clear();
            let x = (k as f32 / 128.0) - 1.0;
            TransitionRow { obs: &[x, 1.0], action: &[-x], reward: 1.0, next_obs: &[0.0, 0.0], terminated: true, from_warmup: false, steps: 1 }.append_to(&mut row);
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
