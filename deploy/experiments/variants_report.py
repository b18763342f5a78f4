"""Summarizes runs of several algorithms on one env (the layout deploy/experiments/seeds.sh
writes: ROOT-ALGO/seed-N/) into markdown tables: per seed the best and final mean test return,
the overestimation figures, Q_max, the learner's update rates, and the compatibility scores;
then the CKA and NBS curves (mean over seeds at each evaluation) side by side.

    python3 deploy/experiments/variants_report.py runs/bench4-swingup ddpg ddpg-c ddpg-os ddpg-cos
"""
import csv
import json
import statistics
import sys
from pathlib import Path


def seeds(root, algo):
    return sorted(Path(f"{root}-{algo}").glob("seed-*/summary.json"))


def main():
    root, algos = sys.argv[1], sys.argv[2:]
    print("| algo | seed | best mean test return | final | overest. share above max | peak excess % | Q_max | updates/s (training) | updates/s (update only) | final CKA | final NBS |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    rates = {}
    for algo in algos:
        for path in seeds(root, algo):
            j = json.load(open(path))
            rates.setdefault(algo, []).append(j["updates_per_update_s"])
            print(f"| {algo} | {j['seed']} | {j['best_mean_test_return']:.1f} | {j['final_mean_test_return']:.1f} | "
                  f"{j['overestimation_share_above_max']:.2f} | {j['overestimation_peak_excess_pct']:.1f} | {j['q_max']:.2f} | "
                  f"{j['training_updates_per_s']:.0f} | {j['updates_per_update_s']:.0f} | {j['cka']:.3f} | {j['nbs']:.3f} |")
    print()
    print("| algo | mean best return | median update-only updates/s | vs ddpg |")
    print("|---|---|---|---|")
    base = statistics.median(rates.get("ddpg", [float("nan")]))
    for algo in algos:
        bests = [json.load(open(p))["best_mean_test_return"] for p in seeds(root, algo)]
        med = statistics.median(rates[algo]) if algo in rates else float("nan")
        print(f"| {algo} | {statistics.mean(bests):.1f} | {med:.0f} | {med / base:.3f} |")
    print()
    curves = {}
    for algo in algos:
        by_step = {}
        for path in seeds(root, algo):
            for row in csv.DictReader(open(path.parent / "compat.csv")):
                step = round(int(row["env_steps"]), -4)
                by_step.setdefault(step, []).append((float(row["cka"]), float(row["nbs"])))
        curves[algo] = by_step
    steps = sorted(set().union(*[set(c) for c in curves.values()]))
    print("| env steps | " + " | ".join(f"{a} CKA | {a} NBS" for a in algos) + " |")
    print("|---|" + "---|---|" * len(algos))
    for s in steps:
        cells = []
        for a in algos:
            vals = curves[a].get(s, [])
            cells += [f"{statistics.mean(v[0] for v in vals):.3f}", f"{statistics.mean(v[1] for v in vals):.3f}"] if vals else ["-", "-"]
        print(f"| {s} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
