"""Summarizes the compatible critic's operating regime of finished runs from their train.csv, as a
markdown table: per run and per third of its logged periods (early, middle, late), the mean of
the baseline, the rate's mean, min and max, the shares of rates clipped at 1 - lambda and
1 + lambda, the warm-up share of the sampled rows and the share of targets clipped at Q_max.
Periods without a baseline (NaN, before one exists) are left out of its columns; a run stopped
before its end (summary.json: completed = false) is left out, as compare.py does.

    python3 deploy/experiments/rates.py 'runs/idp/ddpg-cos-s*'
"""
import csv
import glob
import math
import statistics
import sys
from pathlib import Path

from compare import finished

COLUMNS = ("baseline", "rate_mean", "rate_min", "rate_max", "rate_clipped_low", "rate_clipped_high",
           "warmup_share", "target_clipped_share")


def fail(message):
    print(f"rates.py: {message}", file=sys.stderr)
    sys.exit(2)


def mean_of(rows, column):
    values = [float(r[column]) for r in rows if r.get(column) not in (None, "")]
    values = [v for v in values if math.isfinite(v)]
    return statistics.mean(values) if values else float("nan")


def main():
    if len(sys.argv) < 2:
        fail("usage: rates.py GLOB [GLOB ...] (finished run dirs: a train.csv, and a summary.json that does not say completed = false)")
    dirs = sorted(d for pattern in sys.argv[1:] for d in glob.glob(pattern) if finished(d))
    if not dirs:
        fail(f"{sys.argv[1:]} match no finished run dir (one whose summary.json does not say completed = false)")
    print("| run | part | " + " | ".join(COLUMNS) + " |")
    print("|---|---|" + "---:|" * len(COLUMNS))
    for run in dirs:
        rows = list(csv.DictReader(open(Path(run) / "train.csv")))
        missing = [c for c in COLUMNS if rows and c not in rows[0]]
        if missing:
            fail(f"{run}/train.csv has no column {missing[0]} (a run of an older cocrit?)")
        third = max(1, len(rows) // 3)
        parts = {"early": rows[:third], "middle": rows[third:2 * third], "late": rows[2 * third:]}
        for part, chunk in parts.items():
            cells = [f"{mean_of(chunk, c):.3g}" for c in COLUMNS]
            print(f"| {Path(run).name} | {part} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
