#!/usr/bin/env bash
# Lockstep seeds trained as one pack against the same seeds trained alone, evaluation by
# evaluation, in one command:
#
#   deploy/bench/pack_vs_alone.sh [--seeds 0-2] [--steps N] [--env NAME] [--algo A] [--pack-update M] [--out DIR]
#
# Defaults: seeds 0-2 of the swing-up's ddpg-cos, 20000 env steps (warm-up 2000, an evaluation of
# 5 test episodes every 2000 steps), `--lockstep`, so each alone run is exactly repeatable;
# `learner.pack_update` M = batched (default) or each, and one learner thread on both sides. Runs the
# pack (`deploy/launch.sh --seeds`), then each seed alone, one after another. Prints whether each
# packed run's evals.csv is byte-identical to its seed alone, then one JSON line per evaluation
# {"env_steps", "alone": [seed's return ...], "packed": [...], "alone_min", "alone_max",
# "packed_within_alone_spread"}, and a last line {"evaluations", "within_spread",
# "mean_abs_packed_minus_same_seed", "mean_abs_between_seeds_alone"}: how far a packed run is from
# its seed alone beside how far the seeds alone are from each other. The run dirs stay in DIR
# (default: a temporary folder, removed after).
set -eo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../setup.sh"
cd "$COCRIT_ROOT"

seeds=0-2 steps=20000 env=inverted_pendulum_swingup algo=ddpg-cos out= mode=batched
while [[ $# -gt 0 ]]; do
    case "$1" in
        --seeds) seeds="$2"; shift 2 ;;
        --steps) steps="$2"; shift 2 ;;
        --env) env="$2"; shift 2 ;;
        --algo) algo="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        --pack-update) mode="$2"; shift 2 ;;
        -h|--help) sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "pack_vs_alone.sh: unknown argument '$1' (allowed: --seeds LIST, --steps N, --env NAME, --algo A, --pack-update batched|each, --out DIR)" >&2; exit 2 ;;
    esac
done
[[ "$steps" =~ ^[0-9]+$ && "$steps" -ge 4000 ]] || { echo "pack_vs_alone.sh: --steps takes an integer >= 4000, not '$steps'" >&2; exit 2; }

cargo build --release --quiet --bin cocrit-launch --bin cocrit-learner --bin cocrit-actor
launch="$COCRIT_ROOT/target/release/cocrit-launch"
if [[ -z "$out" ]]; then
    out=$(mktemp -d "${TMPDIR:-/tmp}/cocrit-pack-vs-alone.XXXXXX")
    trap 'rm -rf "$out"' EXIT
else
    mkdir -p "$out"
fi
printf '[learner]\nthreads = 1\npack_update = "%s"\n' "$mode" > "$out/learner.toml"
flags=(--env "$env" --algo "$algo" --steps "$steps" --lockstep --warmup 2000 --eval-every 2000 --eval-episodes 5 --config "$out/learner.toml")

"$launch" "${flags[@]}" --seeds "$seeds" --run-dir "$out/pack" > "$out/pack.log" 2>&1 \
    || { echo "pack_vs_alone.sh: the pack failed; its output:" >&2; tail -20 "$out/pack.log" >&2; exit 1; }
names=$(python3 -c 'import json, sys; print(" ".join(json.load(open(sys.argv[1]))["runs"]))' "$out/pack/pack.json")
for name in $names; do
    seed="${name#s}"
    "$launch" "${flags[@]}" --seed "$seed" --run-dir "$out/alone-$name" > "$out/alone-$name.log" 2>&1 \
        || { echo "pack_vs_alone.sh: seed $seed alone failed; its output:" >&2; tail -20 "$out/alone-$name.log" >&2; exit 1; }
    if cmp -s "$out/pack/$name/evals.csv" "$out/alone-$name/evals.csv"; then
        echo "{\"seed\": $seed, \"evals_byte_identical\": true}"
    else
        echo "{\"seed\": $seed, \"evals_byte_identical\": false}"
    fi
done

python3 - "$out" $names <<'EOF'
import csv, itertools, json, statistics, sys
out, names = sys.argv[1], sys.argv[2:]
read = lambda path: {int(r["env_steps"]): float(r["mean_return"]) for r in csv.DictReader(open(path))}
alone = [read(f"{out}/alone-{n}/evals.csv") for n in names]
packed = [read(f"{out}/pack/{n}/evals.csv") for n in names]
steps = sorted(set.intersection(*(set(r) for r in alone + packed)))
within, same, between = 0, [], []
for t in steps:
    a, p = [r[t] for r in alone], [r[t] for r in packed]
    ok = all(min(a) <= x <= max(a) for x in p)
    within += ok
    same += [abs(x - y) for x, y in zip(p, a)]
    between += [abs(x - y) for x, y in itertools.combinations(a, 2)]
    print(json.dumps({"env_steps": t, "alone": [round(x, 1) for x in a], "packed": [round(x, 1) for x in p],
                      "alone_min": round(min(a), 1), "alone_max": round(max(a), 1), "packed_within_alone_spread": ok}))
print(json.dumps({"evaluations": len(steps), "within_spread": within,
                  "mean_abs_packed_minus_same_seed": round(statistics.mean(same), 1),
                  "mean_abs_between_seeds_alone": round(statistics.mean(between), 1)}))
EOF
