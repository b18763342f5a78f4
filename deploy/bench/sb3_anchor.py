"""The level anchor of Table I's rows: stock Stable-Baselines3 TD3, SAC, A2C or PPO with our
settings on PyBullet's own env, evaluated as our runs are, written as a run dir's evals.csv and
summary.json so that `deploy/experiments/summaries.py` reads it beside ours.

Run with the python of the throwaway venv that `deploy/bench/pybullet_venv.sh` makes (through
`deploy/bench/sb3_anchor.sh`); PyBullet and SB3 are never build or test dependencies.

    sb3_anchor.py --algo td3|sac|a2c|ppo [--env HalfCheetahBulletEnv-v0] [--steps 100000] [--seed 0]
        [--eval-every 10000] [--eval-episodes 10] --out DIR

Stock SB3 networks (MlpPolicy, two hidden layers of 256: SB3's ReLU, not the paper's tanh second
layer) with the settings our runs share: batch 128, gamma 0.95, tau 0.005, learning rate 3e-4,
replay 5e4, 1e4 uniformly random warm-up steps, one update per env step, one torch thread; TD3
with Gaussian exploration noise 0.1 and SB3's policy delay 2 and smoothing 0.2 / 0.5; SAC with
the automatic temperature (target entropy -|A|, initial 1.0) of SB3's defaults. A2C and PPO
(stock ActorCriticPolicy, separate policy and value networks of 256 x 256, SB3's tanh
activations, a state-independent log std starting at 0) with our `[a2c]` and `[ppo]` defaults
and gamma 0.95: PPO 2048-step rollouts, 10 epochs of minibatches of 64, clip 0.2, GAE 0.95,
entropy 0, value 0.5, gradient norm 0.5, learning rate 3e-4; A2C 5-step rollouts, GAE 0.95,
entropy 1e-3, value 0.5, gradient norm 0.5, learning rate 7e-4 with SB3's RMSprop (ours: Adam);
no warm-up. Every
`--eval-every` env steps, `--eval-episodes` deterministic test episodes on seeds disjoint from
training. Not directly comparable with our envs: other physics.
"""
import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pybullet_envs_gymnasium  # noqa: F401  (registers PyBullet's envs)
import torch
from stable_baselines3 import A2C, PPO, SAC, TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise

# Test episodes start from these seeds on: disjoint from the training env's.
EVAL_SEED_BASE = 1_000_000


def evaluate(model, env_id, episodes, seed_base):
    """Mean and standard deviation of the return of `episodes` deterministic test episodes."""
    env = gym.make(env_id)
    returns = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed_base + k)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return float(np.mean(returns)), float(np.std(returns))


class Evaluations(BaseCallback):
    """Writes an evals.csv row every `every` env steps (and at the end, by `finish`)."""

    def __init__(self, args, path):
        super().__init__()
        self.args, self.path, self.rows = args, path, []
        path.write_text("env_steps,updates,mean_return,std_return,episodes\n")

    def record(self):
        steps = self.num_timesteps
        mean, std = evaluate(self.model, self.args.env, self.args.eval_episodes, EVAL_SEED_BASE + 1000 * len(self.rows))
        self.rows.append((steps, mean))
        with self.path.open("a") as f:
            f.write(f"{steps},{self.model._n_updates},{mean},{std},{self.args.eval_episodes}\n")
        print(f"sb3-{self.args.algo} {self.args.env}: {steps} steps, mean test return {mean:.1f}", file=sys.stderr, flush=True)

    def _on_step(self):
        if self.num_timesteps % self.args.eval_every == 0:
            self.record()
        return True

    def finish(self):
        if not self.rows or self.rows[-1][0] != self.num_timesteps:
            self.record()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", choices=("td3", "sac", "a2c", "ppo"), required=True)
    parser.add_argument("--env", default="HalfCheetahBulletEnv-v0")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--warmup", type=int, default=10_000)
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    if args.algo in ("td3", "sac") and args.warmup >= args.steps:
        sys.exit(f"--warmup {args.warmup} must be below --steps {args.steps}")
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        sys.exit(f"--out {out} exists and is not empty: pick a new dir")
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    env = gym.make(args.env)
    act_dim = env.action_space.shape[0]
    shared = dict(learning_rate=3e-4, buffer_size=50_000, learning_starts=args.warmup, batch_size=128, tau=0.005, gamma=0.95,
                  train_freq=1, gradient_steps=1, seed=args.seed, device="cpu", verbose=0, policy_kwargs=dict(net_arch=[256, 256]))
    if args.algo in ("a2c", "ppo"):
        shared = dict(gamma=0.95, gae_lambda=0.95, vf_coef=0.5, max_grad_norm=0.5, seed=args.seed, device="cpu", verbose=0,
                      policy_kwargs=dict(net_arch=dict(pi=[256, 256], vf=[256, 256])))
    if args.algo == "td3":
        model = TD3("MlpPolicy", env, action_noise=NormalActionNoise(np.zeros(act_dim), 0.1 * np.ones(act_dim)), **shared)
    elif args.algo == "sac":
        model = SAC("MlpPolicy", env, **shared)
    elif args.algo == "ppo":
        shared |= dict(learning_rate=3e-4, n_steps=2048, batch_size=64, n_epochs=10, clip_range=0.2, ent_coef=0.0)
        model = PPO("MlpPolicy", env, **shared)
    else:
        shared |= dict(learning_rate=7e-4, n_steps=5, ent_coef=1e-3, normalize_advantage=False)
        model = A2C("MlpPolicy", env, **shared)
    evaluations = Evaluations(args, out / "evals.csv")
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps, callback=evaluations)
    wall = time.perf_counter() - start
    evaluations.finish()
    returns = [r for _, r in evaluations.rows]
    summary = {
        "env": args.env, "algo": f"sb3-{args.algo}", "seed": args.seed, "env_steps": model.num_timesteps,
        "updates": int(model._n_updates), "wall_s": wall, "env_steps_per_s": model.num_timesteps / wall,
        "best_mean_test_return": max(returns), "final_mean_test_return": returns[-1], "evaluations": len(returns),
        "settings": {k: v for k, v in shared.items() if k not in ("seed", "device", "verbose", "policy_kwargs")} | {"net_arch": [256, 256]},
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps({k: summary[k] for k in ("env", "algo", "seed", "best_mean_test_return", "final_mean_test_return", "env_steps_per_s")}))


if __name__ == "__main__":
    main()
