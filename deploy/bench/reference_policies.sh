#!/usr/bin/env bash
# Reference policies on PyBullet (train | evaluate | record-trajectory; `--help` on each): runs
# deploy/bench/reference_policies.py with the python of the throwaway PyBullet venv
# (pybullet_venv.sh makes it once). PyBullet prints `argv[0]=` and `current_dir=` lines when it
# connects; the script sends them to stderr, so stdout holds only its JSON.
#   deploy/bench/reference_policies.sh train --env hopper --steps 100000 --seed 0 --out runs/ref-hopper
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
python="$(bash "$here/pybullet_venv.sh")"
PYTHONDONTWRITEBYTECODE=1 exec "$python" "$here/reference_policies.py" "$@"
