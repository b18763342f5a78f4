"""``CocritEnv``: one cocrit environment as a ``gymnasium.Env``, the Rust env stepped through
``cocrit_envs._native.Env``. Observations are float32 Boxes, actions Box [-1, 1] (components
beyond it are clipped by the physics, and cost the walkers more, as in PyBullet), rewards,
terminated and truncated are the Rust env's, but for a physics blow-up: the Rust env reports it as
terminated, here it ends the episode as truncated (no terminal state of the task, as the actors
treat it) with ``info["blew_up"]`` True.

``info`` after a step: ``reward_components``, the reward's named terms (they sum to it), and
``blew_up``. ``render_mode="rgb_array"`` makes ``render()`` return a (height, width, 3) uint8 frame.
"""

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from cocrit_envs import _native
from cocrit_envs.seeding import checked_seed, draw_episode_seed

#: Simulated seconds per env step, the same in every cocrit env (PyBullet's 0.0165 s).
ENV_STEP_SECONDS = 0.0165
#: Frames per second that play an episode at its own speed.
RENDER_FPS = round(1 / ENV_STEP_SECONDS)
RENDER_MODES = ["rgb_array"]


def check_render_mode(render_mode: str | None) -> None:
    """Refuses a render mode other than None and ``"rgb_array"``."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")


def check_positive_int(value: object, what: str) -> None:
    """Refuses anything but an int of at least 1 (Rust takes sizes as unsigned ints)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{what} must be an int of at least 1, got {value!r}")


def check_no_options(options: dict[str, Any] | None, env_name: str) -> None:
    """Refuses reset options: the cocrit envs take none."""
    if options:
        raise ValueError(f"{env_name}: reset takes no options, got {sorted(options)}")


class CocritEnv(gymnasium.Env):
    """One cocrit env, by its Rust registry name (``env_name``); ``width`` and ``height`` size
    the frames of ``render_mode="rgb_array"``."""

    metadata = {"render_modes": RENDER_MODES, "render_fps": RENDER_FPS}

    def __init__(self, env_name: str, render_mode: str | None = None, width: int = 400, height: int = 300):
        check_render_mode(render_mode)
        check_positive_int(width, "width")
        check_positive_int(height, "height")
        self.render_mode = render_mode
        render_size = (width, height) if render_mode == "rgb_array" else None
        self._native = _native.Env(env_name, render_size)
        self.env_name = self._native.name
        self.observation_space = spaces.Box(-np.inf, np.inf, (self._native.obs_dim,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (self._native.act_dim,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        check_no_options(options, self.env_name)
        if seed is not None:
            seed = checked_seed(seed, self.env_name)
        super().reset(seed=seed)
        episode_seed = draw_episode_seed(self.np_random) if seed is None else seed
        return self._native.reset(episode_seed), {}

    def step(self, action):
        action = np.ascontiguousarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"{self.env_name}: action has shape {action.shape}, expected {self.action_space.shape}"
            )
        obs, reward, terminated, truncated, blew_up, reward_components = self._native.step(action)
        info = {"reward_components": reward_components, "blew_up": blew_up}
        return obs, reward, terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            return None
        return self._native.render()
