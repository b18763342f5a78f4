#!/usr/bin/env bash
# Cross-play benchmark: every reference policy (tests/fixtures/reference/ENV, trained on PyBullet)
# and any policy of our pipeline run on ours and on PyBullet 3.2.7 from identical initial states,
# as markdown tables of return, length and reward terms with the gaps:
#   deploy/bench/crossplay.sh [--env NAME ...] [--ours ENV=RUN_DIR ...] [--json FILE] > crossplay.md
# Builds cocrit-env, makes the throwaway PyBullet venv (pybullet_venv.sh) and runs crossplay.py.
set -euo pipefail
source "$(dirname "$0")/../setup.sh"
cd "$COCRIT_ROOT"
cargo build --release --quiet -p cocrit-actors --bin cocrit-env
python="$(bash deploy/bench/pybullet_venv.sh)"
PYTHONDONTWRITEBYTECODE=1 exec "$python" deploy/bench/crossplay.py --binary "$COCRIT_ROOT/target/release/cocrit-env" "$@"
