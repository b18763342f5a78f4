#!/usr/bin/env bash
# Makes (once) the throwaway venv that PyBullet's side of the benchmarks runs in and prints its
# python. It lives outside the repo (${COCRIT_PYBULLET_VENV:-$TMPDIR/cocrit-pybullet-venv}) and is
# never a build or test dependency: only deploy/env.sh bench --with-pybullet and
# deploy/bench/fidelity.sh use it. Progress goes to stderr, the interpreter's path to stdout.
set -euo pipefail
venv="${COCRIT_PYBULLET_VENV:-${TMPDIR:-/tmp}/cocrit-pybullet-venv}"
if ! "$venv/bin/python" -c "import pybullet, gym, numpy; assert gym.__version__ == '0.26.2'" 2>/dev/null; then
    echo "pybullet_venv: installing pybullet==3.2.7 gym==0.26.2 numpy==1.26.4 into $venv" >&2
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check pybullet==3.2.7 gym==0.26.2 numpy==1.26.4 >&2
fi
echo "$venv/bin/python"
