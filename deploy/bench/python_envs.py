"""Env steps per second from Python: the cocrit envs (``cocrit/*``, the Rust physics behind
Gymnasium) as one env and vectorized (``make_vec(..., vectorization_mode="vector_entry_point")``),
beside PyBullet 3.2.7's same envs (``pybullet_envs_gymnasium``, one env and ``SyncVectorEnv``).

Random actions, resets included (autoresets in the vector envs), every measurement in a fresh
process; a vector step of N sub-envs counts N env steps. Pin it to one core for the figures:

    source deploy/setup.sh && bash envs/python/build.sh
    taskset -c 0 .venv/bin/python deploy/bench/python_envs.py \\
        --pybullet-python "$(bash deploy/bench/pybullet_venv.sh)"

prints a Markdown table of the medians over ``--repeats`` measurements. Without
``--pybullet-python`` only the cocrit side is measured. ``measure`` (one measurement as a JSON
line) is what the table's processes run.
"""

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

#: cocrit id -> PyBullet's id in pybullet_envs_gymnasium (None: it registers no Kuka).
COUNTERPARTS = {
    "cocrit/InvertedPendulumSwingup-v0": "InvertedPendulumSwingupBulletEnv-v0",
    "cocrit/InvertedDoublePendulum-v0": "InvertedDoublePendulumBulletEnv-v0",
    "cocrit/Hopper-v0": "HopperBulletEnv-v0",
    "cocrit/Walker2D-v0": "Walker2DBulletEnv-v0",
    "cocrit/HalfCheetah-v0": "HalfCheetahBulletEnv-v0",
    "cocrit/Ant-v0": "AntBulletEnv-v0",
    "cocrit/Kuka-v0": None,
}
COCRIT_SIZES = [1, 8, 64]
PYBULLET_SIZES = [1, 8]
#: Pre-drawn random actions, cycled, so that drawing them costs the same little on both sides.
ACTION_POOL = 256


def measure(env_id: str, num_envs: int, seconds: float) -> float:
    """Env steps per second of ``env_id``: one env for ``num_envs == 1``, else a vector env."""
    import gymnasium
    import numpy as np

    if env_id.startswith("cocrit/"):
        import cocrit_envs  # noqa: F401  (registers cocrit/*)
        mode = "vector_entry_point"
    else:
        import pybullet_envs_gymnasium  # noqa: F401  (registers *BulletEnv-v0)
        mode = "sync"
    rng = np.random.default_rng(0)
    if num_envs == 1:
        env = gymnasium.make(env_id)
        env.reset(seed=0)
        actions = rng.uniform(-1, 1, (ACTION_POOL, *env.action_space.shape)).astype(np.float32)
        steps, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            for action in actions:
                _, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    env.reset()
            steps += ACTION_POOL
    else:
        env = gymnasium.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode)
        env.reset(seed=0)
        calls = max(1, ACTION_POOL // num_envs)
        actions = rng.uniform(-1, 1, (calls, *env.action_space.shape)).astype(np.float32)
        steps, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            for batch in actions:
                env.step(batch)
            steps += calls * num_envs
    return steps / (time.perf_counter() - start)


def measured_in_a_process(python: str, env_id: str, num_envs: int, seconds: float) -> float:
    """One measurement by ``python`` running this script's ``measure`` (PyBullet prints lines of
    its own on stdout: only the JSON one is read)."""
    command = [python, __file__, "measure", "--env-id", env_id, "--num-envs", str(num_envs), "--seconds", str(seconds)]
    printed = subprocess.run(command, check=True, capture_output=True, text=True).stdout
    line = next(line for line in printed.splitlines() if line.startswith("{"))
    return json.loads(line)["steps_per_s"]


def table(pybullet_python: str | None, repeats: int, seconds: float) -> str:
    """The Markdown table of medians, one row per env."""
    def median(python: str, env_id: str, num_envs: int) -> str:
        runs = [measured_in_a_process(python, env_id, num_envs, seconds) for _ in range(repeats)]
        return f"{statistics.median(runs):,.0f}"

    columns = [f"cocrit N={n}" if n > 1 else "cocrit 1 env" for n in COCRIT_SIZES]
    if pybullet_python:
        columns += [f"PyBullet N={n}" if n > 1 else "PyBullet 1 env" for n in PYBULLET_SIZES]
    rows = ["| env | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for env_id, pybullet_id in COUNTERPARTS.items():
        cells = [median(sys.executable, env_id, n) for n in COCRIT_SIZES]
        if pybullet_python:
            cells += [median(pybullet_python, pybullet_id, n) if pybullet_id else "—" for n in PYBULLET_SIZES]
        rows.append(f"| {env_id} | " + " | ".join(cells) + " |")
        print(rows[-1], file=sys.stderr, flush=True)
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pybullet-python", help="the PyBullet venv's interpreter (deploy/bench/pybullet_venv.sh prints it)")
    parser.add_argument("--repeats", type=int, default=3, help="measurements per cell; the table shows their median")
    parser.add_argument("--seconds", type=float, default=2.0, help="wall time per measurement")
    commands = parser.add_subparsers(dest="command")
    one = commands.add_parser("measure", help="one measurement, printed as a JSON line")
    one.add_argument("--env-id", required=True)
    one.add_argument("--num-envs", type=int, default=1)
    one.add_argument("--seconds", type=float, default=2.0)
    args = parser.parse_args()
    if args.command == "measure":
        print(json.dumps({"env_id": args.env_id, "num_envs": args.num_envs,
                          "steps_per_s": measure(args.env_id, args.num_envs, args.seconds)}))
        return
    if args.pybullet_python and not Path(args.pybullet_python).is_file():
        sys.exit(f"--pybullet-python {args.pybullet_python}: no such interpreter (make it with deploy/bench/pybullet_venv.sh)")
    print(table(args.pybullet_python, args.repeats, args.seconds))


if __name__ == "__main__":
    main()
