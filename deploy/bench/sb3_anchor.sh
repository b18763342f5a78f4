#!/usr/bin/env bash
# The off-policy table's level anchor: stock Stable-Baselines3 TD3 or SAC with our settings on
# PyBullet's own env (deploy/bench/sb3_anchor.py, `--help`), in the throwaway PyBullet venv
# (pybullet_venv.sh makes it once). Writes a run dir's evals.csv and summary.json.
#   deploy/bench/sb3_anchor.sh --algo sac --steps 100000 --seed 0 --out runs/sb3-sac-cheetah-s0
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
python="$(bash "$here/pybullet_venv.sh")"
PYTHONDONTWRITEBYTECODE=1 exec "$python" "$here/sb3_anchor.py" "$@"
