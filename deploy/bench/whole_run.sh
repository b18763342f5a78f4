#!/usr/bin/env bash
# Whole-run training throughput beside Stable-Baselines3's, in one command:
#
#   deploy/bench/whole_run.sh [--steps N] [--sb3-steps M] [--rounds R]
#
# Alternates R rounds (default 1) of (a) a cocrit DDPG run on half_cheetah, one actor, one update
# per env step, 1000 warm-up steps, N env steps in all (default 30000), one evaluation of one
# episode at the end, every process of the run on this machine's cores; (b)
# ../shared/anchors/sb3_throughput.py: SB3's DDPG and TD3 with the same settings on PyBullet's
# HalfCheetahBulletEnv-v0, one torch thread, M timed steps after its 1000 warm-up steps (default
# 5000), in the throwaway PyBullet venv (deploy/bench/pybullet_venv.sh). Prints one JSON line per
# side and algorithm, {"side", "algo", "env", "train_env_steps_per_s"} (medians over the rounds;
# ours: env steps from the first update to the last over that time, which at one update per
# env step is the training update rate), then the ratio, the median of the per-round ratios.
set -eo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../setup.sh"
cd "$COCRIT_ROOT"

steps=30000 sb3_steps=5000 rounds=1
while [[ $# -gt 0 ]]; do
    case "$1" in
        --steps) steps="$2"; shift 2 ;;
        --sb3-steps) sb3_steps="$2"; shift 2 ;;
        --rounds) rounds="$2"; shift 2 ;;
        -h|--help) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "whole_run.sh: unknown argument '$1' (allowed: --steps N, --sb3-steps M, --rounds R)" >&2; exit 2 ;;
    esac
done
for v in "$steps" "$sb3_steps" "$rounds"; do
    [[ "$v" =~ ^[1-9][0-9]*$ ]] || { echo "whole_run.sh: '$v' is not a positive whole number" >&2; exit 2; }
done
(( steps > 2000 )) || { echo "whole_run.sh: --steps must exceed the 1000 warm-up steps by at least 1000 (got $steps)" >&2; exit 2; }
anchor="$COCRIT_ROOT/../shared/anchors/sb3_throughput.py"
[[ -f "$anchor" ]] || { echo "whole_run.sh: the SB3 anchor $anchor is missing" >&2; exit 1; }
cargo build --release --quiet --bin cocrit-launch --bin cocrit-learner --bin cocrit-actor
pybullet_python="$(bash deploy/bench/pybullet_venv.sh)"

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for ((round = 1; round <= rounds; round++)); do
    echo "whole_run.sh: round $round of $rounds: cocrit ($steps env steps)" >&2
    target/release/cocrit-launch --env half_cheetah --algo ddpg --actors 1 --steps "$steps" --warmup 1000 \
        --eval-every "$steps" --eval-episodes 1 --seed "$round" --run-dir "$work/run$round" > /dev/null 2> "$work/run$round.stderr" \
        || { echo "whole_run.sh: our run failed; its stderr:" >&2; tail -20 "$work/run$round.stderr" >&2; exit 1; }
    "$COCRIT_VENV/bin/python" - "$work/run$round/summary.json" >> "$work/lines" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
print(json.dumps({"side": "cocrit", "algo": s["algo"], "env": s["env"], "train_env_steps_per_s": round(s["training_updates_per_s"], 1)}))
EOF
    echo "whole_run.sh: round $round of $rounds: Stable-Baselines3 ($sb3_steps timed steps per algorithm)" >&2
    "$pybullet_python" "$anchor" --steps "$sb3_steps" --threads 1 > "$work/sb3.stdout" 2> "$work/sb3.stderr" \
        || { echo "whole_run.sh: the SB3 anchor failed; its stderr:" >&2; tail -20 "$work/sb3.stderr" >&2; exit 1; }
    # PyBullet's C library prints a banner on stdout too: only the JSON lines are the anchor's.
    grep '^{' "$work/sb3.stdout" | "$COCRIT_VENV/bin/python" -c '
import json, sys
for line in sys.stdin:
    r = json.loads(line)
    print(json.dumps({"side": "sb3", "algo": r["algo"], "env": r["env"], "train_env_steps_per_s": r["train_env_steps_per_s"]}))' >> "$work/lines"
done
"$COCRIT_VENV/bin/python" - "$work/lines" "$rounds" <<'EOF'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
rounds = int(sys.argv[2])
keys = []
for r in rows:
    if (r["side"], r["algo"]) not in keys:
        keys.append((r["side"], r["algo"]))
rate = {k: [r["train_env_steps_per_s"] for r in rows if (r["side"], r["algo"]) == k] for k in keys}
for (side, algo), rates in rate.items():
    env = next(r["env"] for r in rows if (r["side"], r["algo"]) == (side, algo))
    print(json.dumps({"side": side, "algo": algo, "env": env, "train_env_steps_per_s": round(statistics.median(rates), 1)}))
ours, theirs = rate[("cocrit", "ddpg")], rate[("sb3", "ddpg")]
per_round = [round(a / b, 2) for a, b in zip(ours, theirs)]
print(json.dumps({"ratio": "cocrit ddpg / sb3 ddpg", "median": round(statistics.median(per_round), 2), "per_round": per_round}))
EOF
