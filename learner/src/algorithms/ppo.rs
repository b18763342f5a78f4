//! Proximal policy optimization (Schulman et al. 2017), clipped surrogate objective, over one
//! iteration's rollout (see `rollout`):
//!
//!   r_t   = exp(log pi(a_t|s_t) - log pi_old(a_t|s_t))
//!   L_pi  = -mean min(r_t A_t, clip(r_t, 1 - eps, 1 + eps) A_t)   A_t normalized per minibatch
//!   L_V   = mean (R_t - V(s_t))^2
//!   L     = L_pi - c_H H(pi) + c_V L_V
//!
//! `epochs` passes over the rollout in shuffled minibatches, a clipped-gradient Adam step on
//! both networks per minibatch (settings in `[ppo]`, SB3's defaults where the papers are silent;
//! no value clipping and no KL early stop, SB3's defaults too).

pub mod config;

use super::actor_value::{ActorValue, OnPolicyFigures};
use super::rollout::Rollout;
use super::OnPolicy;
use cocrit_protocol::config::LearnerSection;
use config::PpoConfig;
use cocrit_protocol::ActorLayout;
use rand::seq::SliceRandom;
use tch::{Device, Kind, Tensor};

/// One minibatch's losses and figures.
#[derive(Debug)]
pub struct PpoLosses {
    pub total: Tensor,
    pub policy: Tensor,
    pub value: Tensor,
    pub entropy: Tensor,
    pub approx_kl: Tensor,
    pub clip_fraction: Tensor,
}

pub struct Ppo {
    pub nets: ActorValue,
    settings: PpoConfig,
}

impl Ppo {
    pub fn new(device: Device, layout: ActorLayout, learner: &LearnerSection, settings: &PpoConfig) -> Self {
        Self { nets: ActorValue::new(device, layout, learner, settings.learning_rate, settings.initial_log_std, settings.max_grad_norm), settings: settings.clone() }
    }

    /// The losses of the rollout's rows `index`.
    pub fn losses(&self, rollout: &Rollout, index: &Tensor) -> PpoLosses {
        let pick = |t: &Tensor| t.index_select(0, index);
        let (obs, actions, old_log_probs, returns) = (pick(&rollout.obs), pick(&rollout.actions), pick(&rollout.log_probs), pick(&rollout.returns));
        let mut advantages = pick(&rollout.advantages);
        if self.settings.normalize_advantages && index.size()[0] > 1 {
            advantages = (&advantages - advantages.mean(Kind::Float)) / (advantages.std(true) + 1e-8);
        }
        let (log_probs, log_std) = self.nets.log_prob(&obs, &actions);
        let log_ratio = &log_probs - old_log_probs;
        let ratio = log_ratio.exp();
        let eps = self.settings.clip_range;
        let surrogate = (&ratio * &advantages).minimum(&(ratio.clamp(1.0 - eps, 1.0 + eps) * &advantages));
        let policy = -surrogate.mean(Kind::Float);
        let value = super::mse(&self.nets.value.forward(&obs), &returns);
        let entropy = super::gaussian::entropy(&log_std);
        let total = &policy - &entropy * self.settings.entropy_coef + &value * self.settings.value_coef;
        let (approx_kl, clip_fraction) = tch::no_grad(|| (((&ratio - 1.0) - &log_ratio).mean(Kind::Float), (&ratio - 1.0).abs().gt(eps).to_kind(Kind::Float).mean(Kind::Float)));
        PpoLosses { total, policy, value, entropy, approx_kl, clip_fraction }
    }

    /// `epochs` passes over `rollout` in minibatches shuffled by `rng` (the last of a pass may
    /// be smaller), one clipped Adam step each.
    pub fn update(&mut self, rollout: &Rollout, rng: &mut dyn rand::RngCore) -> OnPolicyFigures {
        let device = rollout.obs.device();
        let mut order: Vec<i64> = (0..rollout.len as i64).collect();
        let mut last = None;
        let (mut kl_sum, mut clip_sum, mut minibatches) = (Tensor::zeros([], (Kind::Float, device)), Tensor::zeros([], (Kind::Float, device)), 0);
        for epoch in 0..self.settings.epochs {
            order.shuffle(rng);
            let last_epoch = epoch + 1 == self.settings.epochs;
            for chunk in order.chunks(self.settings.minibatch_size) {
                let index = Tensor::from_slice(chunk).to_device(device);
                let losses = self.losses(rollout, &index);
                let grad_norm = self.nets.descend(&losses.total);
                if last_epoch {
                    kl_sum += &losses.approx_kl;
                    clip_sum += &losses.clip_fraction;
                    minibatches += 1;
                }
                last = Some((losses, grad_norm));
            }
        }
        let (losses, grad_norm) = last.expect("a rollout of at least one step and at least one epoch");
        let entropy = tch::no_grad(|| super::gaussian::entropy(self.nets.actor.mlp.log_std().expect("a Gaussian actor")));
        OnPolicyFigures {
            policy_loss: losses.policy.detach(),
            value_loss: losses.value.detach(),
            entropy,
            grad_norm: grad_norm.detach(),
            approx_kl: Some(kl_sum / minibatches as f64),
            clip_fraction: Some(clip_sum / minibatches as f64),
            gradient_steps: (self.settings.epochs * minibatches) as u64,
        }
    }
}

impl OnPolicy for Ppo {
    fn update(&mut self, rollout: &Rollout, rng: &mut dyn rand::RngCore) -> OnPolicyFigures {
        Ppo::update(self, rollout, rng)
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
    use rand::SeedableRng;

    fn layout() -> ActorLayout {
        ActorLayout::new(2, 16, 1).with_head(PolicyHead::Gaussian)
    }

    /// A rollout of `n` steps whose stored log-probabilities are `offset` below the current
    /// policy's, so the ratios are exp(offset); advantages alternate +1 / -1 (values 0,
    /// rewards +-1, every step terminal).
    fn rollout(ppo: &Ppo, n: usize, offset: f32) -> Rollout {
        let obs = Tensor::randn([n as i64, 2], (Kind::Float, Device::Cpu));
        let actions = Tensor::randn([n as i64, 1], (Kind::Float, Device::Cpu));
        let log_probs = Vec::<f32>::try_from(tch::no_grad(|| ppo.nets.log_prob(&obs, &actions).0).flatten(0, -1)).unwrap();
        let (obs, actions) = (Vec::<f32>::try_from(obs.flatten(0, -1)).unwrap(), Vec::<f32>::try_from(actions.flatten(0, -1)).unwrap());
        let mut payload = Vec::new();
        for t in 0..n {
            let reward = if t % 2 == 0 { 1.0 } else { -1.0 };
            SegmentStep { obs: &obs[2 * t..2 * t + 2], action: &actions[t..t + 1], reward, terminated: true, truncated: false, log_prob: log_probs[t] - offset, value: 0.0, next_value: 0.0 }.append_to(&mut payload);
        }
        Rollout::new([payload.as_slice()], 2, 1, 0.95, 0.95, Device::Cpu)
    }

    #[test]
    fn the_clipped_objective_against_its_closed_form() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(11);
        let settings = PpoConfig { normalize_advantages: false, entropy_coef: 0.01, value_coef: 0.5, ..Default::default() };
        let ppo = Ppo::new(Device::Cpu, layout(), &LearnerSection::default(), &settings);
        let all = Tensor::arange(8, (Kind::Int64, Device::Cpu));
        for (offset, expected_clipped) in [(0.0f32, 0.0), (0.1, 0.0), (0.5, 1.0), (-0.5, 1.0)] {
            let r = rollout(&ppo, 8, offset);
            let l = ppo.losses(&r, &all);
            let ratio = f64::from(offset).exp();
            // A = +1: min(r, clip(r)); A = -1: min(-r, -clip(r)) = -max(r, clip(r)).
            let clipped = ratio.clamp(0.8, 1.2);
            let expected_policy = -(ratio.min(clipped) - ratio.max(clipped)) / 2.0;
            assert!((l.policy.double_value(&[]) - expected_policy).abs() < 1e-5, "offset {offset}: {} vs {expected_policy}", l.policy.double_value(&[]));
            assert!((l.clip_fraction.double_value(&[]) - expected_clipped).abs() < 1e-6, "offset {offset}");
            let kl = (ratio - 1.0) - f64::from(offset);
            assert!((l.approx_kl.double_value(&[]) - kl).abs() < 1e-5);
            // Values 0 against returns +-1; the entropy of the starting log std.
            let v = tch::no_grad(|| ppo.nets.value.forward(&r.obs));
            let value = (v - &r.returns).square().mean(Kind::Float).double_value(&[]);
            assert!((l.value.double_value(&[]) - value).abs() < 1e-6);
            let h = 0.5 + 0.5 * (2.0 * std::f64::consts::PI).ln();
            assert!((l.entropy.double_value(&[]) - h).abs() < 1e-5, "log std 0");
            let total = l.policy.double_value(&[]) - 0.01 * h + 0.5 * value;
            assert!((l.total.double_value(&[]) - total).abs() < 1e-5);
        }
    }

    #[test]
    fn normalized_advantages_have_mean_zero_and_unit_std_per_minibatch() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(12);
        let ppo = Ppo::new(Device::Cpu, layout(), &LearnerSection::default(), &PpoConfig::default());
        // Ratio 1 everywhere: L_pi = -mean of the normalized advantages = 0 whatever they were.
        let r = rollout(&ppo, 6, 0.0);
        let l = ppo.losses(&r, &Tensor::from_slice(&[0i64, 1, 2, 4]));
        assert!(l.policy.double_value(&[]).abs() < 1e-6, "{}", l.policy.double_value(&[]));
        // One row: no normalization (its std is undefined), L_pi = -A.
        let one = ppo.losses(&r, &Tensor::from_slice(&[1i64]));
        assert!((one.policy.double_value(&[]) - 1.0).abs() < 1e-5);
    }

    #[test]
    fn an_update_takes_epochs_times_minibatches_steps_and_improves_the_surrogate() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(13);
        let settings = PpoConfig { epochs: 3, minibatch_size: 4, ..Default::default() };
        let mut ppo = Ppo::new(Device::Cpu, layout(), &LearnerSection::default(), &settings);
        let r = rollout(&ppo, 10, 0.0);
        let before = ppo.losses(&r, &Tensor::arange(10, (Kind::Int64, Device::Cpu))).total.double_value(&[]);
        let figures = ppo.update(&r, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
        let steps = ppo.nets.optimizers().iter().map(|(_, o)| o.step).collect::<Vec<_>>();
        assert_eq!(steps, [9, 9], "3 epochs x ceil(10 / 4) minibatches, on both networks");
        let after = ppo.losses(&r, &Tensor::arange(10, (Kind::Int64, Device::Cpu))).total.double_value(&[]);
        assert!(after < before, "the loss falls on its own data: {before} -> {after}");
        let kl = figures.approx_kl.unwrap().double_value(&[]);
        assert!(kl >= 0.0 && kl.is_finite(), "{kl}");
        assert!(figures.grad_norm.double_value(&[]) > 0.0);
    }
}
