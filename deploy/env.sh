#!/usr/bin/env bash
# The environment commands: `deploy/env.sh list | rollout | render | bench | replay | act` (`--help` on each).
# Builds the `cocrit-env` binary (release) when needed and runs it. `bench --with-pybullet`
# first makes a throwaway venv with PyBullet 3.2.7 (deploy/bench/pybullet_venv.sh); PyBullet is
# never a build or test dependency.
set -euo pipefail
source "$(dirname "$0")/setup.sh"
cd "$COCRIT_ROOT"
cargo build --release --quiet -p cocrit-actors --bin cocrit-env
if [[ "${1:-}" == "bench" ]] && [[ " $* " == *" --with-pybullet "* ]]; then
    COCRIT_PYBULLET_PYTHON="$(bash deploy/bench/pybullet_venv.sh)"
    export COCRIT_PYBULLET_PYTHON
fi
exec "$COCRIT_ROOT/target/release/cocrit-env" "$@"
