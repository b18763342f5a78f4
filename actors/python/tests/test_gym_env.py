"""The Python actors' view of a Gymnasium env (`cocrit_pyactor.gym_env`): actions scaled from
[-1, 1] to the env's bounds, non-Box or unbounded spaces refused with the space named, and a
step with a non-finite observation reported as a blow-up, never as a terminal state."""

import unittest

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from cocrit_pyactor import gym_env


class Recorder(gymnasium.Env):
    """Records the actions it gets; its observation turns NaN at step `nan_at`."""

    def __init__(self, action_space, nan_at=None):
        self.observation_space = spaces.Box(-np.inf, np.inf, (2, 2), np.float64)
        self.action_space = action_space
        self.nan_at, self.steps, self.actions = nan_at, 0, []
        self.spec = EnvSpec("test/Recorder-v0")

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.steps = 0
        return np.ones((2, 2)), {}

    def step(self, action):
        self.steps += 1
        self.actions.append(np.array(action))
        obs = np.full((2, 2), np.nan if self.steps == self.nan_at else 2.0)
        return obs, 1.0, False, False, {}


def wrap(env):
    return gym_env.GymEnv("test/Recorder-v0", gymnasium.wrappers.TimeLimit(env, 50))


class GymEnvBridge(unittest.TestCase):
    def test_actions_are_scaled_to_the_bounds_and_observations_flattened(self):
        inner = Recorder(spaces.Box(np.array([-2.0, 0.0]), np.array([2.0, 10.0]), dtype=np.float32))
        env = wrap(inner)
        self.assertEqual((env.obs_dim, env.act_dim, env.max_episode_steps), (4, 2, 50))
        self.assertEqual(env.reset(seed=1).shape, (4,))
        for action, expected in [([-1.0, -1.0], [-2.0, 0.0]), ([1.0, 1.0], [2.0, 10.0]), ([0.0, 0.5], [0.0, 7.5])]:
            obs, reward, terminated, truncated, blew_up = env.step(np.array(action, np.float32))
            np.testing.assert_allclose(inner.actions[-1], expected, rtol=1e-6)
            self.assertEqual(inner.actions[-1].dtype, np.float32)
            self.assertEqual((obs.dtype, obs.shape, blew_up, terminated), (np.float32, (4,), False, False))

    def test_a_non_finite_observation_is_a_blow_up_cut_as_truncated(self):
        env = wrap(Recorder(spaces.Box(-1.0, 1.0, (1,), np.float32), nan_at=3))
        env.reset(seed=0)
        outcomes = [env.step(np.zeros(1, np.float32))[1:] for _ in range(3)]
        self.assertEqual(outcomes[:2], [(1.0, False, False, False)] * 2)
        self.assertEqual(outcomes[2], (0.0, False, True, True), "reward dropped, truncated, blew up, never terminated")

    def test_spaces_the_bridge_cannot_drive_are_refused_with_the_space_named(self):
        for space, words in [(spaces.Discrete(3), "Discrete(3) is not a Box"), (spaces.Box(-np.inf, np.inf, (2,), np.float32), "unbounded")]:
            with self.assertRaises(gym_env.UnsupportedEnv) as refused:
                wrap(Recorder(space))
            self.assertIn(words, str(refused.exception))
            self.assertIn("--gym-env test/Recorder-v0", str(refused.exception))
        with self.assertRaises(gym_env.UnsupportedEnv) as refused:
            gym_env.GymEnv("test/NoLimit-v0", Recorder(spaces.Box(-1.0, 1.0, (1,), np.float32)))
        self.assertIn("no time limit", str(refused.exception))


if __name__ == "__main__":
    unittest.main()
