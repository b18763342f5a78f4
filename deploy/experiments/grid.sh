#!/usr/bin/env bash
# Runs a grid of training runs, JOBS at a time, from a plan file of one run per line:
#     NAME  launch flags...          (blank lines and lines starting with # are skipped)
# e.g.  idp-ddpg-s0  --env inverted_double_pendulum --algo ddpg --seed 0 --steps 200000
# Each run goes to OUT/NAME (its launcher's stderr to OUT/NAME.stderr); a run whose
# OUT/NAME/summary.json exists is skipped, so the same command picks an interrupted grid up
# again: an unfinished run that left a checkpoint is resumed from it (`--resume`, with the same
# binaries only: never mix builds within a run), one without is moved aside to
# OUT/NAME.partial-TIME and run anew.
#   deploy/experiments/grid.sh --plan deploy/experiments/plans/idp-variants.plan --out runs/idp --jobs 2
# COCRIT_LAUNCH=path/to/cocrit-launch runs frozen binaries (the default builds and runs the
# working tree's, once, before the first run).
set -eo pipefail
plan=""; out=""; jobs=2
while [ $# -gt 0 ]; do
    case "$1" in
        --plan) plan="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        --jobs) jobs="$2"; shift 2 ;;
        *) echo "unknown flag $1 (flags: --plan FILE --out DIR [--jobs N])" >&2; exit 2 ;;
    esac
done
[ -f "$plan" ] || { echo "--plan: no plan file '$plan' (one run per line: NAME launch flags...)" >&2; exit 2; }
[ -n "$out" ] || { echo "--out DIR is required" >&2; exit 2; }
[[ "$jobs" =~ ^[1-9][0-9]*$ ]] || { echo "--jobs: '$jobs' is not a positive whole number" >&2; exit 2; }
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
launch="${COCRIT_LAUNCH:-}"
if [ -z "$launch" ]; then
    source "$root/deploy/setup.sh"
    (cd "$root" && cargo build --release --quiet --bin cocrit-launch --bin cocrit-learner --bin cocrit-actor)
    launch="$root/target/release/cocrit-launch"
fi
mkdir -p "$out"
names=$(grep -v -E '^[[:space:]]*(#|$)' "$plan" | awk '{print $1}')
dups=$(printf '%s\n' $names | sort | uniq -d)
[ -z "$dups" ] || { echo "--plan: run names must be unique; repeated: $dups" >&2; exit 2; }

run_one() {
    local name="$1"; shift
    local dir="$out/$name"
    [ -f "$dir/summary.json" ] && { echo "skip $name (done)"; return 0; }
    local how=(--run-dir "$dir" "$@")
    if [ -f "$dir/config.toml" ] && compgen -G "$dir/checkpoints/*/state.bin" > /dev/null; then
        how=(--resume "$dir")
        echo "resume $name $(date +%H:%M:%S)"
    else
        [ -e "$dir" ] && mv "$dir" "$dir.partial-$(date +%Y%m%d-%H%M%S)"
        echo "start $name $(date +%H:%M:%S)"
    fi
    if "$launch" "${how[@]}" 2>> "$dir.stderr" > /dev/null; then
        echo "done $name $(date +%H:%M:%S)"
    else
        echo "FAILED $name (exit $?; see $dir.stderr)"; return 1
    fi
}
export -f run_one; export out launch
grep -v -E '^[[:space:]]*(#|$)' "$plan" | xargs -P "$jobs" -L 1 bash -c 'run_one "$@"' _
