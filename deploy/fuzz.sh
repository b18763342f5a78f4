#!/usr/bin/env bash
# Fuzzing: `deploy/fuzz.sh [TARGET|all] [SECONDS]` runs the cargo-fuzz targets of fuzz/
# (messages, checkpoint, config) for SECONDS each (default 60), installing cargo-fuzz when it
# is missing. cargo-fuzz passes nightly-only flags; RUSTC_BOOTSTRAP=1 lets the stable toolchain
# take them. Builds into fuzz/target; the corpus grows in fuzz/corpus/TARGET and crashing inputs
# land in fuzz/artifacts/TARGET (all git-ignored).
set -euo pipefail
source "$(dirname "$0")/setup.sh"
cd "$COCRIT_ROOT"
all=(messages checkpoint config)
which="${1:-all}"
seconds="${2:-60}"
if [[ "$which" == -h || "$which" == --help ]]; then
    sed -n '2,6p' "$0" | sed 's/^# \{0,1\}//'
    exit 0
fi
if [[ "$which" == all ]]; then
    targets=("${all[@]}")
elif [[ " ${all[*]} " == *" $which "* ]]; then
    targets=("$which")
else
    echo "fuzz.sh: unknown target '$which'; known: ${all[*]} all" >&2
    exit 2
fi
[[ "$seconds" =~ ^[0-9]+$ ]] || { echo "fuzz.sh: SECONDS must be a whole number, got '$seconds'" >&2; exit 2; }
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked
export RUSTC_BOOTSTRAP=1
for target in "${targets[@]}"; do
    echo "fuzz.sh: $target for ${seconds} s" >&2
    cargo fuzz run --codegen-units 16 "$target" -- -max_total_time="$seconds" -print_final_stats=1
done
