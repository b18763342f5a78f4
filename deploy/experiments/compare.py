"""Compares groups of finished training runs by their evaluation curves (evals.csv), as markdown
tables.

Per run: the best mean test return (Table I's figure), the mean of the last five evaluations,
and the area under the curve (the mean test return averaged over the run by the trapezoid rule
on env steps, so it is in return units). Per group: the mean and standard deviation over runs of
each. Between the first group and every other: the difference of the means and a two-sided
permutation test p-value (exact over every split of the pooled runs when there are at most
20000, else 20000 random splits with a fixed seed).

    python3 deploy/experiments/compare.py ddpg='runs/idp/ddpg-s*' ddpg-cos='runs/idp/ddpg-cos-s*'

`--until STEPS` compares on a common range: only the evaluations at up to STEPS env steps count,
and every run evaluated at STEPS or later takes part, finished or not (a run cut off before its
end has no summary.json).
"""
import csv
import glob
import itertools
import json
import math
import random
import statistics
import sys
from pathlib import Path

METRICS = ("best", "last5", "auc")
EXACT_LIMIT = 20000


def fail(message):
    print(f"compare.py: {message}", file=sys.stderr)
    sys.exit(2)


def curve(run_dir):
    path = Path(run_dir) / "evals.csv"
    try:
        rows = list(csv.DictReader(open(path)))
    except OSError as error:
        fail(f"{path}: {error.strerror} (each run dir needs its evals.csv)")
    try:
        points = [(int(r["env_steps"]), float(r["mean_return"])) for r in rows]
    except (KeyError, ValueError) as error:
        fail(f"{path}: not an evals.csv of ours ({error})")
    if len(points) < 2:
        fail(f"{path}: {len(points)} evaluation(s); a curve needs at least two")
    return points


def metrics(points):
    returns = [r for _, r in points]
    area = sum((s1 - s0) * (r0 + r1) / 2 for (s0, r0), (s1, r1) in zip(points, points[1:]))
    return {
        "best": max(returns),
        "last5": statistics.mean(returns[-5:]),
        "auc": area / (points[-1][0] - points[0][0]),
    }


def permutation_p(a, b):
    """Two-sided p-value of |mean(a) - mean(b)| under random relabelling of the pooled runs."""
    pooled, k = a + b, len(a)
    total = sum(pooled)

    def gap(chosen_sum):
        return abs(chosen_sum / k - (total - chosen_sum) / (len(pooled) - k))

    # The observed split is one of the splits: it and its ties count as extreme, to a tolerance
    # relative to the values (sums in another order differ in their last bits).
    threshold = gap(sum(a)) - 1e-9 * max(abs(x) for x in pooled)

    def extreme(chosen_sum):
        return gap(chosen_sum) >= threshold

    if math.comb(len(pooled), k) <= EXACT_LIMIT:
        splits = list(itertools.combinations(range(len(pooled)), k))
        hits = sum(extreme(sum(pooled[i] for i in split)) for split in splits)
        return hits / len(splits)
    rng = random.Random(0)
    hits = sum(extreme(sum(rng.sample(pooled, k))) for _ in range(EXACT_LIMIT))
    return (hits + 1) / (EXACT_LIMIT + 1)


def finished(run_dir):
    """Whether the run ran to its end: its summary.json says it completed (a run stopped early,
    by Ctrl-C or SIGTERM, writes one too, with completed = false; one without the field is
    taken at its word)."""
    path = Path(run_dir, "summary.json")
    if not path.is_file():
        return False
    try:
        return json.loads(path.read_text()).get("completed", True) is True
    except (OSError, ValueError, AttributeError):
        return False


def run_groups(arguments, fail, takes_part=finished, wanted="finished run dir (one with a summary.json)"):
    """The run dirs of each NAME=GLOB argument that `takes_part` accepts (by default the
    finished ones), as {name: [dirs]}."""
    groups = {}
    for argument in arguments:
        name, _, pattern = argument.partition("=")
        if not pattern:
            fail(f"'{argument}': each argument is NAME=GLOB of run dirs")
        dirs = sorted(d for d in glob.glob(pattern) if takes_part(d))
        if not dirs:
            fail(f"'{pattern}' matches no {wanted}")
        groups[name] = dirs
    return groups


def evaluated_until(run_dir):
    """The env steps of the run's last evaluation; -1 when it has none readable yet."""
    try:
        return max((int(r["env_steps"]) for r in csv.DictReader(open(Path(run_dir) / "evals.csv"))), default=-1)
    except (OSError, KeyError, ValueError):
        return -1


def until_argument(arguments):
    """`--until STEPS` taken out of the arguments: (STEPS or None, the other arguments)."""
    if "--until" not in arguments:
        return None, arguments
    at = arguments.index("--until")
    try:
        until = int(arguments[at + 1])
    except (IndexError, ValueError):
        fail("--until takes a whole number of env steps (the last evaluation that counts)")
    if until <= 0:
        fail(f"--until {until}: the env steps must be > 0")
    return until, arguments[:at] + arguments[at + 2:]


def main():
    until, arguments = until_argument(sys.argv[1:])
    if until is None:
        groups = {name: {d: metrics(curve(d)) for d in dirs} for name, dirs in run_groups(arguments, fail).items()}
    else:
        selected = run_groups(arguments, fail, lambda d: evaluated_until(d) >= until, f"run dir evaluated at {until} env steps or later")
        groups = {name: {d: metrics([p for p in curve(d) if p[0] <= until]) for d in dirs} for name, dirs in selected.items()}
    if len(groups) < 1:
        fail("usage: compare.py [--until STEPS] NAME=GLOB [NAME=GLOB ...]")

    print("| group | run | best | mean of last 5 | area under the curve |")
    print("|---|---|---:|---:|---:|")
    for name, runs in groups.items():
        for run, m in runs.items():
            print(f"| {name} | {Path(run).name} | {m['best']:.1f} | {m['last5']:.1f} | {m['auc']:.1f} |")
    print()
    print("| group | runs | best | mean of last 5 | area under the curve |")
    print("|---|---:|---:|---:|---:|")
    for name, runs in groups.items():
        cells = []
        for metric in METRICS:
            values = [m[metric] for m in runs.values()]
            spread = statistics.stdev(values) if len(values) > 1 else float("nan")
            cells.append(f"{statistics.mean(values):.1f} ± {spread:.1f}")
        print(f"| {name} | {len(runs)} | " + " | ".join(cells) + " |")
    names = list(groups)
    if len(names) > 1:
        print()
        print("| comparison | metric | difference of means | permutation p |")
        print("|---|---|---:|---:|")
        base = names[0]
        for other in names[1:]:
            for metric in METRICS:
                a = [m[metric] for m in groups[base].values()]
                b = [m[metric] for m in groups[other].values()]
                diff = statistics.mean(b) - statistics.mean(a)
                print(f"| {other} − {base} | {metric} | {diff:+.1f} | {permutation_p(a, b):.3f} |")


if __name__ == "__main__":
    main()
