#!/usr/bin/env bash
# Runs the main job: a cocrit training run (learner + actors scaled to the cores + evaluator).
# Builds what is missing first (torch into .venv, then the release binaries).
#   deploy/launch.sh --help        lists every flag with its default
set -eo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$COCRIT_ROOT"
cargo build --release --quiet --bin cocrit-launch --bin cocrit-learner --bin cocrit-actor --bin cocrit-gateway
exec "$COCRIT_ROOT/target/release/cocrit-launch" "$@"
