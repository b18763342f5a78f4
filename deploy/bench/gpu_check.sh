#!/usr/bin/env bash
# For a machine with a GPU: what the learner does with it, in one command (under 10 minutes).
#
#   deploy/bench/gpu_check.sh [--env NAME] [--rounds R] [--run-steps N] [--out DIR]
#
# Prints one JSON line per measurement:
# - {"measurement": "updates", "device": "cuda", "runs": K, ...} for K = 1, 8 and 32 runs of
#   DDPG and DDPG-COS on the env (default half_cheetah): run-updates/s of the K runs updated as
#   one pack (one batched update) and of the same K runs updated one after another, and their
#   ratio (`cocrit-bench-updates --runs K --device cuda`, medians of R rounds, default 3);
# - the same with "device": "cpu" on one core (core 0, one thread), the side-by-side reference;
# - {"measurement": "run", "device": "cuda", ...}: a DDPG-COS swing-up run of N env steps
#   (default 20000, one actor) with learner.device = cuda: its summary's env steps/s, updates/s
#   and best test return; its run dir is DIR/gpu-swingup (default a temporary dir).
# Without a CUDA device it says so in one line and exits 3, having measured nothing.
set -eo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../setup.sh"
cd "$COCRIT_ROOT"

env=half_cheetah rounds=3 run_steps=20000 out=""
while [[ $# -gt 0 ]]; do
    case "$1" in
        --env) env="$2"; shift 2 ;;
        --rounds) rounds="$2"; shift 2 ;;
        --run-steps) run_steps="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        -h|--help) sed -n '2,18p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "gpu_check.sh: unknown argument '$1' (allowed: --env NAME, --rounds R, --run-steps N, --out DIR)" >&2; exit 2 ;;
    esac
done
if ! "$COCRIT_VENV/bin/python" -c 'import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)' 2>/dev/null; then
    echo '{"measurement": "none", "skipped": "no CUDA device here (torch.cuda.is_available() is false): run this on a machine with a GPU"}'
    exit 3
fi
cargo build --release --quiet --bins

updates() {
    local device="$1" runs="$2" per_round="$3"
    shift 3
    "$@" target/release/cocrit-bench-updates --env "$env" --device "$device" --runs "$runs" --rounds "$rounds" --updates "$per_round" --threads 1 --algo ddpg --algo ddpg-cos \
        | sed "s/^{/{\"measurement\": \"updates\", /"
}
for runs in 1 8 32; do
    updates cuda "$runs" $((2000 * runs))
done
for runs in 1 8 32; do
    updates cpu "$runs" $((100 * runs)) taskset -c 0
done

dir="${out:-$(mktemp -d)}"
mkdir -p "$dir"
run_dir="$dir/gpu-swingup"
rm -rf "$run_dir"
target/release/cocrit-launch --run-dir "$run_dir" --env inverted_pendulum_swingup --algo ddpg-cos --actors 1 --steps "$run_steps" --device cuda \
    >"$dir/gpu-swingup.log" 2>&1 || { echo "gpu_check.sh: the GPU run failed; its log: $dir/gpu-swingup.log" >&2; exit 1; }
"$COCRIT_VENV/bin/python" - "$run_dir/summary.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
print(json.dumps({"measurement": "run", "device": "cuda", "env": s["env"], "algo": s["algo"], "env_steps": s["env_steps"],
                  "env_steps_per_s": round(s["env_steps_per_s"], 1), "updates_per_s": round(s["updates_per_s"], 1),
                  "best_mean_test_return": round(s["best_mean_test_return"], 1), "completed": s.get("completed")}))
PY
