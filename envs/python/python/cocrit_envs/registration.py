"""The Gymnasium ids of the cocrit environments and their registration with Gymnasium."""

import gymnasium

from cocrit_envs import _native

#: Gymnasium id -> the env's name in the Rust registry (``envs/src/registry.rs``).
ENV_IDS = {
    "cocrit/InvertedPendulumSwingup-v0": "inverted_pendulum_swingup",
    "cocrit/InvertedDoublePendulum-v0": "inverted_double_pendulum",
    "cocrit/Hopper-v0": "hopper",
    "cocrit/Walker2D-v0": "walker2d",
    "cocrit/HalfCheetah-v0": "half_cheetah",
    "cocrit/Ant-v0": "ant",
    "cocrit/Kuka-v0": "kuka",
}


def register_envs() -> None:
    """Registers every id of ``ENV_IDS`` not registered yet, with the Rust env's time limit, a
    single-env entry point (``CocritEnv``) and a vector one (``CocritVectorEnv``)."""
    for env_id, env_name in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point="cocrit_envs.env:CocritEnv",
            vector_entry_point="cocrit_envs.vector_env:CocritVectorEnv",
            max_episode_steps=_native.env_spec(env_name)["max_episode_steps"],
            kwargs={"env_name": env_name},
        )
