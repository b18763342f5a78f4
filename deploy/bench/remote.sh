#!/usr/bin/env bash
# Actors on another host, measured on this machine with network namespaces as hosts (needs
# root and `ip`): a learner host and one remote host joined by a veth link, TLS with client
# certificates (deploy/certs.sh), in one command:
#
#   deploy/bench/remote.sh [--env NAME] [--steps N] [--delivery-steps M] [--remote-actors N]
#
# Three runs of DDPG (default env inverted_pendulum_swingup, N = 20000 env steps, 2000 warm-up,
# one local actor; the remote host runs --remote-actors actors, default 1):
#   local         no remote host: the run's env steps/s
#   local+remote  the same with the remote host: env steps/s, the remote share, and the weights'
#                 latency from the learner host's gateway to the remote one (median, p99)
#   delivery      as local+remote, M env steps (default 200000), with learner.updates_per_step
#                 0.02, so that the learner takes rows as fast as they arrive: rows/s the remote
#                 host delivers beside the local actor's (what the link and the gateways carry
#                 when the learner is not the limit); the remote host's rate is over the time
#                 since it joined, the local actor's over the whole run
# Prints one JSON line per run. The machine's 2 cores run everything: read the figures as ratios.
set -eo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../setup.sh"
cd "$COCRIT_ROOT"
env=inverted_pendulum_swingup steps=20000 delivery_steps=200000 remote_actors=1
while [[ $# -gt 0 ]]; do
    case "$1" in
        --env) env="$2"; shift 2 ;;
        --steps) steps="$2"; shift 2 ;;
        --delivery-steps) delivery_steps="$2"; shift 2 ;;
        --remote-actors) remote_actors="$2"; shift 2 ;;
        -h|--help) sed -n '2,19p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "remote.sh: unknown argument '$1' (allowed: --env NAME, --steps N, --delivery-steps M, --remote-actors N)" >&2; exit 2 ;;
    esac
done
for v in "$steps" "$delivery_steps" "$remote_actors"; do
    [[ "$v" =~ ^[1-9][0-9]*$ ]] || { echo "remote.sh: '$v' is not a positive whole number" >&2; exit 2; }
done
cargo build --release --quiet --bins
bin="$COCRIT_ROOT/target/release"
tag=$$ work=$(mktemp -d)
l="ccb${tag}l" r="ccb${tag}r"
cleanup() { ip netns del "$l" 2>/dev/null || true; ip netns del "$r" 2>/dev/null || true; rm -rf "$work"; }
trap cleanup EXIT
ip netns add "$l" && ip netns add "$r" || { echo "remote.sh: cannot make network namespaces (root and ip are needed)" >&2; exit 1; }
ip -n "$l" link set lo up; ip -n "$r" link set lo up
ip link add "ccb${tag}a" netns "$l" type veth peer name "ccb${tag}b" netns "$r"
ip -n "$l" addr add 10.232.1.1/24 dev "ccb${tag}a"; ip -n "$r" addr add 10.232.1.2/24 dev "ccb${tag}b"
ip -n "$l" link set "ccb${tag}a" up; ip -n "$r" link set "ccb${tag}b" up
bash deploy/certs.sh --out "$work/certs" --learner 10.232.1.1 --host remote >/dev/null
printf '[learner]\nupdates_per_step = 0.02\n' > "$work/delivery.toml"

# run NAME WITH_REMOTE STEPS [launch flags...]
run() {
    local name="$1" with_remote="$2" steps="$3"; shift 3
    local dir="$work/$name"
    local listen=()
    [[ "$with_remote" == yes ]] && listen=(--listen tls/0.0.0.0:7447 --certs "$work/certs")
    ip netns exec "$l" "$bin/cocrit-launch" --run-dir "$dir" --env "$env" --algo ddpg --actors 1 --steps "$steps" --warmup 2000 \
        --eval-every "$steps" --eval-episodes 1 "${listen[@]}" "$@" >"$work/$name.log" 2>&1 &
    local launcher=$!
    local joined=""
    if [[ "$with_remote" == yes ]]; then
        while [[ ! -f "$dir/gateway.json" ]]; do sleep 0.2; done
        ip netns exec "$r" "$bin/cocrit-gateway" join --connect tls/10.232.1.1:7447 --run "$name" --actors "$remote_actors" --host remote \
            --certs "$work/certs" --run-dir "$work/$name-remote" >"$work/$name-remote.log" 2>&1 &
        joined=$!
    fi
    wait "$launcher" || { echo "remote.sh: run $name failed; its log:" >&2; tail -5 "$work/$name.log" >&2; exit 1; }
    [[ -n "$joined" ]] && wait "$joined"
    "$COCRIT_VENV/bin/python" - "$name" "$dir" "$work/$name-remote/gateway.json" <<'PY'
import json, sys
name, run_dir, remote = sys.argv[1:4]
s = json.load(open(f"{run_dir}/summary.json"))
line = {"run": name, "env": s["env"], "env_steps": s["env_steps"], "wall_s": round(s["wall_s"], 1), "env_steps_per_s": round(s["env_steps_per_s"], 1),
        "updates_per_s": round(s["updates_per_s"], 1), "remote_actors": s["remote_actors"], "remote_env_steps": s["remote_env_steps"]}
if s["remote_actors"]:
    g = json.load(open(remote))
    local = s["env_steps"] - s["remote_env_steps"]
    line.update({"local_rows_per_s": round(local / s["wall_s"], 1), "remote_rows_per_s": round(s["remote_env_steps"] / g["active_s"], 1), "remote_active_s": round(g["active_s"], 1),
                 "weights_latency_ms_median": round(g["weights_latency_ms_median"], 3), "weights_latency_ms_p99": round(g["weights_latency_ms_p99"], 3),
                 "latency_samples": g["latency_samples"], "resent_samples": g["resent_samples"]})
print(json.dumps(line))
PY
}
run local no "$steps"
run local-remote yes "$steps"
run delivery yes "$delivery_steps" --config "$work/delivery.toml"
