#!/usr/bin/env bash
# Ours beside PyBullet 3.2.7 on random actions, as markdown tables per env on stdout:
#   deploy/bench/fidelity.sh [--steps 3000] [--env NAME ...] > report.md
# Builds cocrit-env, makes the throwaway PyBullet venv (pybullet_venv.sh) and runs fidelity.py.
set -euo pipefail
source "$(dirname "$0")/../setup.sh"
cd "$COCRIT_ROOT"
cargo build --release --quiet -p cocrit-actors --bin cocrit-env
python="$(bash deploy/bench/pybullet_venv.sh)"
# PyBullet prints `argv[0]=` and `current_dir=` lines on stdout; keep only the report.
PYTHONDONTWRITEBYTECODE=1 "$python" deploy/bench/fidelity.py --binary "$COCRIT_ROOT/target/release/cocrit-env" "$@" \
    | grep -v -e '^argv\[0\]=' -e '^current_dir='
