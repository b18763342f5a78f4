#!/usr/bin/env bash
# The test command: does its own set-up on a fresh machine (torch into .venv), builds the
# release binaries the multi-process tests start, and runs every test of the workspace.
set -eo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$COCRIT_ROOT"
cargo build --release --bins
cargo test --release --workspace "$@"
