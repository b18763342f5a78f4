#!/usr/bin/env bash
# Makes (once) the throwaway venv that PyBullet's side of the benchmarks runs in and prints its
# python. It lives outside the repo (${COCRIT_PYBULLET_VENV:-$TMPDIR/cocrit-pybullet-venv}) and is
# never a build or test dependency: only deploy/env.sh bench --with-pybullet, deploy/bench/fidelity.sh
# and deploy/bench/reference_policies.sh use it. It holds pybullet==3.2.7 gym==0.26.2 numpy==1.26.4,
# and for the reference policies and the whole-run comparison Stable-Baselines3 (--no-deps, so it
# pulls no second torch) with gymnasium, cloudpickle, pandas, safetensors and
# pybullet-envs-gymnasium (PyBullet's envs registered with Gymnasium); torch comes from the project's own .venv
# (deploy/setup.sh) through a .pth file. Progress goes to stderr, the interpreter's path to stdout.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../setup.sh" >&2
venv="${COCRIT_PYBULLET_VENV:-${TMPDIR:-/tmp}/cocrit-pybullet-venv}"
pip_quiet=(--quiet --disable-pip-version-check)

# The venv must run the project venv's Python version, or its torch cannot be imported.
if [[ ! -x "$venv/bin/python" ]]; then
    echo "pybullet_venv: making $venv" >&2
    "$COCRIT_VENV/bin/python" -m venv "$venv"
fi
if ! "$venv/bin/python" -c "import pybullet, gym, numpy; assert gym.__version__ == '0.26.2'" 2>/dev/null; then
    echo "pybullet_venv: installing pybullet==3.2.7 gym==0.26.2 numpy==1.26.4 into $venv" >&2
    "$venv/bin/python" -m pip install "${pip_quiet[@]}" pybullet==3.2.7 gym==0.26.2 numpy==1.26.4 >&2
fi

torch_site="$("$COCRIT_VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
venv_site="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
if [[ "$(cat "$venv_site/cocrit_torch.pth" 2>/dev/null)" != "$torch_site" ]]; then
    echo "pybullet_venv: pointing $venv at the torch of $COCRIT_VENV" >&2
    echo "$torch_site" > "$venv_site/cocrit_torch.pth"
fi
if ! "$venv/bin/python" -c "import stable_baselines3, gymnasium, cloudpickle, pandas, safetensors, torch" 2>/dev/null; then
    echo "pybullet_venv: installing stable-baselines3==2.9.2 (no deps), gymnasium, cloudpickle, pandas, safetensors into $venv" >&2
    "$venv/bin/python" -m pip install "${pip_quiet[@]}" --no-deps stable-baselines3==2.9.2 >&2
    # numpy pinned again so that no dependency moves it.
    "$venv/bin/python" -m pip install "${pip_quiet[@]}" numpy==1.26.4 gymnasium==1.4.0 cloudpickle==3.1.3 pandas==3.0.6 \
        safetensors==0.8.0 >&2
fi
if ! "$venv/bin/python" -c "import pybullet_envs_gymnasium" 2>/dev/null; then
    echo "pybullet_venv: installing pybullet-envs-gymnasium==0.6.0 (no deps) into $venv" >&2
    "$venv/bin/python" -m pip install "${pip_quiet[@]}" --no-deps pybullet-envs-gymnasium==0.6.0 >&2
fi
echo "$venv/bin/python"
