"""Ours beside PyBullet 3.2.7 on the same statistics, as markdown: random-policy return and
episode length, mean per step of each reward term, observation range, and the zero-action episode
(length and final torso height). Run by `deploy/bench/fidelity.sh` with the throwaway venv's
python; ours comes from `cocrit-env rollout`, PyBullet's from `pybullet_counterparts.py`.

Both sides run the same number of random episodes (seeds 0, 1, ...): PyBullet's first, as many as
fill --steps steps, then ours with that count. Gaps over 25% are marked in bold.
"""
import argparse
import json
import subprocess

import pybullet_counterparts

GAP_MARK = 0.25


def ours(binary, *args):
    output = subprocess.run([binary, *args], check=True, capture_output=True, text=True).stdout
    return output


def our_records(binary, env, episodes, policy):
    text = ours(binary, "rollout", "--env", env, "--episodes", str(episodes), "--seed", "0", "--policy", policy)
    return [json.loads(line) for line in text.splitlines() if line.startswith("{")]


def summary(records):
    steps = sum(r["length"] for r in records)
    components = {}
    for record in records:
        for name, value in record["reward_components"].items():
            components[name] = components.get(name, 0.0) + value / steps
    dims = len(records[0]["obs_min"])
    obs_min = [min(r["obs_min"][i] for r in records) for i in range(dims)]
    obs_max = [max(r["obs_max"][i] for r in records) for i in range(dims)]
    return {
        "episodes": len(records),
        "steps": steps,
        "mean_return": sum(r["return"] for r in records) / len(records),
        "mean_length": steps / len(records),
        "components": components,
        "obs_min": obs_min,
        "obs_max": obs_max,
    }


def gap(mine, theirs):
    if mine is None or theirs is None:
        return ""
    scale = abs(theirs)
    if scale < 1e-9:
        return "" if abs(mine) < 1e-9 else "n/a"
    relative = (mine - theirs) / scale
    text = f"{relative:+.0%}"
    return f"**{text}**" if abs(relative) > GAP_MARK else text


def number(value):
    return "—" if value is None else f"{value:.4g}"


def table(env, mine, theirs, zero_mine, zero_theirs):
    rows = [
        ("mean return", mine["mean_return"], theirs["mean_return"]),
        ("mean episode length", mine["mean_length"], theirs["mean_length"]),
    ]
    for name in dict.fromkeys([*mine["components"], *theirs["components"]]):
        rows.append((f"mean per step: {name}", mine["components"].get(name), theirs["components"].get(name)))
    rows += [
        ("obs min (all entries)", min(mine["obs_min"]), min(theirs["obs_min"])),
        ("obs max (all entries)", max(mine["obs_max"]), max(theirs["obs_max"])),
        ("zero action: episode length", zero_mine["length"], zero_theirs["length"]),
        ("zero action: final torso z", zero_mine["final_torso_z"], zero_theirs["final_torso_z"]),
    ]
    widths_differ = [
        str(i)
        for i, (a, b, c, d) in enumerate(zip(mine["obs_min"], mine["obs_max"], theirs["obs_min"], theirs["obs_max"]))
        if abs((b - a) - (d - c)) > GAP_MARK * max(d - c, 1e-3)
    ]
    lines = [
        f"### {env}",
        "",
        f"{theirs['episodes']} random episodes each ({mine['steps']} steps ours, {theirs['steps']} PyBullet); "
        "zero action: one episode from seed 0.",
        "",
        "| statistic | ours | PyBullet | gap |",
        "|---|---:|---:|---:|",
    ]
    lines += [f"| {label} | {number(a)} | {number(b)} | {gap(a, b)} |" for label, a, b in rows]
    lines += [
        "",
        f"Observation entries whose range (max − min) differs by over 25%: {', '.join(widths_differ) or 'none'}.",
        "",
    ]
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--binary", required=True, help="the cocrit-env binary")
    parser.add_argument("--steps", type=int, default=3000, help="random steps per env (PyBullet's side)")
    parser.add_argument("--env", action="append", help="only these (repeatable); default: every env of ours")
    args = parser.parse_args()
    listed = ours(args.binary, "list").splitlines()[1:]
    names = args.env or [line.split()[0] for line in listed if line.strip()]
    print("## Fidelity: ours beside PyBullet 3.2.7\n")
    print(f"Random actions U(−1, 1); {args.steps} PyBullet steps per env. Gap = (ours − PyBullet) / |PyBullet|.\n")
    for env in names:
        if env not in pybullet_counterparts.ENVS:
            print(f"### {env}\n\nNo PyBullet counterpart.\n")
            continue
        theirs = pybullet_counterparts.rollout(env, 0, "random", 1, args.steps)
        mine = our_records(args.binary, env, len(theirs), "random")
        zero_theirs = pybullet_counterparts.rollout(env, 0, "zero", 1)[0]
        zero_mine = our_records(args.binary, env, 1, "zero")[0]
        print(table(env, summary(mine), summary(theirs), zero_mine, zero_theirs), flush=True)


if __name__ == "__main__":
    main()
