#!/usr/bin/env bash
# Builds the Python package cocrit_envs (the cocrit envs as Gymnasium environments) into a wheel
# in target/wheels with maturin and installs it into the project's .venv. Installs maturin,
# gymnasium and numpy into .venv first if they are missing. When nothing changed it costs a few
# seconds: the wheel is built reproducibly (fixed timestamps), and installed only when its
# checksum differs from the installed one's. deploy/setup.sh runs it; it also runs on its own.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
venv="$root/.venv"
python="$venv/bin/python"
pip_quiet=(--quiet --disable-pip-version-check)
stamp="$venv/cocrit_envs.wheel.sha256"

if [[ ! -x "$python" ]]; then
    echo "envs/python/build.sh: no $python; source deploy/setup.sh first, it makes the venv" >&2
    exit 1
fi
if ! "$python" -c "import maturin, gymnasium, numpy; assert int(gymnasium.__version__.split('.')[0]) >= 1" 2>/dev/null; then
    echo "envs/python/build.sh: installing maturin, gymnasium>=1.1 and numpy into $venv" >&2
    "$python" -m pip install "${pip_quiet[@]}" "maturin>=1.9.4,<2" "gymnasium>=1.1,<2" numpy
fi

# PyO3's build settings: the abi3 (CPython 3.10+) config, and no libpython linked. deploy/setup.sh
# exports the same two for every cargo build, so that cargo and maturin never rebuild PyO3 after
# each other. The config file holds key=value lines only (PyO3 reads no comments).
export PYO3_CONFIG_FILE="${PYO3_CONFIG_FILE:-$root/envs/python/pyo3-build-config.txt}"
export PYO3_BUILD_EXTENSION_MODULE=1
# Fixed timestamps make the wheel reproducible, so that its checksum says whether it changed.
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
if ! SOURCE_DATE_EPOCH=315532800 "$venv/bin/maturin" build --release \
    --manifest-path "$root/envs/python/Cargo.toml" --out "$root/target/wheels" --interpreter "$python" >"$log" 2>&1; then
    cat "$log" >&2
    echo "envs/python/build.sh: maturin build failed (output above)" >&2
    exit 1
fi
wheel="$(sed -n 's/^.*Built wheel.* to \(.*\.whl\)$/\1/p' "$log" | tail -n 1)"
if [[ -z "$wheel" || ! -f "$wheel" ]]; then
    cat "$log" >&2
    echo "envs/python/build.sh: maturin reported no wheel (output above)" >&2
    exit 1
fi

checksum="$(sha256sum "$wheel" | cut -d ' ' -f 1)"
if [[ "$(cat "$stamp" 2>/dev/null)" != "$checksum" ]] || ! "$python" -c "import cocrit_envs" 2>/dev/null; then
    echo "envs/python/build.sh: installing $(basename "$wheel") into $venv" >&2
    "$python" -m pip install "${pip_quiet[@]}" --force-reinstall --no-deps "$wheel"
    echo "$checksum" > "$stamp"
fi
