"""The seven cocrit environments, rapier3d rebuilds of PyBullet's, as Gymnasium environments.

Importing the package registers them (ids in ``ENV_IDS``)::

    import cocrit_envs, gymnasium
    env = gymnasium.make("cocrit/Hopper-v0")
    envs = gymnasium.make_vec("cocrit/Hopper-v0", num_envs=8, vectorization_mode="vector_entry_point")

``gymnasium.make("cocrit_envs:cocrit/Hopper-v0")`` imports it on the way. The physics is the Rust
crate ``cocrit-envs``: the same code, seeds and results as the Rust side's. ``load_policy(RUN_DIR)``
gives a policy trained by cocrit as a callable obs -> action.
"""

from cocrit_envs.env import CocritEnv
from cocrit_envs.policy import Policy, load_policy
from cocrit_envs.registration import ENV_IDS, register_envs
from cocrit_envs.vector_env import CocritVectorEnv

register_envs()

__all__ = ["ENV_IDS", "CocritEnv", "CocritVectorEnv", "Policy", "load_policy", "register_envs"]
