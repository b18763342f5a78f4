//! SAC (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications": twin
//! critics, automatic temperature), one update per call, in Stable-Baselines3's order:
//!
//!   u ~ N(m(s), sigma(s)), a = tanh(u)          squashed Gaussian, log sigma clamped to [lo, hi]
//!   log pi(a|s) = log N(u; m, sigma) - sum_j log(1 - tanh(u_j)^2)
//!   L_alpha = -mean log alpha (log pi(a|s) + H_target)        H_target = -|A| by default
//!   y       = r + gamma (1 - terminated) (min_i Qi'(s', a') - alpha log pi(a'|s')),  a' ~ pi(s')
//!   L_Qi    = mean (y - Qi(s, a))^2
//!   L_pi    = mean (alpha log pi(a|s) - min_i Qi(s, a)),  a ~ pi(s) reparameterized
//!   theta_i' <- tau theta_i + (1 - tau) theta_i'
//!
//! alpha in the critic and actor losses is its value before this update's temperature step.
//! The actors sample from the policy; evaluation takes tanh(m(s)).
//!
//! The gradients come from passes written out (`backprop`), as DDPG's; a test pins whole
//! updates to autograd's. With eps held, u = m + sigma eps:
//!   dL_pi/dQi      = -w_i / B        w_1 = [Q1 < Q2] + [Q1 = Q2] / 2, w_2 = 1 - w_1 (as torch.minimum)
//!   dL_pi/du       = dL_pi/da (1 - a^2) + alpha / B * 2a        (d log pi / du = 2 tanh u)
//!   dL_pi/dm       = dL_pi/du
//!   dL_pi/dlog sigma = (dL_pi/du sigma eps - alpha / B) [lo <= log sigma <= hi]
//!   dL_alpha/dlog alpha = -mean (log pi + H_target)

pub mod config;
pub mod pack;

use super::twin_critics::{TwinCritics, TwinPasses};
use super::{Algorithm, Checkpointed, standard_normal};
use crate::adam::Adam;
use crate::algorithms::ddpg::td_target;
use crate::backprop::{Layers, Pass, Wanted, per_run_mean};
use crate::figures::UpdateFigures;
use crate::flat::FlatParameters;
use crate::networks::{ActorNet, CriticNet, Mlp};
use crate::q_max::QMax;
use crate::replay::Batch;
use anyhow::Result;
use cocrit_protocol::ActorLayout;
use cocrit_protocol::config::LearnerSection;
use config::SacConfig;
use tch::{Device, Kind, Tensor};

/// log(2 pi) / 2.
const HALF_LOG_TWO_PI: f64 = 0.918_938_533_204_672_8;

/// A reparameterized sample of `actor`'s squashed Gaussian at `obs` with standard normal
/// `eps` ([rows, act]): the action tanh(u) and log pi of it ([rows, 1], summed over action
/// dimensions), u = m + exp(clamp(log sigma, lo, hi)) eps.
pub fn sample_with_log_prob(actor: &ActorNet, obs: &Tensor, eps: &Tensor, (lo, hi): (f64, f64)) -> (Tensor, Tensor) {
    let (mean, log_std) = actor.gaussian(obs);
    let sample = SquashedSample::new(&mean, &log_std, eps, &LogStdRange::One(lo, hi));
    (sample.action, sample.log_prob)
}

/// Where log sigma is clamped: one range, or each run's of a pack ([K, 1, 1] bounds).
enum LogStdRange {
    One(f64, f64),
    PerRun(Tensor, Tensor),
}

impl LogStdRange {
    /// The clamped log sigma, and where the raw one lies within the range (its gradient
    /// passes there).
    fn clamp(&self, raw: &Tensor) -> (Tensor, Tensor) {
        match self {
            LogStdRange::One(lo, hi) => (raw.clamp(*lo, *hi), raw.ge(*lo).logical_and(&raw.le(*hi))),
            LogStdRange::PerRun(lo, hi) => (raw.maximum(lo).minimum(hi), raw.ge_tensor(lo).logical_and(&raw.le_tensor(hi))),
        }
    }
}

/// A squashed Gaussian sample and what its gradients need.
struct SquashedSample {
    action: Tensor,
    log_prob: Tensor,
    /// sigma eps = du / dlog sigma.
    std_eps: Tensor,
    /// Where the raw log sigma lies within the clamp's range (its gradient passes there).
    log_std_in_range: Tensor,
}

impl SquashedSample {
    /// From the Gaussian's mean and raw log sigma ([rows, act] each, or [K, rows, act] for a
    /// pack's K runs).
    fn new(mean: &Tensor, raw_log_std: &Tensor, eps: &Tensor, range: &LogStdRange) -> Self {
        let (log_std, log_std_in_range) = range.clamp(raw_log_std);
        let std_eps = log_std.exp() * eps;
        let u = mean + &std_eps;
        // log N(u; m, sigma) per dimension: (u - m) / sigma is eps.
        let gaussian = eps.square() * -0.5 - &log_std - HALF_LOG_TWO_PI;
        // log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), without the rounding of 1 - tanh^2.
        let log_det = (-&u * 2.0).softplus().neg() - &u + std::f64::consts::LN_2;
        let log_prob = (gaussian - log_det * 2.0).sum_dim_intlist(-1, true, Kind::Float);
        Self { action: u.tanh(), log_prob, std_eps, log_std_in_range }
    }
}

/// The buffers of an update's passes (see `backprop`), for batches of one size.
struct Passes {
    /// The actor's Gaussian at s' (the targets) and at s (the actor step).
    next_actor: Pass,
    actor: Pass,
    twins: TwinPasses,
    /// Q1(s, a~) and Q2(s, a~) of the actor step, a~ ~ pi(s), on the first one's input.
    actor_critics: [Pass; 2],
    /// dL_pi / d(mean, raw log sigma), the actor's output gradient.
    actor_output_grad: Tensor,
}

impl Passes {
    /// Through one run's actor and critics, or each of K stacked ones (`pack`).
    fn new(rows: usize, actor: &impl Layers, critic: &impl Layers) -> Self {
        let actor_pass = Pass::for_layers(rows, actor);
        Self {
            next_actor: Pass::for_layers(rows, actor),
            actor_output_grad: actor_pass.output().zeros_like(),
            actor: actor_pass,
            twins: TwinPasses::new(rows, critic),
            actor_critics: [Pass::for_layers(rows, critic), Pass::for_layers(rows, critic)],
        }
    }
}

/// The squashed Gaussian sample at `obs` through `pass` of `actor` (its output stays in the
/// pass), with noise `eps`.
fn sample_through(pass: &Pass, actor: &impl Layers, obs: &Tensor, eps: &Tensor, range: &LogStdRange) -> SquashedSample {
    let out = pass.forward(actor, ActorNet::GAUSSIAN_ACTIVATIONS, obs);
    let (last, act) = (out.dim() as i64 - 1, *eps.size().last().expect("an action dimension"));
    SquashedSample::new(&out.narrow(last, 0, act), &out.narrow(last, act, act), eps, range)
}

/// L_pi = mean (alpha log pi(a~|s) - min_i Qi(s, a~)) through `critics` as they stand, with
/// `actor`'s parameter gradients written into its gradient buffer (no critic's); `sample` is
/// a~ from the latest forward pass of `passes.actor`, on `obs`. Stacked (a pack's K runs,
/// `alpha` [K, 1, 1]): each run's loss, [K].
fn actor_gradients<C: Layers>(passes: &Passes, actor: &impl Layers, critics: [&C; 2], obs: &Tensor, sample: &SquashedSample, alpha: &Tensor) -> Tensor {
    let last = obs.dim() - 1;
    let rows = obs.size()[last - 1] as f64;
    let (obs_dim, act) = (obs.size()[last], sample.action.size()[last]);
    let x = passes.actor_critics[0].assemble_input(&[obs, &sample.action]);
    let [q1, q2] = [0, 1].map(|i| passes.actor_critics[i].forward(critics[i], CriticNet::ACTIVATIONS, x));
    let loss = per_run_mean(&(&sample.log_prob * alpha - q1.minimum(q2)));
    // torch.minimum's gradient: to the smaller, halved on a tie.
    let first_weight = q1.lt_tensor(q2).to_kind(Kind::Float) + q1.eq_tensor(q2).to_kind(Kind::Float) * 0.5;
    let q_grads = [&first_weight * (-1.0 / rows), (1.0 - &first_weight) * (-1.0 / rows)];
    let mut action_grad = Tensor::zeros_like(&sample.action);
    for (i, q_grad) in q_grads.iter().enumerate() {
        passes.actor_critics[i].backward(critics[i], CriticNet::ACTIVATIONS, x, q_grad, Wanted::InputGradient);
        action_grad += passes.actor_critics[i].input_grad().narrow(last as i64, obs_dim, act);
    }
    let a = &sample.action;
    let alpha_per_row = alpha / rows;
    let u_grad = action_grad * (1.0 - a.square()) + a * &alpha_per_row * 2.0;
    let log_std_grad = (&u_grad * &sample.std_eps - &alpha_per_row) * sample.log_std_in_range.to_kind(Kind::Float);
    let _ = Tensor::cat_out(&passes.actor_output_grad, &[&u_grad, &log_std_grad], last as i64);
    passes.actor.backward(actor, ActorNet::GAUSSIAN_ACTIVATIONS, obs, &passes.actor_output_grad, Wanted::ParameterGradients);
    loss
}

/// The actor, the twin critics, the temperature and the optimizers.
pub struct Sac {
    pub actor: ActorNet,
    pub twins: TwinCritics,
    /// log alpha, one value, in a buffer of its own for its optimizer.
    log_alpha: FlatParameters,
    actor_opt: Adam,
    alpha_opt: Adam,
    gamma: f64,
    tau: f64,
    target_entropy: f64,
    settings: SacConfig,
    /// Made for the first batch size seen, and again when it changes.
    passes: Option<Passes>,
}

impl Sac {
    pub fn new(device: Device, layout: ActorLayout, config: &LearnerSection, settings: &SacConfig) -> Self {
        let actor = ActorNet::new(device, layout, config.init);
        let log_alpha = FlatParameters::adopt(vec![Tensor::full([1], settings.initial_alpha.ln(), (Kind::Float, device)).set_requires_grad(true)]);
        Self {
            actor_opt: Adam::new(&actor.mlp.flat, config.actor_lr),
            twins: TwinCritics::new(device, layout, config),
            // A rate of 0 keeps alpha fixed (no step is taken).
            alpha_opt: Adam::new(&log_alpha, settings.alpha_lr.max(f64::MIN_POSITIVE)),
            log_alpha,
            actor,
            gamma: config.gamma,
            tau: config.tau,
            target_entropy: settings.target_entropy_for(layout.act_dim),
            settings: settings.clone(),
            passes: None,
        }
    }

    /// The passes' buffers for batches of `rows`.
    fn ensure_passes(&mut self, rows: usize) {
        if self.passes.as_ref().is_none_or(|p| p.actor.rows() != rows) {
            self.passes = Some(Passes::new(rows, &self.actor.mlp, &self.twins.critics[0].mlp));
        }
    }

    /// The squashed Gaussian sample at `obs` through `pass` (the actor's output stays in it).
    fn sample_through(&self, pass: &Pass, obs: &Tensor, eps: &Tensor) -> SquashedSample {
        let (lo, hi) = self.log_std_range();
        sample_through(pass, &self.actor.mlp, obs, eps, &LogStdRange::One(lo, hi))
    }

    fn log_std_range(&self) -> (f64, f64) {
        (self.settings.log_std_min, self.settings.log_std_max)
    }

    /// The temperature as it stands, read to the host (logs and tests; the update uses
    /// [`Self::alpha_now`]).
    pub fn alpha(&self) -> f64 {
        self.log_alpha.values().double_value(&[0]).exp()
    }

    /// The temperature as it stands, as a one-element tensor on the networks' device that the
    /// temperature step does not change: the update reads nothing back to the host.
    fn alpha_now(&self) -> Tensor {
        self.log_alpha.values().detach().exp()
    }

    /// L_alpha of a batch's log pi (no gradient flows into the actor).
    pub fn temperature_loss(&self, log_prob: &Tensor) -> Tensor {
        -(&self.log_alpha.views()[0] * (log_prob.detach() + self.target_entropy)).mean(Kind::Float)
    }

    /// The soft TD targets of a batch with the next actions' noise `eps` (no gradient).
    pub fn targets(&mut self, batch: &Batch, eps: &Tensor, alpha: &Tensor) -> Tensor {
        self.ensure_passes(batch.size());
        tch::no_grad(|| self.targets_through(self.passes.as_ref().expect("made above"), batch, eps, alpha))
    }

    fn targets_through(&self, passes: &Passes, batch: &Batch, eps: &Tensor, alpha: &Tensor) -> Tensor {
        let next = self.sample_through(&passes.next_actor, &batch.next_obs, eps);
        let q_next = self.twins.target_min_through(&passes.twins, &batch.next_obs, &next.action) - next.log_prob * alpha;
        td_target(&batch.reward, &batch.terminated, &q_next, self.gamma)
    }

    /// One step of both critics on `batch`; returns the first critic's loss and mean Q.
    fn critic_step(&mut self, batch: &Batch, alpha: &Tensor, rng: &mut dyn rand::RngCore) -> (Tensor, Tensor) {
        let eps = standard_normal(rng, batch.size() as i64, batch.action.size()[1], batch.action.device());
        let passes = self.passes.as_ref().expect("made before the update");
        let y = self.targets_through(passes, batch, &eps, alpha);
        self.twins.step_through(&passes.twins, batch, &y)
    }

    /// One Adam step of log alpha on L_alpha, whose gradient is -mean (log pi + H_target).
    fn temperature_step(&mut self, log_prob: &Tensor) {
        let gradient = -(log_prob + self.target_entropy).mean(Kind::Float);
        self.log_alpha.gradients().shallow_clone().copy_(&gradient.view([1]));
        self.alpha_opt.step(&mut self.log_alpha);
    }
}

impl Algorithm for Sac {
    /// Critic steps on the earlier batches; on the last: the temperature step, the critic step,
    /// the actor step through the updated critics, then the soft updates of both targets.
    fn update(&mut self, critic_batches: &[Batch], _q_max: &QMax, rng: &mut dyn rand::RngCore) -> UpdateFigures {
        let (last, earlier) = critic_batches.split_last().expect("at least one batch per update");
        self.ensure_passes(last.size());
        tch::no_grad(|| {
            for batch in earlier {
                let alpha = self.alpha_now();
                let _ = self.critic_step(batch, &alpha, rng);
            }
            let eps = standard_normal(rng, last.size() as i64, last.action.size()[1], last.action.device());
            let sample = self.sample_through(&self.passes.as_ref().expect("made above").actor, &last.obs, &eps);
            let alpha = self.alpha_now();
            if self.settings.alpha_lr > 0.0 {
                self.temperature_step(&sample.log_prob);
            }
            let (critic_loss, mean_q) = self.critic_step(last, &alpha, rng);
            let critics = [&self.twins.critics[0].mlp, &self.twins.critics[1].mlp];
            let actor_loss = actor_gradients(self.passes.as_ref().expect("made above"), &self.actor.mlp, critics, &last.obs, &sample, &alpha);
            self.actor_opt.step(&mut self.actor.mlp.flat);
            self.twins.soft_update(self.tau);
            UpdateFigures { critic_loss, actor_loss, mean_q, target_clipped_share: None, rates: None, warmup_share: last.warmup_share() }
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

impl Checkpointed for Sac {
    fn networks(&self) -> Vec<(&'static str, &Mlp)> {
        [("actor", &self.actor.mlp)].into_iter().chain(self.twins.networks()).collect()
    }

    fn networks_mut(&mut self) -> Vec<(&'static str, &mut Mlp)> {
        [("actor", &mut self.actor.mlp)].into_iter().chain(self.twins.networks_mut()).collect()
    }

    fn optimizers(&self) -> Vec<(&'static str, &Adam)> {
        [("actor", &self.actor_opt), ("alpha", &self.alpha_opt)].into_iter().chain(self.twins.optimizers()).collect()
    }

    fn optimizers_mut(&mut self) -> Vec<(&'static str, &mut Adam)> {
        [("actor", &mut self.actor_opt), ("alpha", &mut self.alpha_opt)].into_iter().chain(self.twins.optimizers_mut()).collect()
    }

    fn scalars(&self) -> Vec<(&'static str, f64)> {
        vec![("log_alpha", self.alpha().ln())]
    }

    fn set_scalar(&mut self, name: &str, value: f64) -> Result<()> {
        anyhow::ensure!(name == "log_alpha", "sac has no state named '{name}'; it has: log_alpha");
        anyhow::ensure!(value.is_finite(), "sac's log_alpha must be finite, not {value}");
        let _ = tch::no_grad(|| self.log_alpha.values().shallow_clone().fill_(value));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::testing::random_buffer;
    use cocrit_protocol::PolicyHead;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn layout(obs_dim: usize, act_dim: usize) -> ActorLayout {
        ActorLayout::new(obs_dim, 32, act_dim).with_head(PolicyHead::SquashedGaussian)
    }

    fn sac(seed: i64, obs_dim: usize, act_dim: usize) -> Sac {
        tch::manual_seed(seed);
        Sac::new(Device::Cpu, layout(obs_dim, act_dim), &LearnerSection::default(), &SacConfig::default())
    }

    /// An actor of one action whose Gaussian is N(m, e^s) whatever the state: hidden weights
    /// zero, the last layer's biases m and s.
    fn constant_gaussian(m: f32, s: f32) -> ActorNet {
        let actor = ActorNet::new(Device::Cpu, layout(1, 1), cocrit_protocol::NetworkInit::Pytorch);
        let mut values = vec![0.0f32; actor.layout.param_count()];
        let n = values.len();
        values[n - 2..].copy_from_slice(&[m, s]);
        tch::no_grad(|| actor.mlp.flat.values().shallow_clone().copy_(&Tensor::from_slice(&values)));
        actor
    }

    #[test]
    fn the_log_prob_of_the_squashed_gaussian_is_the_change_of_variables_density() {
        let _generator = crate::test_generator::hold();
        let (m, s) = (0.3f64, -0.4f64);
        let actor = constant_gaussian(m as f32, s as f32);
        let obs = Tensor::zeros([201, 1], (Kind::Float, Device::Cpu));
        let eps = Tensor::linspace(-4.0, 4.0, 201, (Kind::Float, Device::Cpu)).view([201, 1]);
        let (action, log_prob) = sample_with_log_prob(&actor, &obs, &eps, (-20.0, 2.0));
        let (a, lp) = (Vec::<f32>::try_from(action.flatten(0, -1)).unwrap(), Vec::<f32>::try_from(log_prob.flatten(0, -1)).unwrap());
        let sigma = s.exp();
        // p_a(a) = N(atanh a; m, sigma) / (1 - a^2).
        let density = |a: f64| {
            let u = a.atanh();
            (-0.5 * ((u - m) / sigma).powi(2)).exp() / (sigma * (2.0 * std::f64::consts::PI).sqrt()) / (1.0 - a * a)
        };
        for (x, lp) in a.iter().zip(&lp) {
            let expected = density(f64::from(*x)).ln();
            assert!((f64::from(*lp) - expected).abs() < 2e-3 * expected.abs().max(1.0), "a = {x}: {lp} vs {expected}");
        }
        // The density integrates to 1 over (-1, 1) (midpoint rule).
        let n = 200_000;
        let integral: f64 = (0..n).map(|k| density(-1.0 + (k as f64 + 0.5) * 2.0 / n as f64) * 2.0 / n as f64).sum();
        assert!((integral - 1.0).abs() < 1e-3, "{integral}");
        // The log std is clamped: a log std of -0.4 with range [-20, -1] acts as e^-1.
        let (clamped, _) = sample_with_log_prob(&actor, &obs.narrow(0, 0, 1), &Tensor::ones([1, 1], (Kind::Float, Device::Cpu)), (-20.0, -1.0));
        assert!((clamped.double_value(&[0, 0]) - (m + (-1f64).exp()).tanh()).abs() < 1e-6);
    }

    #[test]
    fn the_temperature_loss_and_its_first_step_follow_the_entropy_gap() {
        let _generator = crate::test_generator::hold();
        let mut sac = sac(1, 3, 2);
        assert_eq!(sac.target_entropy, -2.0, "-|A|");
        assert!((sac.alpha() - 1.0).abs() < 1e-6, "initial alpha");
        // Mean log pi 1 (entropy -1, above the target -2): the loss is -log alpha (1 - 2).
        let log_prob = Tensor::from_slice(&[0.5f32, 1.5]).view([2, 1]);
        sac.set_scalar("log_alpha", 0.25).unwrap();
        let loss = sac.temperature_loss(&log_prob).double_value(&[]);
        assert!((loss - (-0.25 * (1.0 - 2.0))).abs() < 1e-6, "{loss}");
        // dL/dlog alpha = -(mean log pi + target) = 1 > 0: Adam's first step lowers log alpha by lr.
        sac.log_alpha.compute_gradients(&sac.temperature_loss(&log_prob));
        sac.alpha_opt.step(&mut sac.log_alpha);
        assert!((sac.alpha().ln() - (0.25 - 3e-4)).abs() < 1e-6, "{}", sac.alpha().ln());
        // An entropy below the target (log pi large) raises alpha instead.
        let confident = Tensor::from_slice(&[5.0f32, 5.0]).view([2, 1]);
        sac.log_alpha.compute_gradients(&sac.temperature_loss(&confident));
        assert!(sac.log_alpha.gradients().double_value(&[0]) < 0.0);
    }

    #[test]
    fn soft_targets_subtract_alpha_log_pi_at_the_sampled_next_action() {
        let _generator = crate::test_generator::hold();
        let mut s = sac(2, 4, 2);
        let buf = random_buffer(64, 4, 2, 3);
        let batch = buf.gather(&(0..64).collect::<Vec<_>>(), Device::Cpu);
        let eps = standard_normal(&mut ChaCha8Rng::seed_from_u64(4), 64, 2, Device::Cpu);
        let y = s.targets(&batch, &eps, &Tensor::from(0.3f32));
        let (a, lp) = sample_with_log_prob(&s.actor, &batch.next_obs, &eps, (-20.0, 2.0));
        let [q1, q2] = &s.twins.targets;
        let soft = q1.forward(&batch.next_obs, &a).minimum(&q2.forward(&batch.next_obs, &a)) - lp * 0.3;
        let expected = td_target(&batch.reward, &batch.terminated, &soft, 0.95);
        assert!((y - expected).abs().max().double_value(&[]) < 1e-5);
    }

    /// The update by autograd: the same steps in the same order, with the same draws.
    fn autograd_update(s: &mut Sac, batch: &Batch, rng: &mut dyn rand::RngCore) -> (Tensor, Tensor) {
        let eps = standard_normal(rng, batch.size() as i64, batch.action.size()[1], Device::Cpu);
        let (action, log_prob) = sample_with_log_prob(&s.actor, &batch.obs, &eps, s.log_std_range());
        let alpha = s.alpha_now();
        let loss = s.temperature_loss(&log_prob);
        s.log_alpha.compute_gradients(&loss);
        s.alpha_opt.step(&mut s.log_alpha);
        let next_eps = standard_normal(rng, batch.size() as i64, batch.action.size()[1], Device::Cpu);
        let y = tch::no_grad(|| {
            let (next_action, next_log_prob) = sample_with_log_prob(&s.actor, &batch.next_obs, &next_eps, s.log_std_range());
            td_target(&batch.reward, &batch.terminated, &(s.twins.target_min(&batch.next_obs, &next_action) - next_log_prob * &alpha), s.gamma)
        });
        let (critic_loss, _) = s.twins.step(batch, &y);
        let actor_loss = (&log_prob * &alpha - s.twins.min(&batch.obs, &action)).mean(Kind::Float);
        crate::algorithms::descend(&mut s.actor.mlp, &mut s.actor_opt, &actor_loss);
        s.twins.soft_update(s.tau);
        (critic_loss, actor_loss.detach())
    }

    #[test]
    fn updates_follow_the_autograd_update_closely_over_several_steps() {
        let _generator = crate::test_generator::hold();
        let buf = random_buffer(512, 4, 2, 14);
        let batches: Vec<Batch> = (0..4).map(|k| buf.gather(&(k * 128..k * 128 + 128).collect::<Vec<_>>(), Device::Cpu)).collect();
        tch::manual_seed(15);
        let mut ours = sac(15, 4, 2);
        let mut theirs = sac(15, 4, 2);
        for (mine, other) in ours.networks().into_iter().zip(theirs.networks_mut()) {
            tch::no_grad(|| other.1.flat.copy_from(&mine.1.flat));
        }
        // A log sigma range of the initial actor's middle half, so that the clamp binds for
        // some elements and not for others.
        let raw_log_std = ours.actor.gaussian(&batches[0].obs).1.flatten(0, -1);
        let quantile = |q: f64| raw_log_std.quantile_scalar(q, None, false, "linear").double_value(&[]);
        for s in [&mut ours, &mut theirs] {
            (s.settings.log_std_min, s.settings.log_std_max) = (quantile(0.25), quantile(0.75));
        }
        let (mut our_rng, mut their_rng) = (ChaCha8Rng::seed_from_u64(16), ChaCha8Rng::seed_from_u64(16));
        for batch in batches.iter().chain(&batches) {
            let figures = ours.update(std::slice::from_ref(batch), &QMax::default(), &mut our_rng);
            let (critic_loss, actor_loss) = autograd_update(&mut theirs, batch, &mut their_rng);
            for (name, a, b) in [("critic loss", &figures.critic_loss, &critic_loss), ("actor loss", &figures.actor_loss, &actor_loss)] {
                let (a, b) = (a.double_value(&[]), b.double_value(&[]));
                assert!((a - b).abs() <= 1e-4 * b.abs().max(1.0), "{name}: {a} vs {b}");
            }
            assert!((ours.alpha() - theirs.alpha()).abs() < 1e-6, "alpha: {} vs {}", ours.alpha(), theirs.alpha());
        }
        // Adam's first steps are about lr sign(g): a gradient at rounding level may flip an
        // element, so the networks are compared by their mean difference.
        for ((name, a), (_, b)) in ours.networks().into_iter().zip(theirs.networks()) {
            let moved = (a.flat.values() - b.flat.values()).abs().mean(Kind::Float).double_value(&[]);
            assert!(moved < 2e-6, "{name}: mean difference {moved}");
        }
    }

    #[test]
    fn updates_move_every_network_but_the_targets_only_by_tau_and_alpha_towards_the_target_entropy() {
        let _generator = crate::test_generator::hold();
        let mut s = sac(5, 4, 2);
        let buf = random_buffer(256, 4, 2, 6);
        let batch = buf.gather(&(0..128).collect::<Vec<_>>(), Device::Cpu);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let before: Vec<Tensor> = s.networks().iter().map(|(_, n)| n.flat.values().copy()).collect();
        let critic_before = s.twins.critics[0].mlp.flat.values().copy();
        let target_before = s.twins.targets[0].mlp.flat.values().copy();
        let figures = s.update(std::slice::from_ref(&batch), &QMax::default(), &mut rng);
        assert!(figures.critic_loss.double_value(&[]).is_finite() && figures.actor_loss.double_value(&[]).is_finite());
        for ((name, net), b) in s.networks().iter().zip(&before) {
            assert!(!net.flat.values().equal(b), "{name} did not move");
        }
        let expected = &target_before + (s.twins.critics[0].mlp.flat.values() - &target_before) * 0.005;
        assert!((s.twins.targets[0].mlp.flat.values() - expected).abs().max().double_value(&[]) < 1e-6);
        assert!(!s.twins.critics[0].mlp.flat.values().equal(&critic_before));
        // A fresh policy's entropy is far above -|A|: alpha falls, step after step.
        let mut alpha = s.alpha();
        assert!(alpha < 1.0);
        for _ in 0..20 {
            s.update(std::slice::from_ref(&batch), &QMax::default(), &mut rng);
            assert!(s.alpha() < alpha);
            alpha = s.alpha();
        }
    }
}
