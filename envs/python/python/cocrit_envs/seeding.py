"""The Rust envs' episode seeds under Gymnasium's seeding rules: ``reset(seed=s)`` starts the
Rust episode from ``s`` itself (so seed ``s`` here is seed ``s`` of ``deploy/env.sh rollout``), and
a reset without a seed draws the Rust seed from the env's ``np_random``, which ``reset(seed=s)``
seeded: a seeded reset fixes every later unseeded episode too."""

import numpy as np

#: Rust seeds are uint64.
SEED_LIMIT = 2**64
#: Drawn seeds stay below 2**63, numpy's default integer range.
DRAWN_SEED_LIMIT = 2**63


def checked_seed(seed: object, env_name: str) -> int:
    """``seed`` as a Rust seed; anything but an int in [0, 2**64) is a ValueError."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"{env_name}: seed must be an int in [0, 2**64) or None, got {seed!r}")
    if not 0 <= int(seed) < SEED_LIMIT:
        raise ValueError(f"{env_name}: seed must be an int in [0, 2**64) or None, got {seed}")
    return int(seed)


def draw_episode_seed(rng: np.random.Generator) -> int:
    """The next unseeded episode's Rust seed, from the env's generator."""
    return int(rng.integers(0, DRAWN_SEED_LIMIT))
