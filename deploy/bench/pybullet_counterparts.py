"""PyBullet 3.2.7's counterparts of cocrit's environments, measured the way `cocrit-env` measures ours.

Only for comparisons: run by `deploy/env.sh bench --with-pybullet` and `deploy/bench/fidelity.sh`
with the interpreter of the throwaway venv that `deploy/bench/pybullet_venv.sh` makes
(pybullet==3.2.7 gym==0.26.2 numpy==1.26.4). PyBullet is never a build or test dependency.

    python pybullet_counterparts.py speed --env hopper --seconds 3
    python pybullet_counterparts.py rollout --env hopper --episodes 5 --seed 0 --policy random

`speed` prints {"env", "steps_per_s"}; `rollout` prints one JSON line per episode with the fields
of `cocrit-env rollout` (reward components named as ours; PyBullet's always-zero terms left out).
PyBullet itself prints a few lines (`argv[0]=`) on stdout: read only the lines that start with {.
"""
import argparse
import importlib.util
import json
import sys
import time
import types

import numpy as np

# pybullet_envs/__init__.py registers its envs through a gym API older than 0.26 and fails; the
# env classes themselves do not need it, so import the package's modules without running it.
_package = types.ModuleType("pybullet_envs")
_package.__path__ = list(importlib.util.find_spec("pybullet_envs").submodule_search_locations)
sys.modules["pybullet_envs"] = _package

from pybullet_envs.bullet.kukaGymEnv import KukaGymEnv  # noqa: E402
from pybullet_envs import gym_locomotion_envs as locomotion  # noqa: E402
from pybullet_envs import gym_pendulum_envs as pendulum  # noqa: E402

# PyBullet's `env.rewards` entries, named as cocrit names its reward components (None: a term
# that is always 0 in PyBullet and that ours leaves out).
_LOCOMOTION_TERMS = ["alive", "progress", "electricity", "joints_at_limit", None]

# cocrit registry name -> (PyBullet env class, reward term names or None if it keeps no list).
ENVS = {
    "inverted_pendulum_swingup": (pendulum.InvertedPendulumSwingupBulletEnv, ["cos_theta"]),
    "inverted_double_pendulum": (pendulum.InvertedDoublePendulumBulletEnv, ["alive", "distance_penalty", None]),
    "hopper": (locomotion.HopperBulletEnv, _LOCOMOTION_TERMS),
    "walker2d": (locomotion.Walker2DBulletEnv, _LOCOMOTION_TERMS),
    "half_cheetah": (locomotion.HalfCheetahBulletEnv, _LOCOMOTION_TERMS),
    "ant": (locomotion.AntBulletEnv, _LOCOMOTION_TERMS),
    "kuka": (lambda: KukaGymEnv(renders=False, isDiscrete=False), None),
}
# The time limit gym's registration would add (KukaGymEnv ends its own episodes at 1000 too).
MAX_EPISODE_STEPS = 1000


def make(name):
    if name not in ENVS:
        sys.exit(f"no PyBullet counterpart of '{name}'; known: {', '.join(ENVS)}")
    return ENVS[name][0]()


def steps_per_second(name, seconds):
    """Random actions, resets included, one thread, for `seconds` of wall time."""
    env = make(name)
    rng = np.random.default_rng(0)
    shape = env.action_space.shape
    env.seed(0)
    env.reset()
    steps, length = 0, 0
    start = time.perf_counter()
    while True:
        _, _, done, _ = env.step(rng.uniform(-1.0, 1.0, size=shape))
        steps += 1
        length += 1
        if done or length >= MAX_EPISODE_STEPS:
            env.reset()
            length = 0
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            env.close()
            return steps / elapsed


def run_episode(env, name, seed, policy):
    """One episode from `seed` (env seed and action stream), as a cocrit-env rollout record."""
    terms = ENVS[name][1]
    rng = np.random.default_rng(seed)
    shape = env.action_space.shape
    env.seed(seed)
    env.reset()
    episode_return, length, done = 0.0, 0, False
    sums = {term: 0.0 for term in terms or [] if term is not None}
    obs_min, obs_max = None, None
    while not done and length < MAX_EPISODE_STEPS:
        action = rng.uniform(-1.0, 1.0, size=shape) if policy == "random" else np.zeros(shape)
        obs, reward, done, _ = env.step(action)
        obs = np.asarray(obs, dtype=np.float64)
        length += 1
        episode_return += float(reward)
        obs_min = obs if obs_min is None else np.minimum(obs_min, obs)
        obs_max = obs if obs_max is None else np.maximum(obs_max, obs)
        for term, value in zip(terms or [], getattr(env, "rewards", [])):
            if term is not None:
                sums[term] += float(value)
    # A walker's `calc_state` keeps the torso position; the other robots have none.
    torso_xyz = getattr(getattr(env, "robot", None), "body_xyz", None)
    torso_z = None if torso_xyz is None else float(torso_xyz[2])
    return {
        "env": name,
        "seed": seed,
        "return": episode_return,
        "length": length,
        "terminated": bool(done),
        "truncated": not done,
        "blew_up": False,
        "reward_components": sums,
        "obs_min": obs_min.tolist(),
        "obs_max": obs_max.tolist(),
        "final_torso_z": torso_z,
    }


def rollout(name, seed, policy, episodes, min_steps=0):
    """`episodes` episodes from seeds seed, seed + 1, ..., and more until `min_steps` steps in all."""
    env = make(name)
    records = []
    while len(records) < episodes or sum(r["length"] for r in records) < min_steps:
        records.append(run_episode(env, name, seed + len(records), policy))
    env.close()
    return records


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    speed = commands.add_parser("speed", help="steps per second")
    speed.add_argument("--env", required=True)
    speed.add_argument("--seconds", type=float, default=3.0)
    episodes = commands.add_parser("rollout", help="episodes as JSON lines")
    episodes.add_argument("--env", required=True)
    episodes.add_argument("--episodes", type=int, default=1)
    episodes.add_argument("--min-steps", type=int, default=0, help="add episodes until this many steps")
    episodes.add_argument("--seed", type=int, default=0)
    episodes.add_argument("--policy", choices=["random", "zero"], default="random")
    args = parser.parse_args()
    if args.command == "speed":
        print(json.dumps({"env": args.env, "steps_per_s": steps_per_second(args.env, args.seconds)}))
    else:
        for record in rollout(args.env, args.seed, args.policy, args.episodes, args.min_steps):
            print(json.dumps(record))


if __name__ == "__main__":
    main()
