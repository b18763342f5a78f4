"""The same seed gives the same episode from Python as from an independent Rust run: episodes of
``cocrit-env rollout`` (the Rust binary, its own process and code path) replayed through
``gymnasium.make`` with the same seeds and actions (all zeros, or the binary's random stream)
must match to the bit in return, length, ending, reward terms and observation range."""

import json
import os
import subprocess
import unittest
from pathlib import Path

import gymnasium
import numpy as np

import cocrit_envs
from rust_random_actions import RustRandomActions

REPO_ROOT = Path(__file__).resolve().parents[3]
COCRIT_ENV = Path(os.environ.get("COCRIT_ENV_BIN", REPO_ROOT / "target" / "release" / "cocrit-env"))
FIRST_SEED = 11
EPISODES = 2


def rust_episodes(env_name: str, policy: str) -> list[dict]:
    """``EPISODES`` episodes from seeds ``FIRST_SEED``, ``FIRST_SEED + 1``, ... as the binary prints them."""
    command = [str(COCRIT_ENV), "rollout", "--env", env_name, "--episodes", str(EPISODES),
               "--seed", str(FIRST_SEED), "--policy", policy]
    printed = subprocess.run(command, check=True, capture_output=True, text=True).stdout
    return [json.loads(line) for line in printed.splitlines()]


def python_episode(env_id: str, seed: int, policy: str) -> dict:
    """One episode through Gymnasium, summed up as the binary sums it."""
    env = gymnasium.make(env_id)
    act_dim = env.action_space.shape[0]
    actions = RustRandomActions(seed) if policy == "random" else None
    env.reset(seed=seed)
    episode_return, length, components = 0.0, 0, {}
    obs_min = obs_max = None
    terminated = truncated = False
    info = {}
    while not (terminated or truncated):
        action = actions.action(act_dim) if actions else np.zeros(act_dim, dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        episode_return += reward
        length += 1
        obs_min = obs if obs_min is None else np.minimum(obs_min, obs)
        obs_max = obs if obs_max is None else np.maximum(obs_max, obs)
        for term, value in info["reward_components"].items():
            components[term] = components.get(term, 0.0) + value
    return {"return": episode_return, "length": length, "terminated": terminated, "truncated": truncated,
            "blew_up": info["blew_up"], "reward_components": components, "obs_min": obs_min, "obs_max": obs_max}


@unittest.skipUnless(COCRIT_ENV.is_file(), f"needs the Rust binary {COCRIT_ENV} (cargo build --release -p cocrit-actors)")
class SameEpisodesAsRust(unittest.TestCase):
    def assert_same_episodes(self, policy: str) -> None:
        for env_id, env_name in cocrit_envs.ENV_IDS.items():
            for offset, rust in enumerate(rust_episodes(env_name, policy)):
                seed = FIRST_SEED + offset
                with self.subTest(env=env_id, seed=seed, policy=policy):
                    self.assertEqual(rust["seed"], seed)
                    ours = python_episode(env_id, seed, policy)
                    for field in ["return", "length", "blew_up", "reward_components"]:
                        self.assertEqual(ours[field], rust[field], field)
                    # A blow-up the Rust env reports as terminated ends a Gymnasium episode as truncated.
                    self.assertEqual(ours["terminated"], rust["terminated"] and not rust["blew_up"])
                    self.assertEqual(ours["truncated"], rust["truncated"] or rust["blew_up"])
                    for field in ["obs_min", "obs_max"]:
                        np.testing.assert_array_equal(ours[field], np.array(rust[field], dtype=np.float32), field)

    def test_zero_actions(self):
        self.assert_same_episodes("zero")

    def test_the_binarys_random_actions(self):
        self.assert_same_episodes("random")


if __name__ == "__main__":
    unittest.main()
