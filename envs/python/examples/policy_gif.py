"""Rolls out a run's trained policy in its env and writes the episode as a GIF:

    .venv/bin/python envs/python/examples/policy_gif.py RUN_DIR OUT.gif [--steps 300] [--seed 0]

(``cocrit/HalfCheetah-v0`` for a half_cheetah run, and so on). The frames are the env's
``render_mode="rgb_array"`` images, written with Pillow; prints the episode's return.
"""

import argparse

import gymnasium
from PIL import Image

import cocrit_envs


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", help="a run dir, its networks/ dir or one of its checkpoints")
    parser.add_argument("out", help="the GIF to write")
    parser.add_argument("--steps", type=int, default=300, help="steps at most (default 300)")
    parser.add_argument("--seed", type=int, default=0, help="the episode's reset seed (default 0)")
    args = parser.parse_args()

    policy = cocrit_envs.load_policy(args.run_dir)
    if policy.env_id is None:
        parser.error(f"{args.run_dir} trained on {policy.env!r}, not one of cocrit's envs")
    env = gymnasium.make(policy.env_id, render_mode="rgb_array")
    obs, _ = env.reset(seed=args.seed)
    frames, total = [Image.fromarray(env.render())], 0.0
    for _ in range(args.steps):
        obs, reward, terminated, truncated, _ = env.step(policy(obs))
        total += float(reward)
        frames.append(Image.fromarray(env.render()))
        if terminated or truncated:
            break
    frames[0].save(args.out, save_all=True, append_images=frames[1:], duration=1000 // 30, loop=0)
    print(f"{policy}: {len(frames) - 1} steps, return {total:.1f}, {args.out}")


if __name__ == "__main__":
    main()
