//! The evaluator: on each request from the learner, runs N deterministic test episodes (no
//! noise) with the weights snapshot in the request, on env seeds disjoint from training,
//! and answers with the mean and spread of their returns, plus the overestimation probe:
//! visited (s, a) with their discounted return-to-go.
//!
//! The critic bootstraps through a time limit, a return-to-go stops at it: near the cut the
//! two measure different things, and the last ~100 states of every 1000-step episode would
//! look overestimated. So the probe keeps every state of an episode that reached a terminal
//! state of the task (its return-to-go is the whole return), and of an episode that was cut
//! (time limit, blow-up, env error) only the states at least `full_horizon(gamma)` steps
//! before the cut (gamma^h < 1 %: 90 steps at gamma 0.95), whose returns-to-go miss less
//! than 1 % of the weight.

use crate::policy::Policy;
use crate::returns::{EpisodeRewards, full_horizon};
use crate::seeds::evaluation_episode_seed;
use anyhow::{Context, Result};
use cocrit_envs::Env;
use cocrit_protocol::messages::{EvalRequestHeader, EvalResultHeader};
use cocrit_protocol::services::{self, RunServices};
use cocrit_protocol::{RunConfig, RunNamespace};
use std::time::Duration;

/// Result of one test episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TestEpisode {
    pub episode_return: f64,
    pub length: u32,
}

/// Runs `episodes` deterministic episodes of `policy` on the evaluation seeds of `run_seed`.
/// Returns the episodes and the probe rows `[obs, action, R_t]` of the visited states with a
/// full horizon (see the module's doc), R_t discounted by `gamma` to the episode's end. An env
/// error (it should not happen: weights are checked for finiteness) ends that episode where it
/// stood, with a warning.
pub fn test_episodes(env: &mut dyn Env, policy: &mut Policy, run_seed: u64, episodes: u32, gamma: f64) -> Result<(Vec<TestEpisode>, Vec<f32>)> {
    let spec = env.spec();
    let mut obs = vec![0.0f32; spec.obs_dim];
    let mut next = vec![0.0f32; spec.obs_dim];
    let mut action = vec![0.0f32; spec.act_dim];
    let mut out = Vec::with_capacity(episodes as usize);
    let mut probe = Vec::new();
    let mut visited: Vec<f32> = Vec::new();
    let mut rewards = EpisodeRewards::default();
    let horizon = full_horizon(gamma);
    for k in 0..episodes {
        env.reset(evaluation_episode_seed(run_seed, u64::from(k)), &mut obs)?;
        let (mut total, mut length) = (0.0f64, 0u32);
        let mut reached_terminal = false;
        visited.clear();
        rewards.clear();
        loop {
            policy.act(&obs, &mut action);
            match env.step(&action, &mut next) {
                Ok(step) => {
                    total += f64::from(step.reward);
                    length += 1;
                    visited.extend_from_slice(&obs);
                    visited.extend_from_slice(&action);
                    rewards.push(step.reward);
                    std::mem::swap(&mut obs, &mut next);
                    if step.terminated || step.truncated {
                        reached_terminal = step.terminated && !env.blew_up();
                        break;
                    }
                }
                Err(e) => {
                    tracing::warn!(error = %e, episode = k, "test episode ended by an env error");
                    break;
                }
            }
        }
        let width = spec.obs_dim + spec.act_dim;
        let kept = if reached_terminal { rewards.len() } else { horizon.map_or(0, |h| (rewards.len() + 1).saturating_sub(h)) };
        for (state_action, r) in visited.chunks_exact(width).zip(rewards.returns_to_go(gamma)).take(kept) {
            probe.extend_from_slice(state_action);
            probe.push(r as f32);
        }
        out.push(TestEpisode { episode_return: total, length });
    }
    Ok((out, probe))
}

/// Mean and population standard deviation of the returns, and the mean length.
pub fn summarize(episodes: &[TestEpisode]) -> (f64, f64, f64) {
    let n = episodes.len().max(1) as f64;
    let mean = episodes.iter().map(|e| e.episode_return).sum::<f64>() / n;
    let var = episodes.iter().map(|e| (e.episode_return - mean).powi(2)).sum::<f64>() / n;
    let mean_len = episodes.iter().map(|e| f64::from(e.length)).sum::<f64>() / n;
    (mean, var.sqrt(), mean_len)
}

/// Serves evaluation requests until SIGTERM/SIGINT.
pub fn run(config: &RunConfig, namespace: RunNamespace) -> Result<()> {
    let spec = cocrit_envs::spec(&config.run.env)?;
    let layout = config.actor_layout(spec.obs_dim, spec.act_dim);
    let max_episodes = config.run.eval_episodes;

    let services = RunServices::new(namespace, "evaluator")?;
    let requests = services.eval_requests()?;
    let requests_rx = services::slice_subscriber(&requests)?;
    let results = services.eval_results()?;
    let probe_width = EvalResultHeader::probe_width(spec.obs_dim, spec.act_dim);
    let max_payload = EvalResultHeader::max_payload(max_episodes as usize, spec.max_episode_steps, spec.obs_dim, spec.act_dim);
    let results_tx = services::latest_slice_publisher(&results, max_payload)?;
    let wakeup = services.learner_wakeup()?;
    let notifier = wakeup.notifier_builder().create().map_err(|e| anyhow::anyhow!("learner wake-up notifier: {e:?}"))?;

    let mut env = cocrit_envs::make(&config.run.env)?;
    let mut policy = Policy::new(layout);
    let mut last_request = None;
    tracing::info!(env = spec.name, "evaluator started");

    while !services.termination_requested() {
        let Some(sample) = requests_rx.receive().context("receiving an evaluation request")? else {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        };
        let request: EvalRequestHeader = *sample.user_header();
        // Request ids count per learner epoch: a restarted learner starts again from its
        // checkpoint's ids, so order by (epoch, id).
        let key = (request.weights.learner_epoch, request.request_id);
        if last_request.is_some_and(|last| key <= last) {
            continue;
        }
        if request.episodes == 0 || request.episodes > max_episodes {
            tracing::warn!(episodes = request.episodes, max_episodes, "rejected an evaluation request");
            continue;
        }
        if let Err(e) = policy.load(&request.weights, sample.payload()) {
            tracing::warn!(error = %e, "rejected the weights of an evaluation request");
            continue;
        }
        drop(sample);
        last_request = Some(key);

        let (episodes, probe) = test_episodes(env.as_mut(), &mut policy, config.run.seed, request.episodes, config.learner.gamma)?;
        let (mean_return, std_return, mean_length) = summarize(&episodes);
        let header = EvalResultHeader {
            request_id: request.request_id,
            env_steps: request.env_steps,
            updates: request.updates,
            mean_return,
            std_return,
            mean_length,
            learner_epoch: request.weights.learner_epoch,
            episodes: episodes.len() as u32,
            probe_rows: (probe.len() / probe_width) as u32,
            _reserved: 0,
        };
        let mut payload: Vec<f32> = episodes.iter().flat_map(|e| [e.episode_return as f32, e.length as f32]).collect();
        payload.extend_from_slice(&probe);
        let mut out = results_tx.loan_slice_uninit(payload.len()).context("loaning an evaluation result")?;
        *out.user_header_mut() = header;
        out.write_from_slice(&payload).send().map_err(|e| anyhow::anyhow!("sending an evaluation result: {e:?}"))?;
        let _ = notifier.notify();
        tracing::info!(env_steps = request.env_steps, mean_return, std_return, "evaluated");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_envs::{EnvError, EnvSpec, StepOutcome};

    /// Reward 1 per step; the episode reaches a terminal state at `goal` or is cut at 200 steps.
    struct Corridor {
        steps: usize,
        goal: Option<usize>,
    }

    impl Env for Corridor {
        fn spec(&self) -> EnvSpec {
            EnvSpec { name: "corridor", obs_dim: 1, act_dim: 1, max_episode_steps: 200 }
        }
        fn reset(&mut self, _seed: u64, obs: &mut [f32]) -> Result<(), EnvError> {
            self.steps = 0;
            obs[0] = 0.0;
            Ok(())
        }
        fn step(&mut self, _action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
            self.steps += 1;
            obs[0] = self.steps as f32;
            let terminated = self.goal == Some(self.steps);
            Ok(StepOutcome { reward: 1.0, terminated, truncated: !terminated && self.steps == 200 })
        }
    }

    /// The probe rows' (observation, R_t) of two test episodes.
    fn probe_of(goal: Option<usize>, gamma: f64) -> Vec<(f32, f32)> {
        let mut env = Corridor { steps: 0, goal };
        let mut policy = Policy::new(cocrit_protocol::ActorLayout::new(1, 4, 1));
        let (episodes, probe) = test_episodes(&mut env, &mut policy, 0, 2, gamma).unwrap();
        assert_eq!(episodes.len(), 2);
        probe.chunks_exact(3).map(|row| (row[0], row[2])).collect()
    }

    #[test]
    fn the_probe_ignores_states_without_a_full_horizon_before_a_cut() {
        let gamma = 0.95;
        let rows = probe_of(None, gamma);
        // 200-step episodes cut by the time limit: states 0..=110 have at least 90 steps left.
        assert_eq!(rows.len(), 2 * 111);
        assert_eq!(rows[110].0, 110.0);
        assert_eq!(rows[111].0, 0.0, "the second episode's first state follows");
        let least = rows.iter().map(|r| r.1).fold(f32::INFINITY, f32::min);
        let full = 1.0 / (1.0 - gamma as f32);
        assert!(least >= 0.99 * full && least < full, "every kept R_t holds over 99 % of the value: {least} of {full}");
    }

    #[test]
    fn the_probe_keeps_every_state_of_an_episode_that_reached_a_terminal_state() {
        let rows = probe_of(Some(50), 0.95);
        assert_eq!(rows.len(), 2 * 50);
        assert_eq!(rows[49], (49.0, 1.0), "the last state's return-to-go is its reward");
        assert!(probe_of(None, 1.0).is_empty(), "without discount no cut episode has a horizon");
    }
}
