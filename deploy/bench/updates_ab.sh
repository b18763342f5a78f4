#!/usr/bin/env bash
# Two builds' update rates side by side: A and B are cocrit-bench-updates binaries (e.g. frozen
# copies from before and after a change), alternated round by round on one core with one thread
# on half_cheetah, so that a load drifting over the minutes hits both alike.
#
#   deploy/bench/updates_ab.sh A_BIN B_BIN [ROUNDS (default 3)] [CORE (default 0)]
#
# Prints each round's JSON line behind "A r" or "B r", then per algorithm the median updates/s of
# each side and the median and range of the per-round ratios B/A.
set -eo pipefail
[[ $# -ge 2 && -x "$1" && -x "$2" ]] || { echo "usage: $0 A_BIN B_BIN [ROUNDS] [CORE] (two cocrit-bench-updates binaries)" >&2; exit 2; }
a="$1"; b="$2"; rounds="${3:-3}"; core="${4:-0}"
[[ "$rounds" =~ ^[1-9][0-9]*$ ]] || { echo "ROUNDS: '$rounds' is not a positive whole number" >&2; exit 2; }
algos=(--algo ddpg --algo ddpg-cos --algo td3 --algo sac --algo d4pg)
lines=$(mktemp)
trap 'rm -f "$lines"' EXIT
for r in $(seq "$rounds"); do
    for side in A B; do
        bin=$a; [[ $side == B ]] && bin=$b
        taskset -c "$core" "$bin" --env half_cheetah "${algos[@]}" --updates 1000 --rounds 1 --threads 1 --json | sed "s/^/$side $r /" | tee -a "$lines"
    done
done
python3 - "$lines" <<'PY'
import collections, json, statistics, sys
rates = collections.defaultdict(dict)
for line in open(sys.argv[1]):
    side, r, text = line.split(" ", 2)
    d = json.loads(text)
    rates[d["algo"]].setdefault(int(r), {})[side] = d["updates_per_s"]
for algo, rounds in rates.items():
    pairs = [(v["A"], v["B"]) for v in rounds.values() if "A" in v and "B" in v]
    ratios = [b / a for a, b in pairs]
    print(f"{algo}: A {statistics.median(a for a, _ in pairs):.1f}, B {statistics.median(b for _, b in pairs):.1f} updates/s; B/A median {statistics.median(ratios):.3f} (rounds {min(ratios):.3f}-{max(ratios):.3f})")
PY
