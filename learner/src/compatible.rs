//! The compatible critic (eq. 22-24 of the paper).
//!
//!   e_i    = exp(d(a_i, mu(s_i))) + exp(d(mu(s_i), mu'(s_i)))      d: squared distance,
//!                                                                  reduced over action dims
//!   b      = mean_j e_j over the whole replay buffer                (every f env steps)
//!   rate_i = clip(e_i / b, 1 - lambda, 1 + lambda)                  (a constant in the loss)
//!   L      = mean_i rate_i (y_i - Q(s_i, a_i))^2
//!
//! With lambda = 0 every rate is 1 and L is DDPG's loss; when mu = mu' and a = mu(s), e = 2.

use crate::networks::ActorNet;
use crate::replay::ReplayBuffer;
use cocrit_protocol::EnergyReduction;
use tch::{Kind, Tensor};

/// Transitions per forward pass of the baseline computation.
const BASELINE_CHUNK: usize = 4096;

/// Energy of each transition, shape [B, 1], without gradient.
pub fn energy(action: &Tensor, mu: &Tensor, mu_target: &Tensor, reduction: EnergyReduction) -> Tensor {
    let reduce = |d: Tensor| match reduction {
        EnergyReduction::Mean => d.mean_dim(1, true, Kind::Float),
        EnergyReduction::Sum => d.sum_dim_intlist(1, true, Kind::Float),
    };
    let policy_gap = reduce((action - mu).square());
    let target_gap = reduce((mu - mu_target).square());
    policy_gap.exp() + target_gap.exp()
}

/// The energies of a batch of states and actions under the current and target actors.
pub fn batch_energy(obs: &Tensor, action: &Tensor, actor: &ActorNet, actor_target: &ActorNet, reduction: EnergyReduction) -> Tensor {
    tch::no_grad(|| energy(action, &actor.forward(obs), &actor_target.forward(obs), reduction))
}

/// rate = clip(e / baseline, 1 - lambda, 1 + lambda).
pub fn rates(energy: &Tensor, baseline: f64, lambda: f64) -> Tensor {
    (energy / baseline).clamp(1.0 - lambda, 1.0 + lambda)
}

/// mean rate (y - q)^2.
pub fn weighted_critic_loss(q: &Tensor, target: &Tensor, rates: &Tensor) -> Tensor {
    (rates * (q - target).square()).mean(Kind::Float)
}

/// The baseline: mean energy over every transition in the buffer, in batched forward passes
/// without gradients.
pub fn baseline(replay: &ReplayBuffer, actor: &ActorNet, actor_target: &ActorNet, reduction: EnergyReduction) -> f64 {
    let mut sum = 0.0;
    let mut start = 0;
    while start < replay.len() {
        let end = (start + BASELINE_CHUNK).min(replay.len());
        let batch = replay.gather(&(start..end).collect::<Vec<_>>());
        sum += batch_energy(&batch.obs, &batch.action, actor, actor_target, reduction).sum(Kind::Double).double_value(&[]);
        start = end;
    }
    sum / replay.len().max(1) as f64
}

/// Statistics of one batch's rates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateStats {
    pub mean: f64,
    pub min: f64,
    pub max: f64,
    /// Share of rates at the lower bound 1 - lambda (energy far below the baseline).
    pub clipped_low: f64,
    /// Share of rates at the upper bound 1 + lambda.
    pub clipped_high: f64,
}

impl RateStats {
    /// Statistics of `raw` = e / baseline before clipping, for a given lambda.
    pub fn of(raw: &Tensor, lambda: f64) -> Self {
        let clipped = raw.clamp(1.0 - lambda, 1.0 + lambda);
        let share = |mask: Tensor| mask.to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
        Self {
            mean: clipped.mean(Kind::Float).double_value(&[]),
            min: clipped.min().double_value(&[]),
            max: clipped.max().double_value(&[]),
            clipped_low: share(raw.le(1.0 - lambda)),
            clipped_high: share(raw.ge(1.0 + lambda)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_protocol::{ActorLayout, NetworkInit};
    use cocrit_protocol::messages::TransitionRow;
    use tch::Device;

    fn t(values: &[f32], cols: i64) -> Tensor {
        Tensor::from_slice(values).view([-1, cols])
    }

    #[test]
    fn energy_closed_form_for_both_reductions() {
        let a = t(&[0.0, 0.0, 1.0, -1.0], 2);
        let mu = t(&[0.5, 0.5, 1.0, 1.0], 2);
        let mu_t = t(&[0.5, -0.5, 0.0, 1.0], 2);
        let mean = Vec::<f32>::try_from(energy(&a, &mu, &mu_t, EnergyReduction::Mean).flatten(0, -1)).unwrap();
        let sum = Vec::<f32>::try_from(energy(&a, &mu, &mu_t, EnergyReduction::Sum).flatten(0, -1)).unwrap();
        // row 0: d(a, mu) = (0.25 + 0.25), d(mu, mu') = (0 + 1); row 1: (0 + 4), (1 + 0)
        let expected_mean = [0.25f32.exp() + 0.5f32.exp(), 2.0f32.exp() + 0.5f32.exp()];
        let expected_sum = [0.5f32.exp() + 1.0f32.exp(), 4.0f32.exp() + 1.0f32.exp()];
        for i in 0..2 {
            assert!((mean[i] - expected_mean[i]).abs() < 1e-5);
            assert!((sum[i] - expected_sum[i]).abs() < 1e-4);
        }
    }

    fn buffer_with_policy_actions(actor: &ActorNet, n: usize) -> ReplayBuffer {
        let layout = actor.layout;
        let mut replay = ReplayBuffer::new(n, layout.obs_dim, layout.act_dim);
        let obs = Tensor::randn([n as i64, layout.obs_dim as i64], (Kind::Float, Device::Cpu));
        let actions = tch::no_grad(|| actor.forward(&obs));
        let obs_v = Vec::<f32>::try_from(obs.flatten(0, -1)).unwrap();
        let act_v = Vec::<f32>::try_from(actions.flatten(0, -1)).unwrap();
        let mut row = Vec::new();
        for i in 0..n {
            row.clear();
            let o = &obs_v[i * layout.obs_dim..(i + 1) * layout.obs_dim];
            let a = &act_v[i * layout.act_dim..(i + 1) * layout.act_dim];
            TransitionRow { obs: o, action: a, reward: 0.5, next_obs: o, terminated: false }.append_to(&mut row);
            replay.push_row(&row);
        }
        replay
    }

    #[test]
    fn at_convergence_every_energy_is_two_and_every_rate_is_one() {
        tch::manual_seed(5);
        let layout = ActorLayout { obs_dim: 4, hidden: 32, act_dim: 3 };
        let actor = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        let target = actor.duplicate();
        let replay = buffer_with_policy_actions(&actor, 300);
        let batch = replay.gather(&(0..300).collect::<Vec<_>>());
        let e = batch_energy(&batch.obs, &batch.action, &actor, &target, EnergyReduction::Mean);
        assert!(f64::try_from((&e - 2.0).abs().max()).unwrap() < 1e-6);
        let b = baseline(&replay, &actor, &target, EnergyReduction::Mean);
        assert!((b - 2.0).abs() < 1e-6, "{b}");
        let r = rates(&e, b, 0.7);
        assert!(f64::try_from((&r - 1.0).abs().max()).unwrap() < 1e-6);
    }

    #[test]
    fn baseline_equals_the_brute_force_mean_and_rates_stay_in_bounds() {
        tch::manual_seed(6);
        let layout = ActorLayout { obs_dim: 3, hidden: 16, act_dim: 2 };
        let actor = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        let target = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        // Random actions, a buffer larger than one chunk and not a multiple of it.
        let n = 2 * BASELINE_CHUNK + 123;
        let mut replay = ReplayBuffer::new(n, 3, 2);
        let data = Vec::<f32>::try_from(Tensor::rand([n as i64, 5], (Kind::Float, Device::Cpu)).flatten(0, -1)).unwrap();
        let mut row = Vec::new();
        for x in data.chunks_exact(5) {
            row.clear();
            let a = [2.0 * x[3] - 1.0, 2.0 * x[4] - 1.0];
            TransitionRow { obs: &x[..3], action: &a, reward: 0.0, next_obs: &x[..3], terminated: false }.append_to(&mut row);
            replay.push_row(&row);
        }
        let mut brute = 0.0f64;
        for i in 0..n {
            let r = replay.get(i);
            let obs = Tensor::from_slice(r.obs).view([1, 3]);
            let mu = Vec::<f32>::try_from(tch::no_grad(|| actor.forward(&obs)).flatten(0, -1)).unwrap();
            let mu_t = Vec::<f32>::try_from(tch::no_grad(|| target.forward(&obs)).flatten(0, -1)).unwrap();
            let d1: f64 = r.action.iter().zip(&mu).map(|(a, m)| f64::from(a - m).powi(2)).sum::<f64>() / 2.0;
            let d2: f64 = mu.iter().zip(&mu_t).map(|(a, m)| f64::from(a - m).powi(2)).sum::<f64>() / 2.0;
            brute += d1.exp() + d2.exp();
        }
        brute /= n as f64;
        let b = baseline(&replay, &actor, &target, EnergyReduction::Mean);
        assert!((b - brute).abs() < 1e-5 * brute, "{b} vs {brute}");

        let batch = replay.gather(&(0..n).collect::<Vec<_>>());
        let e = batch_energy(&batch.obs, &batch.action, &actor, &target, EnergyReduction::Mean);
        for lambda in [0.0, 0.1, 0.4, 0.7, 1.0] {
            let r = rates(&e, b * 1.3, lambda);
            let (lo, hi) = (r.min().double_value(&[]), r.max().double_value(&[]));
            assert!(lo >= 1.0 - lambda - 1e-6 && hi <= 1.0 + lambda + 1e-6, "lambda {lambda}: [{lo}, {hi}]");
            let stats = RateStats::of(&(&e / (b * 1.3)), lambda);
            assert!(stats.min >= 1.0 - lambda - 1e-6 && stats.max <= 1.0 + lambda + 1e-6);
            assert!((0.0..=1.0).contains(&stats.clipped_low) && (0.0..=1.0).contains(&stats.clipped_high));
        }
        // With lambda = 0 every rate is exactly 1.
        let r0 = rates(&e, b, 0.0);
        assert_eq!(f64::try_from((&r0 - 1.0).abs().max()).unwrap(), 0.0);
    }
}
