#!/usr/bin/env bash
# Runs actors on this host for a run whose learner is on another (started there with
# `deploy/launch.sh ... --listen tls/0.0.0.0:7447 --certs DIR`): joins it over Zenoh, learns
# the env and config from the learner's host, runs N actors here and stops when the run ends.
# Builds what is missing first.
#
#   deploy/actors.sh --connect ENDPOINT --run NAME [--actors N|auto] [--host NAME]
#                    (--certs DIR | --insecure) [--run-dir DIR]
#
# ENDPOINT: the learner's host's, e.g. tls/10.0.0.1:7447. NAME: the run's name, printed by the
# launcher at its start (its run dir's last path component). --actors auto (the default): one
# per core. --host: this host's name in the run, the name its certificate DIR/NAME.pem was
# made for (deploy/certs.sh --host NAME; default: the hostname). --run-dir: this host's part
# of the run (config, logs, counts in gateway.json; default runs/remote-NAME-HOST).
set -eo pipefail
args=() actors=auto run="" host="" run_dir=""
while [[ $# -gt 0 ]]; do
    case "$1" in
        --actors) actors="$2"; shift 2 ;;
        --run) run="$2"; args+=(--run "$2"); shift 2 ;;
        --host) host="$2"; args+=(--host "$2"); shift 2 ;;
        --run-dir) run_dir="$2"; shift 2 ;;
        --connect|--certs) args+=("$1" "$2"); shift 2 ;;
        --insecure) args+=(--insecure); shift ;;
        -h|--help) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "actors.sh: unknown argument '$1' (allowed: --connect ENDPOINT, --run NAME, --actors N|auto, --host NAME, --certs DIR, --insecure, --run-dir DIR)" >&2; exit 2 ;;
    esac
done
if [[ "$actors" == auto ]]; then
    actors=$(nproc)
fi
[[ "$actors" =~ ^[1-9][0-9]*$ ]] || { echo "actors.sh: --actors '$actors' is not 'auto' or a positive whole number" >&2; exit 2; }
[[ -n "$run" ]] || { echo "actors.sh: --run NAME is required (the launcher prints it at the run's start)" >&2; exit 2; }
[[ -n "$run_dir" ]] || run_dir="runs/remote-$run-${host:-$(cat /proc/sys/kernel/hostname)}"
# The set-up (and its first-time installs) only once the flags are known to be good.
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$COCRIT_ROOT"
cargo build --release --quiet --bin cocrit-gateway --bin cocrit-actor
exec "$COCRIT_ROOT/target/release/cocrit-gateway" join --actors "$actors" --run-dir "$run_dir" "${args[@]}"
