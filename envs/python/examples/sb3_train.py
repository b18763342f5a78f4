"""Stable-Baselines3 on a cocrit env, unchanged: SB3's env checker, then SAC with its defaults
on ``cocrit/InvertedPendulumSwingup-v0`` for a few thousand steps, then the mean return of
deterministic evaluation episodes (a pendulum left hanging scores about -1000 per episode, one
held upright about +1000).

    source deploy/setup.sh && bash envs/python/build.sh
    .venv/bin/pip install stable-baselines3
    .venv/bin/python envs/python/examples/sb3_train.py --steps 5000
"""

import argparse
import time

import gymnasium
from stable_baselines3 import SAC
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import cocrit_envs  # noqa: F401  (registers cocrit/*)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-id", default="cocrit/InvertedPendulumSwingup-v0")
    parser.add_argument("--steps", type=int, default=5000, help="training env steps")
    parser.add_argument("--learning-starts", type=int, default=1000, help="random steps before the first update")
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    env = gymnasium.make(args.env_id)
    check_env(env.unwrapped)
    model = SAC("MlpPolicy", env, learning_starts=args.learning_starts, seed=args.seed, device="cpu")
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    train_seconds = time.perf_counter() - start

    eval_env = Monitor(gymnasium.make(args.env_id))
    eval_env.reset(seed=args.seed + 1)
    start = time.perf_counter()
    mean_return, std_return = evaluate_policy(model, eval_env, n_eval_episodes=args.eval_episodes, deterministic=True)
    eval_seconds = time.perf_counter() - start
    print(f"{args.env_id}: SAC, {args.steps} steps in {train_seconds:.1f} s; "
          f"evaluation over {args.eval_episodes} episodes: return {mean_return:.1f} +- {std_return:.1f} ({eval_seconds:.1f} s)")


if __name__ == "__main__":
    main()
