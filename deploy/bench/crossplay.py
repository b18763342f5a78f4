"""Cross-play: the same actors on ours and on PyBullet 3.2.7, from the very same initial states.

Run by `deploy/bench/crossplay.sh` with the throwaway PyBullet venv's python. For every env with a
reference policy (tests/fixtures/reference/ENV: an SB3 actor trained on PyBullet itself), and for
every policy trained by our pipeline given with `--ours ENV=RUN_DIR`, it runs the deterministic
actor on both simulators and prints, per env and policy, a markdown table of the mean return,
episode length and each reward term side by side with the gap (ours − PyBullet) / |PyBullet|.

Episodes start from identical states: a reference policy's from the initial joint angles recorded
in its pybullet.json (PyBullet's own resets), one of our runs from our resets (seeds 0, 1, ...),
which PyBullet then reproduces by setting its joints to those angles.
"""
import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

import reference_policies as reference

REPO = Path(__file__).resolve().parents[2]
FIXTURES = REPO / "tests" / "fixtures" / "reference"
TERMS = reference.COMPONENTS
# Gaps above this are marked in bold: the band for returns and the progress term.
GAP_MARK = 0.20


def ours(binary, env_name, policy_dir, *, initial_states=None, episodes=10):
    """Our episodes as `cocrit-env rollout` records."""
    command = [binary, "rollout", "--env", env_name, "--policy", str(policy_dir)]
    if initial_states is not None:
        command += ["--initial-states", str(initial_states)]
    else:
        command += ["--episodes", str(episodes), "--seed", "0"]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        reference.fail(f"{' '.join(command)} failed: {done.stderr.strip()}")
    return [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]


def pybullet(env, env_name, policy_dir, records):
    """PyBullet's episodes from the initial joint angles of `records` (same seeds)."""
    actor = reference.load_actor(env, policy_dir, env_name)
    return [reference.run_episode(env, env_name, actor, r["seed"], r["initial_joint_positions"]) for r in records]


def means(records):
    stats = {
        "return": np.mean([r["return"] for r in records]),
        "return_std": np.std([r["return"] for r in records]),
        "length": np.mean([r["length"] for r in records]),
    }
    for term in TERMS:
        stats[term] = np.mean([r["reward_components"].get(term, 0.0) for r in records])
    return stats


def gap(mine, theirs):
    if abs(theirs) < 1e-9:
        return "" if abs(mine) < 1e-9 else "n/a"
    value = (mine - theirs) / abs(theirs)
    text = f"{value:+.0%}"
    return f"**{text}**" if abs(value) > GAP_MARK else text


def table(title, mine, theirs, episodes):
    a, b = means(mine), means(theirs)
    lines = [f"### {title}", "", f"{episodes} episodes each from identical initial states; per-episode means.", "",
             "| statistic | ours | PyBullet | gap |", "|---|---:|---:|---:|"]
    lines.append(f"| return | {a['return']:.1f} ± {a['return_std']:.1f} | {b['return']:.1f} ± {b['return_std']:.1f} "
                 f"| {gap(a['return'], b['return'])} |")
    lines.append(f"| length | {a['length']:.0f} | {b['length']:.0f} | {gap(a['length'], b['length'])} |")
    for term in TERMS:
        lines.append(f"| {term} | {a[term]:.1f} | {b[term]:.1f} | {gap(a[term], b[term])} |")
    per_episode = ", ".join(f"{x['return']:.0f}/{y['return']:.0f}" for x, y in zip(mine, theirs))
    lines += ["", f"Returns per episode (ours/PyBullet): {per_episode}", ""]
    summary = {"title": title, "ours": {k: float(v) for k, v in a.items()},
               "pybullet": {k: float(v) for k, v in b.items()}}
    return "\n".join(lines), summary


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--binary", required=True, help="cocrit-env")
    parser.add_argument("--env", action="append", help="only these envs (repeatable; default: every fixture)")
    parser.add_argument("--ours", action="append", default=[], metavar="ENV=RUN_DIR",
                        help="also a policy trained by our pipeline (repeatable)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes of our runs' policies")
    parser.add_argument("--json", help="also write the means as JSON to this file")
    args = parser.parse_args()

    envs = args.env or sorted(p.name for p in FIXTURES.iterdir() if (p / "pybullet.json").is_file())
    runs = {}
    for item in args.ours:
        name, _, run_dir = item.partition("=")
        if not run_dir or not Path(run_dir).is_dir():
            reference.fail(f"--ours wants ENV=RUN_DIR with an existing run dir, got '{item}'")
        runs.setdefault(name, []).append(Path(run_dir))
    summaries = []
    for env_name in sorted(set(envs) | set(runs)):
        reference.check_env(env_name)
        env = reference.make_env(env_name)
        fixture = FIXTURES / env_name
        if (fixture / "pybullet.json").is_file():
            mine = ours(args.binary, env_name, fixture, initial_states=fixture / "pybullet.json")
            text, summary = table(f"{env_name}: reference policy (SB3 TD3 on PyBullet)", mine,
                                  pybullet(env, env_name, fixture, mine), len(mine))
            print(text)
            summaries.append(summary)
        for run_dir in runs.get(env_name, []):
            mine = ours(args.binary, env_name, run_dir, episodes=args.episodes)
            text, summary = table(f"{env_name}: our pipeline's policy ({run_dir.name})", mine,
                                  pybullet(env, env_name, run_dir, mine), len(mine))
            print(text)
            summaries.append(summary)
    if args.json:
        Path(args.json).write_text(json.dumps(summaries, indent=1))


if __name__ == "__main__":
    sys.exit(main())
