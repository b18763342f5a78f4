#!/usr/bin/env bash
# What Slurm costs a grid: the same 4-cell grid (swing-up, ddpg and td3, seeds 0-1, 2000 env
# steps a cell, one actor) through `deploy/experiment.sh --backend local --parallel 1` and
# `--backend slurm` on a one-node local cluster (deploy/slurm/local-cluster.sh; its node has this
# machine's cores and a cell asks for two, so both run one cell at a time), REPS times each,
# alternated, side by side. Prints per repetition the grid's wall time on each backend and the
# seconds from the command's start to the first task running on Slurm; then the medians and the
# overhead per cell, (slurm - local) / 4.
#   deploy/bench/slurm_overhead.sh [REPS]      (default 3; needs root for the local cluster)
set -euo pipefail
reps="${1:-3}"
[[ "$reps" =~ ^[1-9][0-9]*$ ]] || { echo "slurm_overhead.sh: REPS must be a positive whole number, not '$reps'" >&2; exit 2; }
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
source "$root/deploy/setup.sh" >&2
(cd "$root" && cargo build --release --quiet --bins >&2)
work="$(mktemp -d /tmp/cocrit-slurm-bench.XXXXXX)"
cluster="$work/cluster"
bash "$root/deploy/slurm/local-cluster.sh" start "$cluster" >&2
trap 'bash "$root/deploy/slurm/local-cluster.sh" stop "$cluster" >&2; rm -rf "$work"' EXIT
export SLURM_CONF="$cluster/slurm.conf"
cat > "$work/bench4.toml" <<'EOF'
name = "bench4"
envs = ["inverted_pendulum_swingup"]
algos = ["ddpg", "td3"]
seeds = [0, 1]
[config.run]
steps = 2000
warmup = 500
eval_every = 1000
eval_episodes = 1
actors = 1
EOF
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { print b - a }'; }
runner="$root/target/release/cocrit-experiment"
printf "rep  local_s  slurm_s  first_task_running_s\n"
locals=() slurms=() firsts=()
for rep in $(seq "$reps"); do
    t0=$(now)
    "$runner" "$work/bench4.toml" --runs-root "$work/local-$rep" --parallel 1 2> "$work/local-$rep.log"
    local_s=$(since "$t0")
    t0=$(now)
    "$runner" "$work/bench4.toml" --backend slurm --runs-root "$work/slurm-$rep" 2> "$work/slurm-$rep.log" &
    pid=$!
    until squeue --noheader --states=RUNNING --name=cocrit-bench4 | grep -q .; do sleep 0.02; done
    first_s=$(since "$t0")
    wait "$pid"
    slurm_s=$(since "$t0")
    printf "%3d  %7.1f  %7.1f  %5.2f\n" "$rep" "$local_s" "$slurm_s" "$first_s"
    locals+=("$local_s") slurms+=("$slurm_s") firsts+=("$first_s")
done
median() { printf '%s\n' "$@" | sort -g | awk '{ v[NR] = $1 } END { print (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2 }'; }
ml=$(median "${locals[@]}") ms=$(median "${slurms[@]}") mf=$(median "${firsts[@]}")
printf "median: local %.1f s, slurm %.1f s, first task running after %.2f s; overhead per cell %.1f s\n" "$ml" "$ms" "$mf" "$(awk -v s="$ms" -v l="$ml" 'BEGIN { print (s - l) / 4 }')"
