//! The evaluator: on each request from the learner, runs N deterministic test episodes (no
//! noise) with the weights snapshot in the request, on env seeds disjoint from training,
//! and answers with the mean and spread of their returns.

use crate::policy::Policy;
use crate::seeds::evaluation_episode_seed;
use anyhow::{Context, Result};
use cocrit_envs::Env;
use cocrit_protocol::messages::{EvalRequestHeader, EvalResultHeader};
use cocrit_protocol::services::{self, RunServices};
use cocrit_protocol::{ActorLayout, RunConfig, RunNamespace};
use std::time::Duration;

/// Result of one test episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TestEpisode {
    pub episode_return: f64,
    pub length: u32,
}

/// Runs `episodes` deterministic episodes of `policy` on the evaluation seeds of `run_seed`.
/// An env error (it should not happen: weights are checked for finiteness) ends that episode
/// where it stood, with a warning.
pub fn test_episodes(env: &mut dyn Env, policy: &mut Policy, run_seed: u64, episodes: u32) -> Result<Vec<TestEpisode>> {
    let spec = env.spec();
    let mut obs = vec![0.0f32; spec.obs_dim];
    let mut next = vec![0.0f32; spec.obs_dim];
    let mut action = vec![0.0f32; spec.act_dim];
    let mut out = Vec::with_capacity(episodes as usize);
    for k in 0..episodes {
        env.reset(evaluation_episode_seed(run_seed, u64::from(k)), &mut obs)?;
        let (mut total, mut length) = (0.0f64, 0u32);
        loop {
            policy.act(&obs, &mut action);
            match env.step(&action, &mut next) {
                Ok(step) => {
                    total += f64::from(step.reward);
                    length += 1;
                    std::mem::swap(&mut obs, &mut next);
                    if step.terminated || step.truncated {
                        break;
                    }
                }
                Err(e) => {
                    tracing::warn!(error = %e, episode = k, "test episode ended by an env error");
                    break;
                }
            }
        }
        out.push(TestEpisode { episode_return: total, length });
    }
    Ok(out)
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
    let layout = ActorLayout { obs_dim: spec.obs_dim, hidden: config.learner.hidden, act_dim: spec.act_dim };
    let max_episodes = config.run.eval_episodes;

    let services = RunServices::new(namespace, "evaluator")?;
    let requests = services.eval_requests()?;
    let requests_rx = services::slice_subscriber(&requests)?;
    let results = services.eval_results()?;
    let results_tx = services::latest_slice_publisher(&results, 2 * max_episodes as usize)?;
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
        if last_request.is_some_and(|last| request.request_id <= last) {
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
        last_request = Some(request.request_id);

        let episodes = test_episodes(env.as_mut(), &mut policy, config.run.seed, request.episodes)?;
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
        };
        let payload: Vec<f32> = episodes.iter().flat_map(|e| [e.episode_return as f32, e.length as f32]).collect();
        let mut out = results_tx.loan_slice_uninit(payload.len()).context("loaning an evaluation result")?;
        *out.user_header_mut() = header;
        out.write_from_slice(&payload).send().map_err(|e| anyhow::anyhow!("sending an evaluation result: {e:?}"))?;
        let _ = notifier.notify();
        tracing::info!(env_steps = request.env_steps, mean_return, std_return, "evaluated");
    }
    Ok(())
}
