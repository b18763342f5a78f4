#!/usr/bin/env bash
# Runs one (env, algo) for several seeds, one after another, and prints a table of each
# seed's best and final mean test return and throughput from its summary.json.
#   deploy/experiments/seeds.sh --env inverted_pendulum_swingup --algo ddpg --steps 150000 \
#       --seeds "0 1 2" --out runs/bench-swingup-ddpg [-- extra launch.sh flags]
# COCRIT_LAUNCH=path/to/cocrit-launch runs frozen binaries instead of deploy/launch.sh (which
# rebuilds from the working tree before every seed).
set -eo pipefail
env=inverted_pendulum_swingup; algo=ddpg; steps=150000; seeds="0 1 2"; out=""
while [ $# -gt 0 ]; do
    case "$1" in
        --env) env="$2"; shift 2 ;;
        --algo) algo="$2"; shift 2 ;;
        --steps) steps="$2"; shift 2 ;;
        --seeds) seeds="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        --) shift; break ;;
        *) echo "unknown flag $1 (flags: --env --algo --steps --seeds --out, then -- launch.sh flags)" >&2; exit 2 ;;
    esac
done
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
out="${out:-$root/runs/seeds-$env-$algo-$(date +%Y%m%d-%H%M%S)}"
mkdir -p "$out"
for seed in $seeds; do
    "${COCRIT_LAUNCH:-$root/deploy/launch.sh}" --env "$env" --algo "$algo" --steps "$steps" --seed "$seed" --run-dir "$out/seed-$seed" "$@" \
        2> "$out/seed-$seed.stderr"
done
python3 - "$out" $seeds <<'PY'
import json, sys
out, seeds = sys.argv[1], sys.argv[2:]
print("| seed | env steps | best mean test return | final mean test return | env steps/s | updates/s | mean policy lag | wall s |")
print("|---|---|---|---|---|---|---|---|")
for s in seeds:
    j = json.load(open(f"{out}/seed-{s}/summary.json"))
    print(f"| {s} | {j['env_steps']} | {j['best_mean_test_return']:.1f} | {j['final_mean_test_return']:.1f} | "
          f"{j['env_steps_per_s']:.0f} | {j['updates_per_s']:.0f} | {j['mean_policy_lag']:.1f} | {j['wall_s']:.0f} |")
PY
