#!/usr/bin/env bash
# The report of finished runs: `deploy/report.sh --out DIR RUN_DIRS_OR_ROOTS...` writes Table I
# (table1.md, table1.csv), the learning, compatibility, overestimation, sensitivity and
# throughput figures (PNG) and an index.html that shows them (deploy/experiments/report.py).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh" >&2
exec "$COCRIT_VENV/bin/python" "$COCRIT_ROOT/deploy/experiments/report.py" "$@"
