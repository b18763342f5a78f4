#!/usr/bin/env bash
# The test command: does its own set-up on a fresh machine (torch into .venv), builds the
# release binaries the multi-process tests start, runs every test of the workspace, and ends
# with one line adding up every test binary's counts. It builds the book first (deploy/book.sh;
# the book's links and configuration reference are checked by tests/tests/doc_links.rs and
# tests/tests/config_reference.rs).
set -eo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$COCRIT_ROOT"
cargo build --release --bins
deploy/book.sh
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
status=0
cargo test --release --workspace --no-fail-fast "$@" 2>&1 | tee "$log" || status=$?
awk '/^test result:/ { passed += $4; failed += $6 } END { printf "workspace: %d passed, %d failed\n", passed, failed }' "$log"
exit "$status"
