//! The compatible critic (eq. 22-24 of the paper).
//!
//!   e_i    = exp(d(a_i, mu(s_i))) + exp(d(mu(s_i), mu'(s_i)))      d: squared distance
//!   b      = mean_j e_j over the replay buffer                      (every f env steps)
//!   rate_i = clip(e_i / b, 1 - lambda, 1 + lambda)                  (a constant in the loss)
//!   L      = mean_i rate_i (y_i - Q(s_i, a_i))^2
//!
//! `energy_reduction` says what d is: the squared distance's mean or sum over action
//! dimensions (one energy per row), or `elementwise`, eq. 22 read literally in PyTorch: one
//! energy e_ij = exp((a_ij - mu_ij)^2) + exp((mu_ij - mu'_ij)^2) per action dimension j, the
//! baseline the mean over every element, the rate clipped per element. A row's TD error is one
//! number, so the element-wise loss `(rate * (y - Q)^2).mean()` (PyTorch broadcasting a [B, A]
//! rate against a [B, 1] error) is L = mean_i mean_j rate_ij (y_i - Q_i)^2
//! = mean_i (mean_j rate_ij) (y_i - Q_i)^2: each TD error weighs the mean of its row's rates.
//!
//! With `warmup_rows_in_baseline = false` the warm-up's uniformly random rows are left out of
//! the baseline's mean and weigh 1; with no other rows in the buffer there is no baseline
//! (NaN) and every row weighs 1. With lambda = 0 every rate is 1 and L is DDPG's loss; when
//! mu = mu' and a = mu(s), e = 2 per row (per element).

use crate::networks::ActorNet;
use crate::replay::{Batch, ReplayBuffer};
use crate::algorithms::ddpg::config::{DdpgConfig, EnergyReduction};
use tch::{Kind, Tensor};

/// Transitions per forward pass of the baseline computation.
const BASELINE_CHUNK: usize = 4096;

/// How the compatible critic weighs a batch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weighting {
    pub lambda: f64,
    pub reduction: EnergyReduction,
    pub warmup_rows_in_baseline: bool,
}

impl Weighting {
    pub fn of(config: &DdpgConfig) -> Self {
        Self { lambda: config.compat_lambda, reduction: config.energy_reduction, warmup_rows_in_baseline: config.warmup_rows_in_baseline }
    }

    /// Which rows of a batch get rates and count in the baseline, [B, 1] (bool).
    fn weighed_rows(&self, from_warmup: &Tensor) -> Tensor {
        if self.warmup_rows_in_baseline { from_warmup.ones_like().to_kind(Kind::Bool) } else { from_warmup.eq(0.0) }
    }
}

/// Energies without gradient: [B, 1] for `mean` and `sum`, [B, act] for `elementwise`.
pub fn energy(action: &Tensor, mu: &Tensor, mu_target: &Tensor, reduction: EnergyReduction) -> Tensor {
    let reduce = |d: Tensor| match reduction {
        EnergyReduction::Mean => d.mean_dim(1, true, Kind::Float),
        EnergyReduction::Sum => d.sum_dim_intlist(1, true, Kind::Float),
        EnergyReduction::Elementwise => d,
    };
    let policy_gap = reduce((action - mu).square());
    let target_gap = reduce((mu - mu_target).square());
    policy_gap.exp() + target_gap.exp()
}

/// The energies of a batch of states and actions under the current and target actors.
pub fn batch_energy(obs: &Tensor, action: &Tensor, actor: &ActorNet, actor_target: &ActorNet, reduction: EnergyReduction) -> Tensor {
    tch::no_grad(|| energy(action, &actor.forward(obs), &actor_target.forward(obs), reduction))
}

/// mean rate (y - q)^2, a [B, A] rate broadcast against the [B, 1] squared error.
pub fn weighted_critic_loss(q: &Tensor, target: &Tensor, rates: &Tensor) -> Tensor {
    (rates * (q - target).square()).mean(Kind::Float)
}

/// The weight of each row's TD error, [B, 1]: the mean of its rates (the rate itself with one
/// rate per row). `weighted_critic_loss` = mean_i weight_i (y_i - Q_i)^2.
pub fn row_weights(rates: &Tensor) -> Tensor {
    if rates.size()[1] == 1 { rates.shallow_clone() } else { rates.mean_dim(1, true, Kind::Float) }
}

/// The baseline: mean energy over every element of the buffer's weighed rows (all rows, or
/// those not from the warm-up), in batched forward passes without gradients. NaN when no row
/// is weighed.
pub fn baseline(replay: &ReplayBuffer, actor: &ActorNet, actor_target: &ActorNet, weighting: &Weighting) -> f64 {
    let (mut sum, mut elements) = (0.0, 0.0);
    let mut start = 0;
    while start < replay.len() {
        let end = (start + BASELINE_CHUNK).min(replay.len());
        let batch = replay.gather(&(start..end).collect::<Vec<_>>(), actor.device());
        let e = batch_energy(&batch.obs, &batch.action, actor, actor_target, weighting.reduction);
        let weighed = weighting.weighed_rows(&batch.from_warmup).to_kind(Kind::Float);
        sum += (&e * &weighed).sum(Kind::Double).double_value(&[]);
        elements += weighed.sum(Kind::Double).double_value(&[]) * e.size()[1] as f64;
        start = end;
    }
    if elements > 0.0 { sum / elements } else { f64::NAN }
}

/// A batch's rates and what they look like.
#[derive(Debug)]
pub struct Rates {
    /// [B, 1] or [B, act]: clip(e / baseline, 1 - lambda, 1 + lambda) for weighed rows, 1 for
    /// the others.
    pub rates: Tensor,
    /// Statistics over the weighed rows' rates, on tensors (None when the batch has none, or
    /// there is no baseline).
    pub figures: Option<RateFigures>,
}

/// The rates of a batch under `baseline`, from the current and target actors' actions on the
/// batch's states (`mu`, `mu_target`; no gradient flows into them).
pub fn batch_rates(batch: &Batch, mu: &Tensor, mu_target: &Tensor, baseline: f64, weighting: &Weighting) -> Rates {
    let weighed_rows = if weighting.warmup_rows_in_baseline { batch.size() } else { batch.size() - batch.warmup_rows };
    if !baseline.is_finite() || weighed_rows == 0 {
        return Rates { rates: batch.reward.ones_like(), figures: None };
    }
    tch::no_grad(|| {
        let (low, high) = (1.0 - weighting.lambda, 1.0 + weighting.lambda);
        let raw = energy(&batch.action, mu, mu_target, weighting.reduction) / baseline;
        let clipped = raw.clamp(low, high);
        let share = |at_bound: Tensor| at_bound.sum(Kind::Float) / (weighed_rows as f64 * raw.size()[1] as f64);
        if weighed_rows == batch.size() {
            let figures = RateFigures([clipped.mean(Kind::Float), clipped.min(), clipped.max(), share(raw.le(low)), share(raw.ge(high))]);
            return Rates { rates: clipped, figures: Some(figures) };
        }
        let weighed = batch.from_warmup.eq(0.0).expand_as(&raw);
        let rates = clipped.where_scalarother(&weighed, 1.0);
        // The others' rates are 1: the weighed ones' sum is the total less their count.
        let others = (raw.numel() - weighed_rows * raw.size()[1] as usize) as f64;
        let mean = (rates.sum(Kind::Float) - others) / (weighed_rows as f64 * raw.size()[1] as f64);
        let figures = RateFigures([
            mean,
            clipped.where_scalarother(&weighed, f64::INFINITY).min(),
            clipped.where_scalarother(&weighed, f64::NEG_INFINITY).max(),
            share(raw.le(low).logical_and(&weighed)),
            share(raw.ge(high).logical_and(&weighed)),
        ]);
        Rates { rates, figures: Some(figures) }
    })
}

/// Statistics of one batch's rates as 0-dim tensors, in the order of [`RateStats`]'s fields:
/// mean, min, max, clipped_low, clipped_high. Read to the host once per log period.
#[derive(Debug)]
pub struct RateFigures(pub [Tensor; 5]);

impl RateFigures {
    /// The figures on the host (tests and tools; the learner reads a period's at once).
    pub fn read(&self) -> RateStats {
        let [mean, min, max, clipped_low, clipped_high] = self.0.each_ref().map(|t| t.double_value(&[]));
        RateStats { mean, min, max, clipped_low, clipped_high }
    }
}

/// Statistics of one batch's rates (per element with `elementwise`).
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

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_protocol::messages::TransitionRow;
    use cocrit_protocol::{ActorLayout, NetworkInit};
    use tch::Device;

    const REDUCTIONS: [EnergyReduction; 3] = [EnergyReduction::Mean, EnergyReduction::Sum, EnergyReduction::Elementwise];

    fn t(values: &[f32], cols: i64) -> Tensor {
        Tensor::from_slice(values).view([-1, cols])
    }

    fn values(x: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(x.flatten(0, -1)).unwrap()
    }

    /// The rates of a batch under the actors' own actions on its states.
    fn rates_of(batch: &Batch, actor: &ActorNet, target: &ActorNet, baseline: f64, w: &Weighting) -> Rates {
        let (mu, mu_target) = tch::no_grad(|| (actor.forward(&batch.obs), target.forward(&batch.obs)));
        batch_rates(batch, &mu, &mu_target, baseline, w)
    }

    /// The statistics of raw rates e / b under lambda, element by element on the host.
    fn brute_stats(raw: &[f32], lambda: f64) -> RateStats {
        let (low, high) = (1.0 - lambda, 1.0 + lambda);
        let clipped: Vec<f64> = raw.iter().map(|&r| f64::from(r).clamp(low, high)).collect();
        let n = raw.len() as f64;
        RateStats {
            mean: clipped.iter().sum::<f64>() / n,
            min: clipped.iter().copied().fold(f64::INFINITY, f64::min),
            max: clipped.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            clipped_low: raw.iter().filter(|&&r| f64::from(r) <= low).count() as f64 / n,
            clipped_high: raw.iter().filter(|&&r| f64::from(r) >= high).count() as f64 / n,
        }
    }

    fn weighting(lambda: f64, reduction: EnergyReduction, warmup_rows_in_baseline: bool) -> Weighting {
        Weighting { lambda, reduction, warmup_rows_in_baseline }
    }

    #[test]
    fn energy_closed_form_for_every_reduction() {
        let a = t(&[0.0, 0.0, 1.0, -1.0], 2);
        let mu = t(&[0.5, 0.5, 1.0, 1.0], 2);
        let mu_t = t(&[0.5, -0.5, 0.0, 1.0], 2);
        let e = |r| values(&energy(&a, &mu, &mu_t, r));
        // (a - mu)^2: row 0 [0.25, 0.25], row 1 [0, 4]; (mu - mu')^2: row 0 [0, 1], row 1 [1, 0].
        let exp = f32::exp;
        let expected_mean = [exp(0.25) + exp(0.5), exp(2.0) + exp(0.5)];
        let expected_sum = [exp(0.5) + exp(1.0), exp(4.0) + exp(1.0)];
        let expected_elementwise = [exp(0.25) + exp(0.0), exp(0.25) + exp(1.0), exp(0.0) + exp(1.0), exp(4.0) + exp(0.0)];
        let close = |got: Vec<f32>, want: &[f32]| {
            assert_eq!(got.len(), want.len());
            assert!(got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-5 * w), "{got:?} vs {want:?}");
        };
        close(e(EnergyReduction::Mean), &expected_mean);
        close(e(EnergyReduction::Sum), &expected_sum);
        close(e(EnergyReduction::Elementwise), &expected_elementwise);
        assert_eq!(energy(&a, &mu, &mu_t, EnergyReduction::Elementwise).size(), vec![2, 2], "one energy per action dimension");
    }

    #[test]
    fn the_elementwise_loss_weighs_each_td_error_by_the_mean_of_its_rows_rates() {
        let q = t(&[1.0, 2.0], 1);
        let y = t(&[3.0, 1.0], 1);
        let rates = t(&[0.5, 1.5, 1.2, 0.4], 2);
        // mean_i mean_j rate_ij (y_i - q_i)^2 = ((0.5 + 1.5) / 2 * 4 + (1.2 + 0.4) / 2 * 1) / 2
        let expected = (1.0 * 4.0 + 0.8 * 1.0) / 2.0;
        assert!((weighted_critic_loss(&q, &y, &rates).double_value(&[]) - expected).abs() < 1e-6);
    }

    /// A buffer of `n` rows: obs ~ N(0, 1), and actions either the actor's own (`policy`
    /// rows) or uniform in [-1, 1]; every `warmup_every`-th row (from 0) is a warm-up row.
    fn buffer(actor: &ActorNet, n: usize, policy: bool, warmup_every: usize) -> ReplayBuffer {
        let layout = actor.layout;
        let mut replay = ReplayBuffer::new(n, layout.obs_dim, layout.act_dim);
        let obs = Tensor::randn([n as i64, layout.obs_dim as i64], (Kind::Float, Device::Cpu));
        let actions = if policy { tch::no_grad(|| actor.forward(&obs)) } else { Tensor::rand([n as i64, layout.act_dim as i64], (Kind::Float, Device::Cpu)) * 2.0 - 1.0 };
        let (obs_v, act_v) = (values(&obs), values(&actions));
        let mut row = Vec::new();
        for i in 0..n {
            row.clear();
            let o = &obs_v[i * layout.obs_dim..(i + 1) * layout.obs_dim];
            let a = &act_v[i * layout.act_dim..(i + 1) * layout.act_dim];
            TransitionRow { obs: o, action: a, reward: 0.5, next_obs: o, terminated: false, from_warmup: i % warmup_every == 0, steps: 1 }.append_to(&mut row);
            replay.push_row(&row);
        }
        replay
    }

    #[test]
    fn at_convergence_every_energy_is_two_and_every_rate_is_one() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(5);
        let layout = ActorLayout::new(4, 32, 3);
        let actor = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        let target = actor.duplicate();
        let replay = buffer(&actor, 300, true, 7);
        let batch = replay.gather(&(0..300).collect::<Vec<_>>(), Device::Cpu);
        for reduction in REDUCTIONS {
            for warmup_in in [true, false] {
                let w = weighting(0.7, reduction, warmup_in);
                let e = batch_energy(&batch.obs, &batch.action, &actor, &target, reduction);
                assert!(f64::try_from((&e - 2.0).abs().max()).unwrap() < 1e-6);
                let b = baseline(&replay, &actor, &target, &w);
                assert!((b - 2.0).abs() < 1e-6, "{reduction:?}: {b}");
                let r = rates_of(&batch, &actor, &target, b, &w);
                assert!(f64::try_from((&r.rates - 1.0).abs().max()).unwrap() < 1e-6);
            }
        }
    }

    /// The brute-force baseline of `replay`: the mean over the counted rows' elements.
    fn brute_baseline(replay: &ReplayBuffer, actor: &ActorNet, target: &ActorNet, reduction: EnergyReduction, warmup_in: bool) -> f64 {
        let act_dim = actor.layout.act_dim;
        let (mut sum, mut count) = (0.0f64, 0usize);
        for i in 0..replay.len() {
            let r = replay.get(i);
            if r.from_warmup && !warmup_in {
                continue;
            }
            let obs = Tensor::from_slice(r.obs).view([1, -1]);
            let mu = values(&tch::no_grad(|| actor.forward(&obs)));
            let mu_t = values(&tch::no_grad(|| target.forward(&obs)));
            let gaps: Vec<(f64, f64)> = (0..act_dim).map(|j| (f64::from(r.action[j] - mu[j]).powi(2), f64::from(mu[j] - mu_t[j]).powi(2))).collect();
            let reduce = |f: &dyn Fn(&(f64, f64)) -> f64| gaps.iter().map(f).sum::<f64>();
            match reduction {
                EnergyReduction::Mean => {
                    sum += (reduce(&|g| g.0) / act_dim as f64).exp() + (reduce(&|g| g.1) / act_dim as f64).exp();
                    count += 1;
                }
                EnergyReduction::Sum => {
                    sum += reduce(&|g| g.0).exp() + reduce(&|g| g.1).exp();
                    count += 1;
                }
                EnergyReduction::Elementwise => {
                    sum += reduce(&|g| g.0.exp() + g.1.exp());
                    count += act_dim;
                }
            }
        }
        sum / count as f64
    }

    #[test]
    fn baseline_equals_the_brute_force_mean_and_rates_stay_in_bounds_per_element() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(6);
        let layout = ActorLayout::new(3, 16, 2);
        let actor = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        let target = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        // Random actions, a buffer larger than one chunk and not a multiple of it.
        let n = 2 * BASELINE_CHUNK + 123;
        let replay = buffer(&actor, n, false, 3);
        let batch = replay.gather(&(0..n).collect::<Vec<_>>(), Device::Cpu);
        for reduction in REDUCTIONS {
            for warmup_in in [true, false] {
                let brute = brute_baseline(&replay, &actor, &target, reduction, warmup_in);
                let b = baseline(&replay, &actor, &target, &weighting(0.7, reduction, warmup_in));
                assert!((b - brute).abs() < 1e-5 * brute, "{reduction:?} {warmup_in}: {b} vs {brute}");
                for lambda in [0.0, 0.1, 0.4, 0.7, 1.0] {
                    let w = weighting(lambda, reduction, warmup_in);
                    let r = rates_of(&batch, &actor, &target, b * 1.3, &w);
                    let width = if reduction == EnergyReduction::Elementwise { 2 } else { 1 };
                    assert_eq!(r.rates.size(), vec![n as i64, width]);
                    let (lo, hi) = (r.rates.min().double_value(&[]), r.rates.max().double_value(&[]));
                    assert!(lo >= 1.0 - lambda - 1e-6 && hi <= 1.0 + lambda + 1e-6, "lambda {lambda}: [{lo}, {hi}]");
                    let stats = r.figures.unwrap().read();
                    if warmup_in {
                        // Every row weighs: the statistics of every element.
                        let e = batch_energy(&batch.obs, &batch.action, &actor, &target, reduction) / (b * 1.3);
                        let expected = brute_stats(&values(&e), lambda);
                        assert!((stats.mean - expected.mean).abs() < 1e-5 && stats.min == expected.min as f32 as f64 && stats.max == expected.max as f32 as f64, "{stats:?} vs {expected:?}");
                        assert!((stats.clipped_low - expected.clipped_low).abs() < 1e-6 && (stats.clipped_high - expected.clipped_high).abs() < 1e-6, "{stats:?} vs {expected:?}");
                    }
                    assert!(stats.min >= 1.0 - lambda - 1e-6 && stats.max <= 1.0 + lambda + 1e-6);
                    assert!((0.0..=1.0).contains(&stats.clipped_low) && (0.0..=1.0).contains(&stats.clipped_high));
                    if lambda == 0.0 {
                        assert_eq!(f64::try_from((&r.rates - 1.0).abs().max()).unwrap(), 0.0, "with lambda = 0 every rate is exactly 1");
                    }
                }
            }
        }
    }

    #[test]
    fn warmup_rows_left_out_weigh_one_and_without_other_rows_there_is_no_baseline() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(7);
        let layout = ActorLayout::new(3, 16, 2);
        let actor = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        let target = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        let replay = buffer(&actor, 600, false, 2);
        let batch = replay.gather(&(0..600).collect::<Vec<_>>(), Device::Cpu);
        let w = weighting(0.4, EnergyReduction::Elementwise, false);
        let b = baseline(&replay, &actor, &target, &w);
        let r = rates_of(&batch, &actor, &target, b, &w);
        let warmup = values(&batch.from_warmup);
        let rates = values(&r.rates);
        for (i, &flag) in warmup.iter().enumerate() {
            let row = &rates[2 * i..2 * i + 2];
            if flag == 1.0 {
                assert_eq!(row, [1.0, 1.0], "warm-up row {i}");
            }
        }
        assert!(rates.iter().skip(2).step_by(4).any(|&v| v != 1.0), "policy rows (odd) get rates of their own");
        // The stats describe the weighed rows only: half of the rows, every element.
        let e = batch_energy(&batch.obs, &batch.action, &actor, &target, w.reduction) / b;
        let policy_rows = Tensor::from_slice(&(0..300).map(|k| 2 * k + 1).collect::<Vec<i64>>());
        let expected = brute_stats(&values(&e.index_select(0, &policy_rows)), 0.4);
        let got = r.figures.unwrap().read();
        for (g, x) in [(got.mean, expected.mean), (got.min, expected.min), (got.max, expected.max), (got.clipped_low, expected.clipped_low), (got.clipped_high, expected.clipped_high)] {
            assert!((g - x).abs() < 1e-5, "{got:?} vs {expected:?}");
        }
        assert!(expected.clipped_high > 0.0 && expected.min < expected.max, "the upper bound binds: {expected:?}");

        // Only warm-up rows: no baseline, every rate 1, nothing to describe.
        let only_warmup = buffer(&actor, 50, false, 1);
        let b = baseline(&only_warmup, &actor, &target, &w);
        assert!(b.is_nan());
        let r = rates_of(&only_warmup.gather(&(0..50).collect::<Vec<_>>(), Device::Cpu), &actor, &target, b, &w);
        assert_eq!(f64::try_from((&r.rates - 1.0).abs().max()).unwrap(), 0.0);
        assert!(r.figures.is_none());
    }
}
