"""A Gymnasium env as the actors step it: made from its id after importing the module that
registers it, Box spaces only, actions scaled from [-1, 1] to the env's bounds, observations
flattened to float32, and a step whose observation or reward is not finite reported as a
blow-up (the actors never store it as a terminal state)."""

import importlib

import numpy as np


class UnsupportedEnv(ValueError):
    """An env this bridge cannot drive (a non-Box or unbounded action space, ...)."""


def make(env_id, module=None):
    """Imports `module` (if given), makes `env_id` and checks its spaces."""
    import gymnasium

    if module:
        try:
            importlib.import_module(module)
        except ImportError as e:
            raise UnsupportedEnv(f"--gym-module {module}: cannot import it ({e}); install it into the project's .venv (see README)") from e
    try:
        env = gymnasium.make(env_id)
    except gymnasium.error.Error as e:
        raise UnsupportedEnv(f"--gym-env {env_id}: {e}") from e
    return GymEnv(env_id, env)


class GymEnv:
    def __init__(self, env_id, env):
        from gymnasium import spaces

        self.env = env
        obs_space, act_space = env.observation_space, env.action_space
        if not isinstance(obs_space, spaces.Box):
            raise UnsupportedEnv(f"--gym-env {env_id}: observation space {obs_space} is not a Box; allowed: Box observation and action spaces")
        if not isinstance(act_space, spaces.Box):
            raise UnsupportedEnv(f"--gym-env {env_id}: action space {act_space} is not a Box; allowed: Box observation and action spaces")
        low, high = act_space.low.astype(np.float64).ravel(), act_space.high.astype(np.float64).ravel()
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise UnsupportedEnv(f"--gym-env {env_id}: action space {act_space} is unbounded; allowed: finite bounds (actions are scaled from [-1, 1] to them)")
        self.low, self.scale = low, (high - low) / 2.0
        self.action_shape = act_space.shape
        self.obs_dim = int(np.prod(obs_space.shape))
        self.act_dim = low.size
        limit = env.spec.max_episode_steps if env.spec is not None else None
        if not limit:
            raise UnsupportedEnv(f"--gym-env {env_id}: no time limit (env.spec.max_episode_steps); allowed: envs registered with max_episode_steps")
        self.max_episode_steps = int(limit)

    def reset(self, seed):
        obs, _ = self.env.reset(seed=seed)
        return np.asarray(obs, dtype=np.float32).ravel()

    def env_action(self, action):
        """[-1, 1] to the env's bounds, in the env's shape and dtype."""
        scaled = self.low + (np.asarray(action, dtype=np.float64) + 1.0) * self.scale
        return scaled.reshape(self.action_shape).astype(self.env.action_space.dtype)

    def step(self, action):
        """Returns (obs, reward, terminated, truncated, blew_up)."""
        obs, reward, terminated, truncated, _ = self.env.step(self.env_action(action))
        obs = np.asarray(obs, dtype=np.float32).ravel()
        reward = float(reward)
        if not (np.all(np.isfinite(obs)) and np.isfinite(reward)):
            return obs, 0.0, False, True, True
        return obs, reward, bool(terminated), bool(truncated), False
