#!/usr/bin/env bash
# Set-up shared by every entry point: makes sure the project's virtual environment holds
# torch==2.13.0 (libtorch for tch) and exports what the build needs. Source it:
#   source deploy/setup.sh
# It installs only what is missing, so a second call costs a second.
set -euo pipefail
COCRIT_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
COCRIT_VENV="$COCRIT_ROOT/.venv"
TORCH_VERSION="2.13.0"

if ! "$COCRIT_VENV/bin/python" -c "import torch, sys; sys.exit(torch.__version__.split('+')[0] != '$TORCH_VERSION')" 2>/dev/null; then
    echo "setup: installing torch==$TORCH_VERSION into $COCRIT_VENV (about 70 s, 4.7 GB)" >&2
    python3 -m venv "$COCRIT_VENV"
    "$COCRIT_VENV/bin/pip" install --quiet --disable-pip-version-check "torch==$TORCH_VERSION"
fi

export PATH="$COCRIT_VENV/bin:$PATH"
export LIBTORCH_USE_PYTORCH=1
export COCRIT_ROOT
set +euo pipefail
