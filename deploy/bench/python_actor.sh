#!/usr/bin/env bash
# The Python actors' speed beside the Rust actor's, in one command:
#
#   deploy/bench/python_actor.sh [--steps N] [--whole-steps M] [--rounds R]
#
# Actor-bound runs (one actor, `learner.updates_per_step` = 0.01 so that the learner never holds
# the actor back, N env steps, default 40000) on the swing-up three ways: (a) the Rust actor on
# inverted_pendulum_swingup; (b) a Python actor on the same rapier env through cocrit_envs
# (--gym-env cocrit/InvertedPendulumSwingup-v0, when envs/python is installed in .venv);
# (c) a Python actor on PyBullet's InvertedPendulumSwingupBulletEnv-v0 (the throwaway PyBullet
# venv, deploy/bench/pybullet_venv.sh). Then whole runs (DDPG, one update per env step, M env
# steps, default 15000) on HalfCheetah: ours in Rust and PyBullet's HalfCheetahBulletEnv-v0
# through the Python actor. Each run's figure is its env steps per second between its first
# and its last train.csv row (start-up left out); one JSON line per case with the median over
# the R rounds (default 1), the rounds alternating the cases.
set -eo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../setup.sh"
cd "$COCRIT_ROOT"

steps=40000 whole_steps=15000 rounds=1
while [[ $# -gt 0 ]]; do
    case "$1" in
        --steps) steps="$2"; shift 2 ;;
        --whole-steps) whole_steps="$2"; shift 2 ;;
        --rounds) rounds="$2"; shift 2 ;;
        -h|--help) sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "python_actor.sh: unknown argument '$1' (allowed: --steps N, --whole-steps M, --rounds R)" >&2; exit 2 ;;
    esac
done
for v in "$steps" "$whole_steps" "$rounds"; do
    [[ "$v" =~ ^[1-9][0-9]*$ ]] || { echo "python_actor.sh: '$v' is not a positive whole number" >&2; exit 2; }
done
(( steps > 5000 && whole_steps > 5000 )) || { echo "python_actor.sh: --steps and --whole-steps must exceed 5000 (the log rows are 1000 steps apart)" >&2; exit 2; }
cargo build --release --quiet --bin cocrit-launch --bin cocrit-learner --bin cocrit-actor
pybullet_python="$(bash deploy/bench/pybullet_venv.sh)"

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
printf '[learner]\nupdates_per_step = 0.01\nlog_every = 1000\n' > "$work/actor_bound.toml"
printf '[learner]\nlog_every = 1000\n' > "$work/whole.toml"
cases=("rust-actor swingup" "python-actor cocrit-swingup" "python-actor pybullet-swingup" "rust-actor half_cheetah-whole" "python-actor pybullet-half_cheetah-whole")
python_ours=""
if "$COCRIT_VENV/bin/python" -c "import cocrit_envs" 2>/dev/null; then python_ours="$COCRIT_VENV/bin/python"; fi

run_case() {  # NAME RUN_DIR -> appends a JSON line, or says why it was skipped
    local name="$1" dir="$2" interpreter="" flags=()
    case "$name" in
        "rust-actor swingup") flags=(--env inverted_pendulum_swingup --config "$work/actor_bound.toml" --steps "$steps") ;;
        "python-actor cocrit-swingup")
            [[ -n "$python_ours" ]] || { echo "python_actor.sh: cocrit_envs is not installed in .venv: skipping $name" >&2; return 0; }
            interpreter="$python_ours"
            flags=(--gym-env cocrit/InvertedPendulumSwingup-v0 --gym-module cocrit_envs --config "$work/actor_bound.toml" --steps "$steps") ;;
        "python-actor pybullet-swingup")
            interpreter="$pybullet_python"
            flags=(--gym-env InvertedPendulumSwingupBulletEnv-v0 --gym-module pybullet_envs_gymnasium --config "$work/actor_bound.toml" --steps "$steps") ;;
        "rust-actor half_cheetah-whole") flags=(--env half_cheetah --algo ddpg --config "$work/whole.toml" --steps "$whole_steps") ;;
        "python-actor pybullet-half_cheetah-whole")
            interpreter="$pybullet_python"
            flags=(--gym-env HalfCheetahBulletEnv-v0 --gym-module pybullet_envs_gymnasium --algo ddpg --config "$work/whole.toml" --steps "$whole_steps") ;;
    esac
    echo "python_actor.sh: $name" >&2
    COCRIT_PYTHON="${interpreter:-python3}" PYTHONPATH="$COCRIT_ROOT/actors/python" target/release/cocrit-launch "${flags[@]}" \
        --actors 1 --warmup 1000 --eval-every 1000000 --eval-episodes 1 --run-dir "$dir" > /dev/null 2> "$dir.stderr" \
        || { echo "python_actor.sh: $name failed; its stderr:" >&2; tail -20 "$dir.stderr" >&2; exit 1; }
    "$COCRIT_VENV/bin/python" - "$dir/train.csv" "$name" >> "$work/lines" <<'EOF'
import csv, json, sys
rows = list(csv.DictReader(open(sys.argv[1])))
first, last = rows[0], rows[-1]
rate = (int(last["env_steps"]) - int(first["env_steps"])) / (float(last["wall_s"]) - float(first["wall_s"]))
side, case = sys.argv[2].split(" ")
print(json.dumps({"actor": side, "case": case, "env_steps_per_s": rate}))
EOF
}

for ((round = 1; round <= rounds; round++)); do
    for i in "${!cases[@]}"; do
        run_case "${cases[$i]}" "$work/r$round-$i"
    done
done
"$COCRIT_VENV/bin/python" - "$work/lines" <<'EOF'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
keys = list(dict.fromkeys((r["actor"], r["case"]) for r in rows))
for actor, case in keys:
    rates = [r["env_steps_per_s"] for r in rows if (r["actor"], r["case"]) == (actor, case)]
    print(json.dumps({"actor": actor, "case": case, "env_steps_per_s": round(statistics.median(rates), 1), "rounds": [round(x, 1) for x in rates]}))
EOF
