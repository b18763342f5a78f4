//! D4PG (Barth-Maron et al. 2018, "Distributed Distributional Deterministic Policy
//! Gradients") on this pipeline's uniform replay, one update per call:
//!
//!   z_j    = v_min + j (v_max - v_min) / (K - 1),  j < K          the atoms
//!   p'     = softmax Z'(s', mu'(s'))                              the target distribution
//!   Tz_j   = clip(r + gamma^m (1 - terminated) z_j, v_min, v_max)   its N-step Bellman image
//!   Phi    = (Tz, p') projected onto the atoms                     each mass split between the
//!                                                                  two atoms around it
//!   L_Z    = -mean sum_j Phi_j log softmax Z(s, a)_j               cross-entropy
//!   L_mu   = -mean sum_j softmax Z(s, mu(s))_j z_j                 ascent on the mean
//!   theta' <- tau theta + (1 - tau) theta'                         both targets
//!
//! r is an N-step row's discounted reward and m the steps it spans (the actors' N-step adder,
//! `cocrit_actors::nstep`). K, N, v_min and v_max are `[d4pg]`'s; the actors explore with
//! `[actor]`'s Gaussian noise. The overestimation probe and the compatibility scores read the
//! distribution's mean. Gradients by autograd.

pub mod config;

use super::{Algorithm, Checkpointed, descend};
use crate::adam::Adam;
use crate::figures::UpdateFigures;
use crate::networks::{ActorNet, CriticNet, Mlp};
use crate::q_max::QMax;
use crate::replay::Batch;
use anyhow::Result;
use cocrit_protocol::ActorLayout;
use cocrit_protocol::config::LearnerSection;
use config::D4pgConfig;
use tch::{Device, Kind, Tensor};

/// Projects the distribution of masses `probs` at the points `points` ([rows, K] each) onto
/// the K atoms evenly spaced on [v_min, v_max]: points beyond the bounds count as at them, and
/// a point between two atoms gives each a share of its mass by its nearness. Rows of `probs`
/// that sum to 1 project to rows that sum to 1.
pub fn project(points: &Tensor, probs: &Tensor, (v_min, v_max): (f64, f64)) -> Tensor {
    let atoms = probs.size()[1];
    let spacing = (v_max - v_min) / (atoms - 1) as f64;
    let position = (points.clamp(v_min, v_max) - v_min) / spacing;
    // Rounding can put a point a hair beyond the last atom.
    let position = position.clamp(0.0, (atoms - 1) as f64);
    let (lower, upper) = (position.floor(), position.ceil());
    // A point on an atom (lower == upper) gives that atom all its mass.
    let on_atom = lower.eq_tensor(&upper).to_kind(Kind::Float);
    let to_lower = probs * (&upper - &position + on_atom);
    let to_upper = probs * (&position - &lower);
    probs.zeros_like().scatter_add(1, &lower.to_kind(Kind::Int64), &to_lower).scatter_add(1, &upper.to_kind(Kind::Int64), &to_upper)
}

/// The actor, the categorical critic, their targets and optimizers.
pub struct D4pg {
    pub actor: ActorNet,
    pub actor_target: ActorNet,
    pub critic: CriticNet,
    pub critic_target: CriticNet,
    actor_opt: Adam,
    critic_opt: Adam,
    gamma: f64,
    tau: f64,
    bounds: (f64, f64),
}

impl D4pg {
    pub fn new(device: Device, layout: ActorLayout, config: &LearnerSection, settings: &D4pgConfig) -> Self {
        let actor = ActorNet::new(device, layout, config.init);
        let bounds = (settings.v_min, settings.v_max);
        let critic = CriticNet::categorical(device, layout.obs_dim, layout.act_dim, layout.hidden, config.init, settings.atoms, bounds);
        Self {
            actor_target: actor.duplicate(),
            critic_target: critic.duplicate(),
            actor_opt: Adam::new(&actor.mlp.flat, config.actor_lr),
            critic_opt: Adam::new(&critic.mlp.flat, config.critic_lr),
            actor,
            critic,
            gamma: config.gamma,
            tau: config.tau,
            bounds,
        }
    }

    /// The projected target distribution Phi of a batch (no gradient).
    pub fn target_distribution(&self, batch: &Batch) -> Tensor {
        tch::no_grad(|| {
            let support = self.critic_target.support().expect("a categorical critic");
            let next_action = self.actor_target.forward(&batch.next_obs);
            let probs = self.critic_target.logits(&batch.next_obs, &next_action).softmax(1, Kind::Float);
            // gamma^m (1 - terminated), per row.
            let discount = (&batch.steps * self.gamma.ln()).exp() * (1.0 - &batch.terminated);
            let points = &batch.reward + discount * support.unsqueeze(0);
            project(&points, &probs, self.bounds)
        })
    }

    /// One critic step on `batch`; returns its loss and the mean of Q(s, a).
    fn critic_step(&mut self, batch: &Batch) -> (Tensor, Tensor) {
        let target = self.target_distribution(batch);
        let logits = self.critic.logits(&batch.obs, &batch.action);
        let loss = -(target * logits.log_softmax(1, Kind::Float)).sum_dim_intlist(1, false, Kind::Float).mean(Kind::Float);
        descend(&mut self.critic.mlp, &mut self.critic_opt, &loss);
        let support = self.critic.support().expect("a categorical critic");
        let mean_q = tch::no_grad(|| logits.softmax(1, Kind::Float).matmul(&support.unsqueeze(1)).mean(Kind::Float));
        (loss.detach(), mean_q)
    }
}

impl Algorithm for D4pg {
    /// A critic step per batch, an actor step on the last one through the updated critic, then
    /// both soft target updates.
    fn update(&mut self, critic_batches: &[Batch], _q_max: &QMax, _rng: &mut dyn rand::RngCore) -> UpdateFigures {
        let mut last = None;
        for batch in critic_batches {
            last = Some(self.critic_step(batch));
        }
        let (critic_loss, mean_q) = last.expect("at least one batch per update");
        let batch = critic_batches.last().expect("at least one batch per update");
        let actor_loss = -self.critic.forward(&batch.obs, &self.actor.forward(&batch.obs)).mean(Kind::Float);
        descend(&mut self.actor.mlp, &mut self.actor_opt, &actor_loss);
        tch::no_grad(|| {
            self.actor_target.mlp.soft_update_from(&self.actor.mlp, self.tau);
            self.critic_target.mlp.soft_update_from(&self.critic.mlp, self.tau);
        });
        UpdateFigures { critic_loss, actor_loss: actor_loss.detach(), mean_q, target_clipped_share: None, rates: None, warmup_share: batch.warmup_share() }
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

impl Checkpointed for D4pg {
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
        Vec::new()
    }

    fn set_scalar(&mut self, name: &str, _value: f64) -> Result<()> {
        anyhow::bail!("d4pg has no state named '{name}'; it has none")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::testing::random_buffer;
    use crate::replay::ReplayBuffer;
    use cocrit_protocol::messages::TransitionRow;
    use rand::SeedableRng;

    fn rows(values: &[&[f32]]) -> Tensor {
        Tensor::from_slice(&values.concat()).view([values.len() as i64, values[0].len() as i64])
    }

    fn vec2(t: &Tensor) -> Vec<Vec<f32>> {
        Vec::<Vec<f32>>::try_from(t).unwrap()
    }

    #[test]
    fn the_projection_splits_mass_between_neighbours_keeps_it_and_piles_it_at_the_bounds() {
        // Atoms -1, 0, 1, 2.
        let bounds = (-1.0, 2.0);
        let probs = rows(&[&[0.25, 0.25, 0.25, 0.25], &[0.1, 0.2, 0.3, 0.4], &[0.5, 0.0, 0.5, 0.0], &[0.25, 0.25, 0.25, 0.25]]);
        let points = rows(&[
            &[-1.0, 0.0, 1.0, 2.0],  // on the atoms: unchanged
            &[-0.5, 0.5, 1.5, 1.75], // between: halves, and a quarter-three-quarters split
            &[-7.0, 0.0, 9.0, 0.0],  // beyond the bounds: at them
            &[0.3, 0.3, 0.3, 0.3],   // all at one point: 0.7 to atom 0, 0.3 to atom 1
        ]);
        let projected = vec2(&project(&points, &probs, bounds));
        let expected = [
            vec![0.25, 0.25, 0.25, 0.25],
            vec![0.05, 0.05 + 0.1, 0.1 + 0.15 + 0.1, 0.15 + 0.3],
            vec![0.5, 0.0, 0.0, 0.5],
            vec![0.0, 0.7, 0.3, 0.0],
        ];
        for (row, (got, want)) in projected.iter().zip(&expected).enumerate() {
            for (g, w) in got.iter().zip(want) {
                assert!((g - w).abs() < 1e-6, "row {row}: {got:?} vs {want:?}");
            }
            assert!((got.iter().sum::<f32>() - 1.0).abs() < 1e-6, "row {row} keeps its mass");
        }
    }

    #[test]
    fn random_distributions_keep_their_mass_and_their_mean_where_nothing_is_clipped() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(3);
        let probs = Tensor::rand([64, 51], (Kind::Float, Device::Cpu)).softmax(1, Kind::Float);
        let support = Tensor::linspace(-10.0, 10.0, 51, (Kind::Float, Device::Cpu));
        // An N-step image within the bounds: 0.5 z + 1.
        let points = (support.unsqueeze(0) * 0.5 + 1.0).expand([64, 51], false);
        let projected = project(&points, &probs, (-10.0, 10.0));
        let mass = projected.sum_dim_intlist(1, false, Kind::Float);
        assert!((mass - 1.0).abs().max().double_value(&[]) < 1e-5);
        // Linear interpolation onto the atoms keeps the mean.
        let mean_before = (&probs * &points).sum_dim_intlist(1, false, Kind::Float);
        let mean_after = projected.matmul(&support.unsqueeze(1)).squeeze_dim(1);
        assert!((mean_before - mean_after).abs().max().double_value(&[]) < 1e-4);
    }

    #[test]
    fn targets_discount_n_step_rows_by_gamma_to_their_steps_and_stop_at_terminal_states() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(4);
        let settings = D4pgConfig { atoms: 11, v_min: -10.0, v_max: 10.0, ..Default::default() };
        let d = D4pg::new(Device::Cpu, ActorLayout::new(2, 16, 1), &LearnerSection::default(), &settings);
        let mut buf = ReplayBuffer::new(3, 2, 1);
        let mut row = Vec::new();
        for (steps, terminated) in [(1, false), (3, false), (2, true)] {
            row.clear();
            TransitionRow { obs: &[0.1, 0.2], action: &[0.3], reward: 1.0, next_obs: &[0.4, 0.5], terminated, from_warmup: false, steps }.append_to(&mut row);
            buf.push_row(&row);
        }
        let batch = buf.gather(&[0, 1, 2], Device::Cpu);
        let target = d.target_distribution(&batch);
        let probs = tch::no_grad(|| d.critic_target.logits(&batch.next_obs, &d.actor_target.forward(&batch.next_obs)).softmax(1, Kind::Float));
        let support = d.critic_target.support().unwrap().unsqueeze(0);
        for (k, discount) in [0.95f64, 0.95f64.powi(3), 0.0].into_iter().enumerate() {
            let k = k as i64;
            let expected = project(&(&support * discount + 1.0), &probs.narrow(0, k, 1), (-10.0, 10.0));
            assert!((target.narrow(0, k, 1) - expected).abs().max().double_value(&[]) < 1e-6, "row {k}");
        }
        // The terminal row's whole mass is at its reward 1, halfway between the atoms 0 and 2.
        assert!((target.double_value(&[2, 5]) - 0.5).abs() < 1e-6 && (target.double_value(&[2, 6]) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn updates_fit_the_distribution_and_q_is_its_mean() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(5);
        let settings = D4pgConfig { atoms: 21, v_min: -5.0, v_max: 5.0, ..Default::default() };
        let mut d = D4pg::new(Device::Cpu, ActorLayout::new(4, 32, 2), &LearnerSection { critic_lr: 1e-3, ..Default::default() }, &settings);
        let buf = random_buffer(256, 4, 2, 6);
        let batch = buf.gather(&(0..128).collect::<Vec<_>>(), Device::Cpu);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let first = d.update(std::slice::from_ref(&batch), &QMax::default(), &mut rng).critic_loss.double_value(&[]);
        let mut last = first;
        for _ in 0..200 {
            last = d.update(std::slice::from_ref(&batch), &QMax::default(), &mut rng).critic_loss.double_value(&[]);
        }
        assert!(last < 0.8 * first, "the cross-entropy falls: {first} -> {last}");
        let logits = d.critic.logits(&batch.obs, &batch.action);
        let mean = logits.softmax(1, Kind::Float).matmul(&d.critic.support().unwrap().unsqueeze(1));
        assert!((d.critic.forward(&batch.obs, &batch.action) - mean).abs().max().double_value(&[]) < 1e-6, "Q is the distribution's mean");
    }
}
