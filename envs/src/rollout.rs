//! Random-policy and zero-action rollout statistics of any [`Env`], for tests and for the
//! fidelity comparison with PyBullet (`examples/fidelity.rs`).

use std::collections::BTreeMap;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{Env, EnvError};

/// Which actions a rollout takes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Policy {
    /// Every component U(−1, 1), from a ChaCha8 stream seeded by the rollout seed.
    Random,
    /// All zeros.
    Zero,
}

/// What [`rollout_stats`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutStats {
    pub steps: usize,
    /// Returns and lengths of the episodes that ended (terminated or truncated).
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
    /// Episodes that ended in a physics blow-up.
    pub blow_ups: usize,
    /// Mean per step of each named reward component, in the order the env names them.
    pub mean_components: Vec<(&'static str, f64)>,
    /// Per observation entry, over every observation after a step.
    pub obs_min: Vec<f32>,
    pub obs_max: Vec<f32>,
    pub obs_mean: Vec<f64>,
    /// Steps per second of the whole loop (actions, resets and bookkeeping included).
    pub steps_per_second: f64,
    /// Whether any observation or reward was not finite.
    pub saw_non_finite: bool,
}

impl RolloutStats {
    pub fn mean_return(&self) -> f64 {
        mean(self.returns.iter().copied())
    }

    pub fn mean_length(&self) -> f64 {
        mean(self.lengths.iter().map(|&length| length as f64))
    }
}

fn mean(values: impl ExactSizeIterator<Item = f64>) -> f64 {
    let count = values.len();
    if count == 0 { f64::NAN } else { values.sum::<f64>() / count as f64 }
}

/// Runs `env` for `steps` steps under `policy`, resetting with seeds `seed`, `seed + 1`, … as
/// episodes end, and gathers the statistics.
pub fn rollout_stats(
    env: &mut dyn Env,
    policy: Policy,
    steps: usize,
    seed: u64,
) -> Result<RolloutStats, EnvError> {
    let spec = env.spec();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut obs = vec![0.0; spec.obs_dim];
    let mut action = vec![0.0; spec.act_dim];
    let mut episode_seed = seed;
    env.reset(episode_seed, &mut obs)?;
    let mut stats = RolloutStats {
        steps,
        returns: Vec::new(),
        lengths: Vec::new(),
        blow_ups: 0,
        mean_components: Vec::new(),
        obs_min: vec![f32::INFINITY; spec.obs_dim],
        obs_max: vec![f32::NEG_INFINITY; spec.obs_dim],
        obs_mean: vec![0.0; spec.obs_dim],
        steps_per_second: 0.0,
        saw_non_finite: false,
    };
    let mut component_sums: BTreeMap<&'static str, (usize, f64)> = BTreeMap::new();
    let mut component_order: Vec<&'static str> = Vec::new();
    let (mut episode_return, mut episode_length) = (0.0f64, 0usize);
    let start = Instant::now();
    for _ in 0..steps {
        if policy == Policy::Random {
            action.iter_mut().for_each(|a| *a = rng.random_range(-1.0..1.0));
        }
        let outcome = env.step(&action, &mut obs)?;
        episode_return += f64::from(outcome.reward);
        episode_length += 1;
        stats.saw_non_finite |= !outcome.reward.is_finite() || obs.iter().any(|value| !value.is_finite());
        for (index, &value) in obs.iter().enumerate() {
            stats.obs_min[index] = stats.obs_min[index].min(value);
            stats.obs_max[index] = stats.obs_max[index].max(value);
            stats.obs_mean[index] += f64::from(value) / steps as f64;
        }
        for &(name, value) in env.reward_components() {
            let entry = component_sums.entry(name).or_insert_with(|| {
                component_order.push(name);
                (0, 0.0)
            });
            entry.0 += 1;
            entry.1 += f64::from(value);
        }
        if outcome.terminated || outcome.truncated {
            stats.blow_ups += usize::from(env.blew_up());
            stats.returns.push(episode_return);
            stats.lengths.push(episode_length);
            (episode_return, episode_length) = (0.0, 0);
            episode_seed += 1;
            env.reset(episode_seed, &mut obs)?;
        }
    }
    stats.steps_per_second = steps as f64 / start.elapsed().as_secs_f64();
    stats.mean_components = component_order
        .into_iter()
        .map(|name| {
            let (count, sum) = component_sums[name];
            (name, sum / count as f64)
        })
        .collect();
    Ok(stats)
}
/// The bits of every observation and reward of `env` stepped with `actions` until the episode
/// ends: what the bit-determinism tests of every env compare.
#[cfg(test)]
pub(crate) fn trajectory_bits<A: AsRef<[f32]>>(env: &mut dyn Env, actions: impl IntoIterator<Item = A>) -> Vec<Vec<u32>> {
    let mut obs = vec![0.0; env.spec().obs_dim];
    let mut trace = Vec::new();
    for action in actions {
        let outcome = env.step(action.as_ref(), &mut obs).expect("step");
        trace.push(obs.iter().chain([&outcome.reward]).map(|v| v.to_bits()).collect());
        if outcome.terminated || outcome.truncated {
            break;
        }
    }
    trace
}

