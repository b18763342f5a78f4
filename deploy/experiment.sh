#!/usr/bin/env bash
# Runs every cell of a grid file (deploy/grids/) or plan file (deploy/experiments/plans/) as a
# whole distributed run, on this machine several at a time or on a Slurm cluster (--backend slurm),
# resumable: `deploy/experiment.sh GRID.toml [--budget STEPS] [--runs-root DIR] [--parallel N]`
# (`--help` for the rest; paths are the caller's). Builds the release binaries first.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh" >&2
(cd "$COCRIT_ROOT" && cargo build --release --quiet --bins >&2)
exec "$COCRIT_ROOT/target/release/cocrit-experiment" "$@"
