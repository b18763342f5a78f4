"""Tabulates summary.json figures of groups of finished runs as markdown: per group, the mean
and standard deviation over its runs of each KEY (missing keys are left blank).

    python3 deploy/experiments/table.py --keys best_mean_test_return,env_steps_per_s ppo='runs/x/ppo-s*' a2c='runs/x/a2c-s*'
"""
import json
import math
import statistics
import sys
from pathlib import Path

from compare import run_groups


def fail(message):
    print(f"table.py: {message}", file=sys.stderr)
    sys.exit(2)


def cell(values):
    values = [v for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    if not values:
        return ""
    spread = f" ± {statistics.stdev(values):.3g}" if len(values) > 1 else ""
    return f"{statistics.mean(values):.4g}{spread}"


def main():
    args = sys.argv[1:]
    if len(args) < 3 or args[0] != "--keys":
        fail("usage: table.py --keys KEY[,KEY...] NAME=GLOB [NAME=GLOB ...]")
    keys = [k for k in args[1].split(",") if k]
    groups = run_groups(args[2:], fail)
    print("| group | runs | " + " | ".join(keys) + " |")
    print("|---|---:|" + "---:|" * len(keys))
    for name, dirs in groups.items():
        summaries = [json.loads(Path(d, "summary.json").read_text()) for d in dirs]
        print(f"| {name} | {len(dirs)} | " + " | ".join(cell([s.get(k) for s in summaries]) for k in keys) + " |")


if __name__ == "__main__":
    main()
