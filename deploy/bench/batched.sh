#!/usr/bin/env bash
# K seeds trained as one pack (one learner process, `deploy/launch.sh --seeds`) against the same K
# runs trained apart (a learner each), scheduled as the grid runner schedules them on this machine
# (`deploy/experiment.sh` with its default --parallel), in one command, side by side:
#
#   deploy/bench/batched.sh [--runs K] [--steps N] [--env NAME] [--algo A] [--rounds R] [--threads T]
#
# Defaults: 4 runs of half_cheetah ddpg-cos, 20000 env steps each (warm-up 2000, an evaluation of 2
# test episodes every N/2 steps, one actor a run; the pack's learner with as many update threads as
# there are cores or runs, the launcher's default for a pack, unless --threads sets its
# `learner.threads`; the runs apart keep their default), 1 round. Each round runs the pack, then the runs
# apart (so a load that drifts affects both), reading every learner process's peak resident memory
# (the kernel's VmHWM) twice a second. Prints one JSON line a round, {"round", "runs", "env", "algo",
# "steps_per_run", "together_s", "separate_s", "together_env_steps_per_s",
# "separate_env_steps_per_s", "ratio", "together_learner_rss_mb", "single_learner_rss_mb",
# "rss_ratio", "pack_threads", "together_updates_per_env_step", "separate_updates_per_env_step"}:
# the env steps/s are all runs' steps over the wall time from the first launch to the last run's
# end; ratio = together / separate; the learner memory is the peak of the pack's one learner and
# the largest peak of a learner apart; the updates per env step are all runs' updates (their
# summary.json) over all their env steps, so that both sides are seen to do the same work. Run
# dirs go to a temporary folder, removed after.
set -eo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../setup.sh"
cd "$COCRIT_ROOT"

runs=4 steps=20000 env=half_cheetah algo=ddpg-cos rounds=1 threads=auto
while [[ $# -gt 0 ]]; do
    case "$1" in
        --runs) runs="$2"; shift 2 ;;
        --steps) steps="$2"; shift 2 ;;
        --env) env="$2"; shift 2 ;;
        --algo) algo="$2"; shift 2 ;;
        --rounds) rounds="$2"; shift 2 ;;
        --threads) threads="$2"; shift 2 ;;
        -h|--help) sed -n '2,21p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "batched.sh: unknown argument '$1' (allowed: --runs K, --steps N, --env NAME, --algo A, --rounds R, --threads T)" >&2; exit 2 ;;
    esac
done
for n in "$runs" "$steps" "$rounds"; do
    [[ "$n" =~ ^[0-9]+$ && "$n" -gt 0 ]] || { echo "batched.sh: --runs, --steps and --rounds take positive integers, not '$n'" >&2; exit 2; }
done
[[ "$runs" -ge 2 ]] || { echo "batched.sh: --runs $runs: a pack has at least 2 runs" >&2; exit 2; }
[[ "$threads" == auto || ( "$threads" =~ ^[0-9]+$ && "$threads" -gt 0 ) ]] || { echo "batched.sh: --threads takes a positive integer, not '$threads'" >&2; exit 2; }

cargo build --release --quiet --bin cocrit-launch --bin cocrit-learner --bin cocrit-actor --bin cocrit-experiment
bin="$COCRIT_ROOT/target/release"
work=$(mktemp -d "${TMPDIR:-/tmp}/cocrit-batched.XXXXXX")
sampler=
cleanup() { [[ -n "$sampler" ]] && kill "$sampler" 2>/dev/null; rm -rf "$work"; }
trap cleanup EXIT

flags=(--env "$env" --algo "$algo" --steps "$steps" --actors 1 --warmup 2000 --eval-every $((steps / 2)) --eval-episodes 2)
pack_flags=()
if [[ "$threads" != auto ]]; then
    printf '[learner]\nthreads = %s\n' "$threads" > "$work/pack.toml"
    pack_flags=(--config "$work/pack.toml")
fi

# The peak resident memory so far (VmHWM, kB) of every learner of this benchmark's runs (their run
# dirs under $work: not another run's on the machine) by pid, into $1, until killed.
sample_learners() {
    local out="$1" pid rss
    while true; do
        for pid in $(pgrep -x cocrit-learner); do
            grep -qaF -- "$work/" "/proc/$pid/cmdline" 2>/dev/null || continue
            rss=$(awk '/^VmHWM:/ {print $2}' "/proc/$pid/status" 2>/dev/null) && [[ -n "$rss" ]] && echo "$pid $rss" >> "$out"
        done
        sleep 0.5
    done
}

# All runs' updates over all their env steps, from the summary.json files under $1.
updates_per_env_step() {
    python3 - "$1" <<'EOF'
import json, pathlib, sys
summaries = [json.loads(p.read_text()) for p in pathlib.Path(sys.argv[1]).rglob("summary.json")]
steps = sum(s["env_steps"] for s in summaries)
print(round(sum(s["updates"] for s in summaries) / steps, 4) if steps else "null")
EOF
}

# The largest peak of one learner process in a sample file, in MB.
peak_mb() { awk '{ if ($2 > peak[$1]) peak[$1] = $2 } END { m = 0; for (p in peak) if (peak[p] > m) m = peak[p]; printf "%.1f", m / 1024 }' "$1"; }

for ((round = 1; round <= rounds; round++)); do
    r="$work/round-$round"
    mkdir -p "$r"
    sample_learners "$r/together.rss" & sampler=$!
    t0=$(date +%s.%N)
    "$bin/cocrit-launch" "${pack_flags[@]}" "${flags[@]}" --seeds "0-$((runs - 1))" --run-dir "$r/together" > "$r/together.log" 2>&1 \
        || { echo "batched.sh: the pack's launch failed; its output:" >&2; tail -20 "$r/together.log" >&2; exit 1; }
    t1=$(date +%s.%N)
    kill "$sampler"; wait "$sampler" 2>/dev/null || true; sampler=

    plan="$r/apart.plan"
    for ((k = 0; k < runs; k++)); do echo "s$k ${flags[*]} --seed $k" >> "$plan"; done
    sample_learners "$r/apart.rss" & sampler=$!
    t2=$(date +%s.%N)
    COCRIT_LAUNCH="$bin/cocrit-launch" "$bin/cocrit-experiment" "$plan" --runs-root "$r/apart-runs" > "$r/apart.log" 2>&1 \
        || { echo "batched.sh: the runs apart failed; the runner's output:" >&2; tail -20 "$r/apart.log" >&2; exit 1; }
    t3=$(date +%s.%N)
    kill "$sampler"; wait "$sampler" 2>/dev/null || true; sampler=

    python3 - "$round" "$runs" "$env" "$algo" "$steps" "$t0" "$t1" "$t2" "$t3" "$(peak_mb "$r/together.rss")" "$(peak_mb "$r/apart.rss")" "$threads" \
        "$(updates_per_env_step "$r/together")" "$(updates_per_env_step "$r/apart-runs")" <<'EOF'
import json, sys
round_, runs, env, algo, steps = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4], int(sys.argv[5])
t0, t1, t2, t3 = map(float, sys.argv[6:10])
together_rss, single_rss = float(sys.argv[10]), float(sys.argv[11])
pack_threads = sys.argv[12] if sys.argv[12] == "auto" else int(sys.argv[12])
together_updates, separate_updates = json.loads(sys.argv[13]), json.loads(sys.argv[14])
together, separate = runs * steps / (t1 - t0), runs * steps / (t3 - t2)
print(json.dumps({"round": round_, "runs": runs, "env": env, "algo": algo, "steps_per_run": steps,
                  "together_s": round(t1 - t0, 1), "separate_s": round(t3 - t2, 1),
                  "together_env_steps_per_s": round(together, 1), "separate_env_steps_per_s": round(separate, 1),
                  "ratio": round(together / separate, 3),
                  "together_learner_rss_mb": together_rss, "single_learner_rss_mb": single_rss,
                  "rss_ratio": round(together_rss / single_rss, 3) if single_rss > 0 else None,
                  "pack_threads": pack_threads, "together_updates_per_env_step": together_updates,
                  "separate_updates_per_env_step": separate_updates}))
EOF
done
