"""Compares groups of finished training runs by what their summary.json says of overestimation
and compatibility, as markdown tables.

Per run: Q_max, the share of evaluations after the first update whose mean Q exceeds the largest
mean discounted return so far, the peak excess in percent, the final CKA and NBS scores (summed
over the 3 x 3 layer pairs), blown-up episodes and wall time. Per group: mean and standard
deviation of the share, the peak excess, CKA and NBS. Between the first group and every other:
the difference of the means and compare.py's two-sided permutation p-value.

    python3 deploy/experiments/summaries.py ddpg='runs/hc/ddpg-s*' ddpg-cos='runs/hc/ddpg-cos-s*'
"""
import json
import statistics
import sys
from pathlib import Path

from compare import permutation_p, run_groups

COMPARED = (("overestimation_share_above_max", "share above max"), ("overestimation_peak_excess_pct", "peak excess %"), ("cka", "final CKA"), ("nbs", "final NBS"))


def fail(message):
    print(f"summaries.py: {message}", file=sys.stderr)
    sys.exit(2)


def main():
    groups = {}
    for name, dirs in run_groups(sys.argv[1:], fail).items():
        runs = {}
        for d in dirs:
            try:
                runs[d] = json.loads(Path(d, "summary.json").read_text())
            except (OSError, ValueError) as error:
                fail(f"{d}/summary.json: {error}")
        groups[name] = runs
    if not groups:
        fail("usage: summaries.py NAME=GLOB [NAME=GLOB ...]")

    print("| group | run | Q_max | overest. share above max | peak excess % | final CKA | final NBS | blown-up episodes | wall s |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, runs in groups.items():
        for run, s in runs.items():
            print(f"| {name} | {Path(run).name} | {s['q_max']:.1f} | {s['overestimation_share_above_max']:.2f} | {s['overestimation_peak_excess_pct']:.2f} "
                  f"| {s['cka']:.3f} | {s['nbs']:.3f} | {s['blown_up_episodes']} | {s['wall_s']:.0f} |")
    print()
    print("| group | runs | " + " | ".join(label for _, label in COMPARED) + " |")
    print("|---|---:|" + "---:|" * len(COMPARED))
    for name, runs in groups.items():
        cells = []
        for key, _ in COMPARED:
            values = [s[key] for s in runs.values()]
            spread = statistics.stdev(values) if len(values) > 1 else float("nan")
            cells.append(f"{statistics.mean(values):.3f} ± {spread:.3f}")
        print(f"| {name} | {len(runs)} | " + " | ".join(cells) + " |")
    names = list(groups)
    if len(names) > 1:
        print()
        print("| comparison | figure | difference of means | permutation p |")
        print("|---|---|---:|---:|")
        for other in names[1:]:
            for key, label in COMPARED:
                a = [s[key] for s in groups[names[0]].values()]
                b = [s[key] for s in groups[other].values()]
                print(f"| {other} − {names[0]} | {label} | {statistics.mean(b) - statistics.mean(a):+.3f} | {permutation_p(a, b):.3f} |")


if __name__ == "__main__":
    main()
