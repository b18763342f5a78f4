#!/usr/bin/env bash
# Set-up shared by every entry point. Source it: `source deploy/setup.sh`.
# Makes sure the project's virtual environment (.venv, git-ignored) holds torch==2.13.0, the
# libtorch that tch links, and the Python actors' packages, and exports what the build needs
# (that python first on PATH, LIBTORCH_USE_PYTORCH=1). Installs only what is missing: a second call costs a second.
COCRIT_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
COCRIT_VENV="$COCRIT_ROOT/.venv"
COCRIT_TORCH_VERSION="2.13.0"
export COCRIT_ROOT

# One set-up at a time per checkout: two launches, seeds started in parallel terminals or a
# grid's cells would otherwise install into the same .venv and build the same wheel at once. The
# second waits for the first (and says so); the lock goes with the first's shell or at the end.
cocrit_setup_steps() {
    if ! "$COCRIT_VENV/bin/python" -c "import sys, torch; sys.exit(torch.__version__.split('+')[0] != '$COCRIT_TORCH_VERSION')" 2>/dev/null; then
        echo "setup: installing torch==$COCRIT_TORCH_VERSION into $COCRIT_VENV (about 70 s, 4.7 GB)" >&2
        python3 -m venv "$COCRIT_VENV" || return 1
        "$COCRIT_VENV/bin/pip" install --quiet --disable-pip-version-check "torch==$COCRIT_TORCH_VERSION" \
            || return 1
    fi

    # The Python actors' packages (deploy/launch.sh --gym-env), matplotlib for the report's figures
    # (deploy/report.sh), TensorBoard to watch runs (`.venv/bin/tensorboard --logdir runs`; the
    # tests read the runs' event files with its reader), and cocrit_pyactor itself on the venv's
    # path (a .pth file naming actors/python).
    COCRIT_PY_PACKAGES="numpy==2.4.6 gymnasium==1.4.0 iceoryx2==0.10.0 matplotlib==3.11.2 tensorboard==2.22.0"
    if ! "$COCRIT_VENV/bin/python" -c "import numpy, gymnasium, iceoryx2, matplotlib, tensorboard, cocrit_pyactor" 2>/dev/null; then
        echo "setup: installing $COCRIT_PY_PACKAGES into $COCRIT_VENV" >&2
        "$COCRIT_VENV/bin/pip" install --quiet --disable-pip-version-check $COCRIT_PY_PACKAGES \
            || return 1
        "$COCRIT_VENV/bin/python" -c "import site, sys; open(site.getsitepackages()[0] + '/cocrit_pyactor.pth', 'w').write(sys.argv[1] + '\n')" \
            "$COCRIT_ROOT/actors/python" || return 1
    fi

    export PATH="$COCRIT_VENV/bin:$PATH"
    export LIBTORCH_USE_PYTORCH=1
    # The cocrit envs as a Gymnasium package (envs/python, built by maturin into .venv). PyO3's build
    # settings are the same for cargo and maturin, so that neither rebuilds PyO3 after the other.
    export PYO3_CONFIG_FILE="$COCRIT_ROOT/envs/python/pyo3-build-config.txt" PYO3_BUILD_EXTENSION_MODULE=1
    bash "$COCRIT_ROOT/envs/python/build.sh" || return 1
}
COCRIT_SETUP_LOCK="$COCRIT_ROOT/.setup.lock"
exec {cocrit_setup_fd}>>"$COCRIT_SETUP_LOCK"
if ! flock -n "$cocrit_setup_fd"; then
    echo "setup: another set-up of $COCRIT_ROOT holds $COCRIT_SETUP_LOCK; waiting for it to finish" >&2
    flock "$cocrit_setup_fd"
fi
cocrit_setup_steps
cocrit_setup_status=$?
flock -u "$cocrit_setup_fd"
exec {cocrit_setup_fd}>&-
unset -f cocrit_setup_steps
[ "$cocrit_setup_status" -eq 0 ] || return "$cocrit_setup_status" 2>/dev/null || exit "$cocrit_setup_status"
