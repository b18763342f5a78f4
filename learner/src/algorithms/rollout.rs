//! One policy iteration's data for the on-policy methods (A2C, PPO): the segments the actors
//! made with the current policy, each step's generalized advantage estimate (GAE, Schulman et
//! al. 2016) and lambda-return, as tensors.
//!
//! Per step t of a segment, with the values the acting policy's value network gave:
//!   delta_t = r_t + gamma (1 - terminated_t) V(s_{t+1}) - V(s_t)
//!   A_t     = delta_t + gamma lambda (1 - ended_t) A_{t+1},  A after the segment's last step = 0
//!   R_t     = A_t + V(s_t)                                    (the value network's target)
//! where ended_t is the episode's end at t (terminated or truncated). V(s_{t+1}) is the step's
//! stored next value, so a truncated episode bootstraps from the state it was cut at, and the
//! segment's last step from the state after it.

use cocrit_protocol::messages::SegmentStep;
use tch::{Device, Tensor};

/// A_t of every step of one segment (its steps in order).
pub fn advantages(steps: &[SegmentStep], gamma: f64, lambda: f64) -> Vec<f32> {
    let (gamma, lambda) = (gamma as f32, lambda as f32);
    let mut out = vec![0.0f32; steps.len()];
    let mut next = 0.0f32;
    for (t, step) in steps.iter().enumerate().rev() {
        let bootstrap = if step.terminated { 0.0 } else { gamma * step.next_value };
        let delta = step.reward + bootstrap - step.value;
        let carried = if step.terminated || step.truncated { 0.0 } else { gamma * lambda * next };
        out[t] = delta + carried;
        next = out[t];
    }
    out
}

/// The steps of one iteration, as [steps, k] tensors on the learner's device.
#[derive(Debug)]
pub struct Rollout {
    pub obs: Tensor,
    /// The Gaussian's samples (unclipped).
    pub actions: Tensor,
    /// log pi_old(a|s) by the acting policy.
    pub log_probs: Tensor,
    /// V_old(s) by the acting policy's value network.
    pub values: Tensor,
    pub advantages: Tensor,
    /// A_t + V_old(s_t).
    pub returns: Tensor,
    pub len: usize,
}

impl Rollout {
    /// Assembles the segments' payloads (each a validated segment's [`SegmentStep`] rows).
    pub fn new<'a>(segments: impl IntoIterator<Item = &'a [f32]>, obs_dim: usize, act_dim: usize, gamma: f64, lambda: f64, device: Device) -> Self {
        let width = SegmentStep::width(obs_dim, act_dim);
        let (mut obs, mut actions, mut log_probs, mut values, mut advantages_all) = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for payload in segments {
            let steps: Vec<SegmentStep> = payload.chunks_exact(width).map(|row| SegmentStep::parse(row, obs_dim, act_dim)).collect();
            advantages_all.extend(advantages(&steps, gamma, lambda));
            for s in &steps {
                obs.extend_from_slice(s.obs);
                actions.extend_from_slice(s.action);
                log_probs.push(s.log_prob);
                values.push(s.value);
            }
        }
        let len = values.len();
        let tensor = |v: &[f32], cols: usize| Tensor::from_slice(v).view([len as i64, cols as i64]).to_device(device);
        let (values, advantages) = (tensor(&values, 1), tensor(&advantages_all, 1));
        Self { obs: tensor(&obs, obs_dim), actions: tensor(&actions, act_dim), log_probs: tensor(&log_probs, 1), returns: &advantages + &values, values, advantages, len }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A step with obs [t], action [0].
    fn step(reward: f32, value: f32, next_value: f32, terminated: bool, truncated: bool) -> (f32, f32, f32, bool, bool) {
        (reward, value, next_value, terminated, truncated)
    }

    fn steps(raw: &[(f32, f32, f32, bool, bool)]) -> Vec<SegmentStep<'static>> {
        raw.iter().map(|&(reward, value, next_value, terminated, truncated)| SegmentStep { obs: &[0.0], action: &[0.0], reward, terminated, truncated, log_prob: 0.0, value, next_value }).collect()
    }

    /// sum_k (gamma lambda)^k delta_{t+k} over the rest of t's episode within the segment.
    fn brute_force(s: &[SegmentStep], gamma: f64, lambda: f64) -> Vec<f64> {
        let delta = |x: &SegmentStep| f64::from(x.reward) + if x.terminated { 0.0 } else { gamma * f64::from(x.next_value) } - f64::from(x.value);
        (0..s.len())
            .map(|t| {
                let mut sum = 0.0;
                for (k, x) in s[t..].iter().enumerate() {
                    sum += (gamma * lambda).powi(k as i32) * delta(x);
                    if x.terminated || x.truncated {
                        break;
                    }
                }
                sum
            })
            .collect()
    }

    #[test]
    fn gae_equals_the_brute_force_sum_across_terminations_and_truncations() {
        // A termination at 2, a truncation at 5 (bootstrapped with its stored next value 7),
        // and the segment's end at 8 (bootstrapped with 3).
        let s = steps(&[
            step(1.0, 0.5, 0.7, false, false),
            step(-2.0, 0.7, 1.5, false, false),
            step(3.0, 1.5, 0.0, true, false),
            step(0.5, 2.0, 2.5, false, false),
            step(0.0, 2.5, 4.0, false, false),
            step(1.0, 4.0, 7.0, false, true),
            step(2.0, -1.0, 0.3, false, false),
            step(-1.0, 0.3, 0.1, false, false),
            step(0.25, 0.1, 3.0, false, false),
        ]);
        for (gamma, lambda) in [(0.95, 0.95), (0.99, 1.0), (0.9, 0.0)] {
            let ours = advantages(&s, gamma, lambda);
            for (t, (a, b)) in ours.iter().zip(brute_force(&s, gamma, lambda)).enumerate() {
                assert!((f64::from(*a) - b).abs() < 1e-5, "gamma {gamma} lambda {lambda} step {t}: {a} vs {b}");
            }
        }
        // Closed forms: lambda 0 gives the one-step TD error; a truncated step bootstraps from
        // its own next value, not the next episode's first value.
        let td = advantages(&s, 0.9, 0.0);
        assert!((td[5] - (1.0 + 0.9 * 7.0 - 4.0)).abs() < 1e-6);
        assert!((td[2] - (3.0 - 1.5)).abs() < 1e-6, "a terminal step does not bootstrap");
        let mc = advantages(&s, 1.0, 1.0);
        assert!((mc[0] - (1.0 - 2.0 + 3.0 - 0.5)).abs() < 1e-5, "lambda 1, gamma 1: the episode's return minus V(s_0)");
    }

    #[test]
    fn a_rollout_stacks_segments_and_its_returns_are_advantages_plus_values() {
        let (o, a) = (2, 1);
        let mut first = Vec::new();
        let mut second = Vec::new();
        for t in 0..3 {
            let obs = [t as f32, 1.0];
            SegmentStep { obs: &obs, action: &[0.5], reward: 1.0, terminated: false, truncated: false, log_prob: -0.5, value: 2.0, next_value: 2.0 }.append_to(&mut first);
        }
        SegmentStep { obs: &[9.0, 9.0], action: &[-3.0], reward: 0.0, terminated: true, truncated: false, log_prob: -1.0, value: 1.0, next_value: 0.0 }.append_to(&mut second);
        let r = Rollout::new([first.as_slice(), second.as_slice()], o, a, 0.5, 1.0, Device::Cpu);
        assert_eq!(r.len, 4);
        assert_eq!(r.obs.size(), [4, 2]);
        assert_eq!(Vec::<f32>::try_from(r.actions.flatten(0, -1)).unwrap(), [0.5, 0.5, 0.5, -3.0]);
        let adv = Vec::<f32>::try_from(r.advantages.flatten(0, -1)).unwrap();
        // delta = 1 + 0.5 * 2 - 2 = 0 each step of the first segment; -1 for the terminal one.
        assert_eq!(adv, [0.0, 0.0, 0.0, -1.0]);
        assert_eq!(Vec::<f32>::try_from(r.returns.flatten(0, -1)).unwrap(), [2.0, 2.0, 2.0, 0.0]);
    }
}
