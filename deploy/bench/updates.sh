#!/usr/bin/env bash
# The learner's update rate beside PyTorch's, in one command, on one core:
#
#   deploy/bench/updates.sh [--env NAME] [--algo A]... [--rounds R] [--seconds S] [--threads T] [--core C]
#   deploy/bench/updates.sh --runs K [the same flags]
#
# Alternates R rounds (default 3) of our update benchmark (`cocrit-bench-updates --json`: the
# algorithms named by --algo, default the DDPG family ddpg, ddpg-c, ddpg-os, ddpg-cos; about S
# seconds each, default 4) with R rounds of ../shared/anchors/torch_update_rate.py
# (the same DDPG update in PyTorch eager, with foreach and with fused Adam, run with the project's
# .venv python), every process pinned to core C (default 0) with T intra-op threads (default 1).
# Prints one JSON line per algorithm and side, {"side", "algo", "env", "threads",
# "updates_per_s"} (median over the rounds; PyTorch's lines also name their "variant"), then the
# ratios, each the median of the ratios measured round by round (A and B ran back to back, so a
# load that drifts over the minutes cancels). On a shared machine say how loaded it was.
#
# With --runs K it times K runs of each algorithm (the DDPG family, td3, sac) updated as one pack (one
# learner's batched update) against the same K runs updated one after another, beside
# deploy/bench/gemm_bound.py (the matrix products of one DDPG update alone, what no rewrite of the
# update can beat on this CPU), alternating R rounds: one JSON line per algorithm {"algo", "env",
# "runs", "threads", "packed_run_updates_per_s", "separate_run_updates_per_s", "ratio"} (medians),
# then {"gemm_only_updates_per_s", "bound_over_separate"}: the most a pack of DDPG runs could gain.
set -eo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../setup.sh"
cd "$COCRIT_ROOT"

env=half_cheetah rounds=3 seconds=4 threads=1 core=0 algos=() runs=
while [[ $# -gt 0 ]]; do
    case "$1" in
        --env) env="$2"; shift 2 ;;
        --algo) algos+=(--algo "$2"); shift 2 ;;
        --rounds) rounds="$2"; shift 2 ;;
        --seconds) seconds="$2"; shift 2 ;;
        --threads) threads="$2"; shift 2 ;;
        --core) core="$2"; shift 2 ;;
        --runs) runs="$2"; shift 2 ;;
        -h|--help) sed -n '2,24p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "updates.sh: unknown argument '$1' (allowed: --env NAME, --algo A, --rounds R, --seconds S, --threads T, --core C, --runs K)" >&2; exit 2 ;;
    esac
done
[[ ${#algos[@]} -gt 0 ]] || algos=(--algo ddpg --algo ddpg-c --algo ddpg-os --algo ddpg-cos)
cargo build --release --quiet -p cocrit-learner --bin cocrit-bench-updates

lines=$(mktemp)
trap 'rm -f "$lines"' EXIT
# About `seconds` of updates per algorithm at the ~300 updates/s this machine gave before.
updates=$((seconds * 300))

if [[ -n "$runs" ]]; then
    [[ "$runs" =~ ^[1-9][0-9]*$ ]] || { echo "updates.sh: --runs takes a whole number >= 1, not '$runs'" >&2; exit 2; }
    for ((round = 1; round <= rounds; round++)); do
        echo "updates.sh: round $round of $rounds on core $core, $runs runs" >&2
        taskset -c "$core" target/release/cocrit-bench-updates --env "$env" --runs "$runs" --rounds 1 --updates "$updates" --threads "$threads" "${algos[@]}" \
            | sed "s/^{/{\"round\": $round, /" >>"$lines"
        read -r obs act < <(tail -n 1 "$lines" | "$COCRIT_VENV/bin/python" -c 'import json, sys; l = json.loads(sys.stdin.read()); print(l["obs"], l["act"])')
        taskset -c "$core" "$COCRIT_VENV/bin/python" deploy/bench/gemm_bound.py --obs "$obs" --act "$act" --rounds 1 --seconds "$seconds" \
            | sed "s/^{/{\"round\": $round, /" >>"$lines"
    done
    "$COCRIT_VENV/bin/python" - "$lines" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
packs = [r for r in rows if "algo" in r]
bounds = {r["round"]: r["gemm_only_updates_per_s"] for r in rows if "gemm_only_updates_per_s" in r}
median = lambda xs: round(statistics.median(xs), 3)
for algo in dict.fromkeys(r["algo"] for r in packs):
    mine = [r for r in packs if r["algo"] == algo]
    line = {k: mine[0][k] for k in ("algo", "env", "runs", "threads")}
    for key in ("packed_run_updates_per_s", "separate_run_updates_per_s", "ratio"):
        line[key] = median([r[key] for r in mine])
    print(json.dumps(line))
ddpg = {r["round"]: r["separate_run_updates_per_s"] for r in packs if r["algo"] == "ddpg"}
line = {"gemm_only_updates_per_s": median(list(bounds.values()))}
if ddpg:
    line["bound_over_separate"] = median([bounds[k] / ddpg[k] for k in ddpg if k in bounds])
print(json.dumps(line))
PY
    exit
fi

anchor="$COCRIT_ROOT/../shared/anchors/torch_update_rate.py"
[[ -f "$anchor" ]] || { echo "updates.sh: the PyTorch anchor $anchor is missing" >&2; exit 1; }
for ((round = 1; round <= rounds; round++)); do
    echo "updates.sh: round $round of $rounds on core $core" >&2
    taskset -c "$core" target/release/cocrit-bench-updates --env "$env" --json --rounds 1 --updates "$updates" --threads "$threads" "${algos[@]}" \
        | sed "s/^{/{\"round\": $round, /" >>"$lines"
    read -r obs act < <(tail -n 1 "$lines" | "$COCRIT_VENV/bin/python" -c 'import json, sys; l = json.loads(sys.stdin.read()); print(l["obs"], l["act"])')
    taskset -c "$core" "$COCRIT_VENV/bin/python" -W ignore "$anchor" --obs "$obs" --act "$act" --threads "$threads" --seconds "$seconds" --no-compile 2>/dev/null \
        | sed "s/^{/{\"round\": $round, /" >>"$lines"
done

"$COCRIT_VENV/bin/python" - "$lines" "$env" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
env = sys.argv[2]
def key(r):
    return ("cocrit", r["algo"], None) if "algo" in r else ("pytorch", "ddpg", r["variant"])
rates = {}
for r in rows:
    rates.setdefault(key(r), {})[r["round"]] = r["updates_per_s"]
threads = rows[0]["threads"]
for (side, algo, variant), by_round in rates.items():
    line = {"side": side, "algo": algo, "env": env, "threads": threads, "updates_per_s": round(statistics.median(by_round.values()), 1)}
    if variant:
        line["variant"] = variant
    print(json.dumps(line))
def ratio(a, b, name):
    per_round = [rates[a][k] / rates[b][k] for k in sorted(rates[a]) if k in rates[b]]
    print(json.dumps({"ratio": name, "median": round(statistics.median(per_round), 3), "per_round": [round(x, 3) for x in per_round]}))
ddpg = ("cocrit", "ddpg", None)
if ddpg in rates:
    for variant in ("eager_fused_adam", "eager_foreach_adam"):
        if ("pytorch", "ddpg", variant) in rates:
            ratio(ddpg, ("pytorch", "ddpg", variant), f"cocrit ddpg / pytorch ddpg {variant}")
    for (side, algo, _) in list(rates):
        if side == "cocrit" and algo != "ddpg":
            ratio((side, algo, None), ddpg, f"cocrit {algo} / cocrit ddpg")
PY
