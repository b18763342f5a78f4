"""``CocritVectorEnv``: N copies of one cocrit environment as a ``gymnasium.vector.VectorEnv``,
stepped in one Rust call (``cocrit_envs._native.VectorEnv``) with the GIL released.

It behaves as ``SyncVectorEnv`` over N ``CocritEnv`` with Gymnasium 1.x's default next-step
autoreset: a sub-env whose episode ended (terminated or truncated) at one ``step`` is reset by
the next, which returns its first observation with reward 0, terminated and truncated False,
and ignores its action. Seeding is per sub-env as there: ``reset(seed=s)`` starts sub-env i from
``s + i`` and seeds its generator with it; the autoresets draw their seeds from it. ``info``
holds ``reward_components`` and ``blew_up`` for the sub-envs that stepped, with Gymnasium's
``_key`` masks.
"""

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from cocrit_envs import _native
from cocrit_envs.env import RENDER_FPS, RENDER_MODES, check_positive_int, check_render_mode
from cocrit_envs.seeding import checked_seed, draw_episode_seed


class CocritVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` sub-envs of the cocrit env ``env_name`` (its Rust registry name), episodes cut
    at ``max_episode_steps`` (default and most: the env's own limit); ``width`` and ``height``
    size the frames of ``render_mode="rgb_array"`` (``render()`` gives one per sub-env)."""

    metadata = {"render_modes": RENDER_MODES, "render_fps": RENDER_FPS, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        env_name: str,
        num_envs: int,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        width: int = 400,
        height: int = 300,
    ):
        check_render_mode(render_mode)
        check_positive_int(num_envs, "num_envs")
        if max_episode_steps is not None:
            check_positive_int(max_episode_steps, "max_episode_steps")
        check_positive_int(width, "width")
        check_positive_int(height, "height")
        self.render_mode = render_mode
        render_size = (width, height) if render_mode == "rgb_array" else None
        self._native = _native.VectorEnv(env_name, num_envs, max_episode_steps, render_size)
        self.env_name = self._native.name
        self.num_envs = num_envs
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (self._native.obs_dim,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (self._native.act_dim,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._reward_component_names = self._native.reward_component_names
        # Each sub-env's generator, as a CocritEnv's np_random, and the seed its next autoreset uses.
        self._sub_env_rngs = [seeding.np_random()[0] for _ in range(num_envs)]
        self._next_seeds = np.zeros(num_envs, dtype=np.uint64)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        seeds = self._sub_env_seeds(seed)
        mask = self._reset_mask(options)
        episode_seeds = np.zeros(self.num_envs, dtype=np.uint64)
        for index in range(self.num_envs) if mask is None else np.flatnonzero(mask):
            if seeds[index] is None:
                episode_seeds[index] = draw_episode_seed(self._sub_env_rngs[index])
            else:
                episode_seeds[index] = seeds[index]
                self._sub_env_rngs[index] = seeding.np_random(seeds[index])[0]
            self._next_seeds[index] = draw_episode_seed(self._sub_env_rngs[index])
        return self._native.reset(episode_seeds, mask), {}

    def step(self, actions):
        actions = np.ascontiguousarray(actions, dtype=np.float32)
        if actions.shape != self.action_space.shape:
            raise ValueError(f"{self.env_name}: actions have shape {actions.shape}, expected {self.action_space.shape}")
        obs, rewards, terminated, truncated, reset, blew_up, components = self._native.step(actions, self._next_seeds)
        for index in np.flatnonzero(reset):
            self._next_seeds[index] = draw_episode_seed(self._sub_env_rngs[index])
        return obs, rewards, terminated, truncated, self._infos(~reset, blew_up, components)

    def render(self):
        if self.render_mode is None:
            return None
        return tuple(self._native.render())

    def _sub_env_seeds(self, seed: int | list[int | None] | None) -> list[int | None]:
        """Each sub-env's reset seed, as ``SyncVectorEnv`` spreads them: ``s + i`` from an int."""
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
            return [checked_seed(int(seed) + index, self.env_name) for index in range(self.num_envs)]
        if not isinstance(seed, (list, tuple)) or len(seed) != self.num_envs:
            raise ValueError(
                f"{self.env_name}: seed must be None, an int or a list of {self.num_envs} ints or Nones, got {seed!r}"
            )
        return [None if each is None else checked_seed(each, self.env_name) for each in seed]

    def _reset_mask(self, options: dict[str, Any] | None) -> np.ndarray | None:
        """The sub-envs ``options["reset_mask"]`` selects, or None for all; other options are refused."""
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"{self.env_name}: reset takes only the option reset_mask, got {sorted(options)}")
        if mask is None:
            return None
        if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
            raise ValueError(f"{self.env_name}: options['reset_mask'] must be a bool array of shape ({self.num_envs},)")
        if not mask.any():
            raise ValueError(f"{self.env_name}: options['reset_mask'] selects no sub-env")
        return np.ascontiguousarray(mask)

    def _infos(self, stepped: np.ndarray, blew_up: np.ndarray, components: np.ndarray) -> dict[str, Any]:
        """The step's info in Gymnasium's vector layout: every key with its ``_key`` mask of the
        sub-envs that have it, here those that stepped (a reset gives an empty info)."""
        if not stepped.any():
            return {}
        terms: dict[str, np.ndarray] = {}
        for name, column in zip(self._reward_component_names, components.T):
            terms[name] = np.ascontiguousarray(column)
            terms[f"_{name}"] = stepped.copy()
        return {"reward_components": terms, "_reward_components": stepped.copy(), "blew_up": blew_up, "_blew_up": stepped.copy()}
