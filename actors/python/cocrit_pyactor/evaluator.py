"""The Python evaluator, as `actors/src/evaluator.rs`: on each request from the learner it runs
the requested deterministic test episodes (no noise) with the request's weights on the
evaluation seeds, and answers with the returns' mean and spread and the overestimation
probe: every visited (s, a) with its discounted return-to-go, keeping of an episode that was
cut (time limit, blow-up) only the states at least `full_horizon(gamma)` steps before the cut.
"""

import logging
import time

import numpy as np

from . import gym_env, protocol, seeds
from .returns import full_horizon, returns_to_go
from .policy import Policy, WeightsRejected

log = logging.getLogger("cocrit.evaluator")

def test_episodes(env, policy, run_seed, episodes, gamma):
    """Returns ([(return, length)], probe rows as one float32 array)."""
    horizon = full_horizon(gamma)
    results, probe = [], []
    for k in range(episodes):
        obs = env.reset(seeds.evaluation_episode_seed(run_seed, k))
        visited, rewards, reached_terminal = [], [], False
        while True:
            action = policy.act(obs)
            next_obs, reward, terminated, truncated, blew_up = env.step(action)
            if blew_up:
                break
            visited.append(np.concatenate([obs, action]))
            rewards.append(reward)
            obs = next_obs
            if terminated or truncated:
                reached_terminal = terminated
                break
        returns = returns_to_go(rewards, gamma)
        kept = len(rewards) if reached_terminal else (0 if horizon is None else max(len(rewards) + 1 - horizon, 0))
        for t in range(kept):
            probe.append(np.append(visited[t], returns[t]).astype(np.float32))
        results.append((float(np.sum(np.asarray(rewards, np.float64))), len(rewards)))
    width = protocol.probe_width(env.obs_dim, env.act_dim)
    return results, (np.concatenate(probe) if probe else np.zeros(0, np.float32)).reshape(-1, width)


def run(config, namespace):
    gym = config["gym"]
    env = gym_env.make(gym["id"], gym.get("module"))
    obs_dim, act_dim = env.obs_dim, env.act_dim
    max_episodes = config["run"]["eval_episodes"]
    run_seed, gamma = config["run"]["seed"], config["learner"]["gamma"]

    services = protocol.RunServices(namespace, "evaluator")
    requests_rx = services.eval_requests().subscriber_builder().create()
    results_tx = (
        services.eval_results()
        .publisher_builder()
        .initial_max_slice_len(protocol.max_eval_payload(max_episodes, gym["max_episode_steps"], obs_dim, act_dim))
        .max_loaned_samples(protocol.PUBLISHER_LOANS)
        .create()
    )
    notifier = services.learner_wakeup_notifier()
    policy = Policy.for_run(config, obs_dim, act_dim)
    last_request = None
    log.info("python evaluator started on %s", gym["id"])

    while not services.termination_requested():
        sample = requests_rx.receive()
        if sample is None:
            time.sleep(0.005)
            continue
        request = protocol.EvalRequestHeader.from_buffer_copy(sample.user_header().contents)
        key = (request.weights.learner_epoch, request.request_id)
        if last_request is not None and key <= last_request:
            sample.delete()
            continue
        if request.episodes == 0 or request.episodes > max_episodes:
            log.warning("rejected an evaluation request of %d episodes (at most %d)", request.episodes, max_episodes)
            sample.delete()
            continue
        try:
            policy.load(request.weights, protocol.floats_of(sample))
        except WeightsRejected as e:
            log.warning("rejected the weights of an evaluation request: %s", e)
            sample.delete()
            continue
        sample.delete()
        last_request = key

        episodes, probe = test_episodes(env, policy, run_seed, request.episodes, gamma)
        returns = np.array([r for r, _ in episodes])
        payload = np.concatenate([np.array([[r, n] for r, n in episodes], np.float32).ravel(), probe.ravel()])
        header = dict(
            request_id=request.request_id,
            env_steps=request.env_steps,
            updates=request.updates,
            mean_return=float(returns.mean()),
            std_return=float(returns.std()),
            mean_length=float(np.mean([n for _, n in episodes])),
            learner_epoch=request.weights.learner_epoch,
            episodes=len(episodes),
            probe_rows=probe.shape[0],
        )
        protocol.send_floats(results_tx, header, payload)
        notifier.notify()
        log.info("evaluated at %d env steps: mean return %.2f +- %.2f", request.env_steps, header["mean_return"], header["std_return"])
